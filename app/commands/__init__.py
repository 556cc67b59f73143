"""One module per ``toolaware`` command (see :mod:`app.cli`)."""
