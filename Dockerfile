# CPU image that runs the main job (the studio on the default workcell with the shipped model).
# Build: docker build -t toolaware .
FROM python:3.11.7-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
RUN apt-get update \
 && apt-get install -y --no-install-recommends make libgl1 libglib2.0-0 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/toolaware
# CPU-only torch first, from PyTorch's CPU index, so the project install does not pull CUDA.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
COPY toolaware_core ./toolaware_core
COPY app ./app
COPY web_assets ./web_assets
COPY workcells ./workcells
COPY models ./models
COPY examples ./examples
RUN pip install -e .

EXPOSE 8080 8081
# Inside the container the studio binds all interfaces; the API then requires a bearer token:
#   docker run -p 8080:8080 -p 8081:8081 -e TOOLAWARE_TOKEN=<8+ chars> toolaware
CMD ["toolaware", "studio", "--host", "0.0.0.0"]
