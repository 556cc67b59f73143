"""The real loop on the Indy driver against the fake controller: faults mid-run end in a hold."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("grpc", reason="the Indy driver needs grpcio: pip install 'toolaware[indy]'")
pytest.importorskip("neuromeka", reason="the Indy driver needs neuromeka: pip install 'toolaware[indy]'")

from toolaware_core.control.registry import make_controller  # noqa: E402
from toolaware_core.drivers.fake_indy import FakeIndyController  # noqa: E402
from toolaware_core.drivers.indy import IndyConfig, IndyDriver  # noqa: E402
from toolaware_core.drivers.real_loop import RealLoop, RealLoopConfig  # noqa: E402
from toolaware_core.drivers.recorded import RecordedCloudSource  # noqa: E402
from toolaware_core.drivers.synthetic import write_recorded_cloud  # noqa: E402
from toolaware_core.workcell import Workcell  # noqa: E402


@pytest.fixture
def fake():
    f = FakeIndyController().start()
    yield f
    f.stop()


@pytest.fixture(scope="module")
def cloud(tiny_workcell: Workcell, tmp_path_factory: pytest.TempPathFactory):
    return write_recorded_cloud(tiny_workcell, tmp_path_factory.mktemp("cloud") / "cloud.npz")


def _loop(wc: Workcell, fake: FakeIndyController, cloud, **cfg: object) -> tuple[RealLoop, IndyDriver]:
    drv = IndyDriver(IndyConfig(fake.address, timeout_s=1.0))
    drv.connect(stream=not cfg.get("dry_run", False))
    ctrl = make_controller("ik", wc)
    loop = RealLoop(wc, drv, RecordedCloudSource(cloud), ctrl, RealLoopConfig(realtime=False, **cfg))  # type: ignore[arg-type]
    return loop, drv


def test_streams_targets(tiny_workcell: Workcell, fake: FakeIndyController, cloud) -> None:
    loop, drv = _loop(tiny_workcell, fake, cloud, max_ticks=5)
    rep = loop.run()
    assert rep["fault"] is None and rep["ticks"] == 5 and rep["sent"] == 5 and len(fake.moves) == 5
    drv.close()


def test_dry_run_sends_nothing(tiny_workcell: Workcell, fake: FakeIndyController, cloud) -> None:
    loop, drv = _loop(tiny_workcell, fake, cloud, max_ticks=5, dry_run=True)
    rep = loop.run()
    assert rep["ticks"] == 5 and rep["sent"] == 0
    assert set(fake.calls) == {"GetControlData"} and not fake.moves
    drv.close()


def test_connection_drop_mid_run(tiny_workcell: Workcell, fake: FakeIndyController, cloud) -> None:
    loop, drv = _loop(tiny_workcell, fake, cloud, max_ticks=50)
    rep = loop.run(on_tick=lambda r: fake.stop() if r.tick == 2 else None)
    assert rep["ticks"] == 3 and rep["fault"].startswith("RobotConnectionError") and loop.fault is not None
    assert len(fake.moves) == 3
    drv.close()


def test_robot_error_mid_run_stops_the_robot(
    tiny_workcell: Workcell, fake: FakeIndyController, cloud
) -> None:
    loop, drv = _loop(tiny_workcell, fake, cloud, max_ticks=50)
    rep = loop.run(on_tick=lambda r: fake.set_state("OP_COLLISION") if r.tick == 1 else None)
    assert rep["ticks"] == 2 and "OP_COLLISION" in rep["fault"]
    assert fake.calls[-1] == "StopMotion"  # the hold, in an error state, is the controller's own stop
    drv.close()


def test_timeout_mid_run(tiny_workcell: Workcell, fake: FakeIndyController, cloud) -> None:
    drv = IndyDriver(IndyConfig(fake.address, timeout_s=0.05))
    drv.connect()
    loop = RealLoop(tiny_workcell, drv, RecordedCloudSource(cloud), make_controller("ik", tiny_workcell),
                    RealLoopConfig(realtime=False, max_ticks=50))  # fmt: skip
    rep = loop.run(on_tick=lambda r: setattr(fake, "delay_s", 30.0) if r.tick == 1 else None)
    assert rep["ticks"] == 2 and rep["fault"].startswith("RobotTimeoutError")


def test_run_command_dry_run_json(workcell: Workcell, fake: FakeIndyController, tmp_path, capsys) -> None:
    from app.cli import main

    path = write_recorded_cloud(workcell, tmp_path / "cloud.npz")
    argv = ["run", "--robot", "indy", "--robot-ip", fake.address, "--camera", f"recorded:{path}",
            "--controller", "ik", "--dry-run", "--max-ticks", "10", "--json"]  # fmt: skip
    assert main(argv) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["dry_run"] and rep["ticks"] == 10 and rep["sent"] == 0 and rep["fault"] is None
    assert {"read_ms", "control_ms", "tick_ms", "period_ms"} <= set(rep["timings_ms"])
    assert not fake.moves and "StartTeleOp" not in fake.calls
    assert np.isfinite(rep["rate_hz"])


def test_run_command_errors(workcell: Workcell, tmp_path, capsys) -> None:
    from app.cli import main

    assert main(["run", "--camera", "recorded:x.npz"]) != 0
    assert "--robot-ip" in capsys.readouterr().err
