"""Property-based run of every operation in the OpenAPI spec (bounded examples, in-process ASGI)."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

from app.service.app import create_app
from app.service.config import ServiceConfig
from app.service.sessions import KinematicBackend
from toolaware_core.jobs.kinds import SELFTEST_KIND
from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

_ROOT = Path(tempfile.mkdtemp(prefix="toolaware-schemathesis-"))
(_ROOT / "workcells").mkdir()
shutil.copy(DEFAULT_WORKCELL_PATH, _ROOT / "workcells" / "cell.yaml")
# Only the harmless kind is offered, so generated requests can never start a training run.
_APP = create_app(
    ServiceConfig(runs_root=_ROOT / "runs", workcells_root=_ROOT / "workcells", max_sessions=2),
    session_backend=KinematicBackend(),
    job_kinds={"selftest": SELFTEST_KIND},
)
schema = schemathesis.openapi.from_asgi("/openapi.json", _APP)


@schema.parametrize()
@settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck), database=None)
def test_api_conforms_to_its_schema(case: schemathesis.Case) -> None:
    # "schema-valid data is accepted" cannot hold here: a workcell body is checked field by field
    # and across fields by the core (422 naming the field), and names must exist. Every other
    # check runs: no 5xx, documented status codes and content types, responses match their schema,
    # invalid data rejected, Allow headers right.
    case.call_and_validate(excluded_checks=[positive_data_acceptance])
