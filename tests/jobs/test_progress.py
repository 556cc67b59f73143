from __future__ import annotations

import io

from toolaware_core.jobs.progress import (
    ArtifactNote,
    ProgressUpdate,
    emit_artifact,
    emit_progress,
    parse_line,
)


def test_emit_then_parse_roundtrip() -> None:
    buf = io.StringIO()
    emit_progress(0.25, eta_s=12.5, metrics={"loss": 0.5}, message="perception", file=buf)
    emit_artifact("bundle.pt", kind="bundle", file=buf)
    a, b = buf.getvalue().splitlines()
    assert parse_line(a) == ProgressUpdate(0.25, 12.5, {"loss": 0.5}, "perception")
    assert parse_line(b) == ArtifactNote("bundle.pt", "bundle")


def test_malformed_and_plain_lines_are_text() -> None:
    for line in [
        "hello",
        "PROGRESS",
        "PROGRESS {not json",
        "PROGRESS [1, 2]",
        'PROGRESS {"eta_s": 3}',
        'PROGRESS {"fraction": "half"}',
        'PROGRESS {"fraction": NaN}',
        "ARTIFACT {}",
        'ARTIFACT {"path": 3}',
        'progress {"fraction": 0.1}',
    ]:
        assert parse_line(line) is None, line


def test_values_are_clipped_and_non_numbers_dropped() -> None:
    u = parse_line('PROGRESS {"fraction": 1.7, "eta_s": -4, "metrics": {"a": 1, "b": "x", "c": true}}\n')
    assert u == ProgressUpdate(1.0, 0.0, {"a": 1.0}, None)
    assert parse_line('PROGRESS {"fraction": -0.2}') == ProgressUpdate(0.0)
