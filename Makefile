# The two commands of README's quick start: `make demo` (main job: the studio) and `make test`.
# `make headless` runs a headless demo instead (the live MuJoCo loop with the shipped model, no browser).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo headless test install clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev]'
	# the Indy client without its exact pins (pyproject.toml, docs/hardware.md): the driver tests run
	$(BIN)/pip install -q --no-deps neuromeka==3.5.0.11 netifaces2==0.0.22
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/toolaware studio

headless: $(STAMP)
	$(BIN)/toolaware demo

test: $(STAMP)
	$(BIN)/ruff check toolaware_core app tests
	$(BIN)/ruff format --check toolaware_core app tests
	$(BIN)/mypy
	$(BIN)/pytest -q

clean:
	rm -rf $(VENV)
