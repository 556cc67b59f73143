"""Toolaware app: the command line, the viser studio and the FastAPI service, thin over toolaware_core."""
