"""The studio's Live panel on the real loop (``toolaware studio --robot indy ...``), handle level: the fake
IndyDCP3 controller in-process and a synthetic recorded cloud; a websocket client stands for a browser
(it is what the dead-man heartbeat counts)."""

from __future__ import annotations

import argparse
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import viser

pytest.importorskip("grpc", reason="the Indy driver needs grpcio: pip install 'toolaware[indy]'")
pytest.importorskip("neuromeka", reason="the Indy driver needs neuromeka: pip install 'toolaware[indy]'")

from websockets.sync.client import ClientConnection, connect  # noqa: E402

from app.commands import studio as studio_cmd  # noqa: E402
from app.service.real_session import RealSessionOptions  # noqa: E402
from app.studio.live_panel import LivePanel  # noqa: E402
from app.studio.real_source import RealSource  # noqa: E402
from app.studio.server import Studio, StudioConfig  # noqa: E402
from app.studio.util import free_port  # noqa: E402
from tests.app.test_service_support import wait_for  # noqa: E402
from toolaware_core.drivers.fake_indy import FakeIndyController  # noqa: E402
from toolaware_core.drivers.synthetic import write_recorded_cloud  # noqa: E402
from toolaware_core.errors import ToolawareError  # noqa: E402
from toolaware_core.workcell import Workcell, save_workcell  # noqa: E402


@pytest.fixture
def fake() -> Iterator[FakeIndyController]:
    f = FakeIndyController().start()
    yield f
    f.stop()


@pytest.fixture
def cell(tiny_workcell: Workcell, tmp_path: Path) -> tuple[Path, Path]:
    """The tiny workcell as YAML and a recorded cloud of it."""
    path = save_workcell(tiny_workcell, tmp_path / "cell.yaml")
    return path, write_recorded_cloud(tiny_workcell, tmp_path / "cloud.npz")


def _options(fake: FakeIndyController, cloud: Path, **kw: Any) -> RealSessionOptions:
    return RealSessionOptions(
        robot_ip=fake.address, camera=f"recorded:{cloud}", recorded_path=cloud, controller="ik",
        rpc_timeout_s=2.0, heartbeat_timeout_s=1.0, **kw,
    )  # fmt: skip


@pytest.fixture
def make_studio() -> Iterator[Any]:
    made: list[Studio] = []

    def make(workcell: Path, options: RealSessionOptions) -> Studio:
        cfg = StudioConfig(
            workcell=workcell, port=free_port(), render_hz=10.0, train=False, api_port=None, real=options
        )
        made.append(Studio(cfg))
        return made[-1]

    yield make
    for s in made:
        s.close()


class Browser:
    """A viser websocket client (what the studio counts as a connected browser), drained in a thread."""

    def __init__(self, studio: Studio) -> None:
        url = f"ws://127.0.0.1:{studio.server.get_port()}"
        self.ws: ClientConnection = connect(url, subprotocols=[f"viser-v{viser.__version__}"])  # type: ignore[list-item]
        # viser counts a client from its first camera message (a browser sends one when it loads)
        camera = {"type": "ViewerCameraMessage", "wxyz": (1, 0, 0, 0), "position": (1.0, 1.0, 1.0),
                  "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 640,
                  "look_at": (0.0, 0.0, 0.0), "up_direction": (0.0, 0.0, 1.0)}  # fmt: skip
        self.ws.send(msgspec.msgpack.encode(camera))
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        try:
            while True:
                self.ws.recv()
        except Exception:
            return

    def close(self) -> None:
        self.ws.close()
        self._thread.join(5.0)


def _frame(live: LivePanel, ok: Any) -> Any:
    """Wait (generously) for a rendered-from frame of the real loop satisfying ``ok``."""
    return wait_for(lambda: (f := live._latest) is not None and ok(f) and f)


def test_dry_run_ticks_commands_deadman_and_stop(
    make_studio: Any, cell: tuple[Path, Path], fake: FakeIndyController
) -> None:
    studio = make_studio(cell[0], _options(fake, cell[1]))
    live: LivePanel = studio.live
    # the tab says a REAL robot is connected, and that it is a dry run; scenarios and obstacles are off
    assert "REAL ROBOT" in live.real_md.content and "DRY RUN" in live.real_md.content
    assert "REAL robot" in studio.status.content and "dry run" in studio.status.content
    assert live.scenario.disabled
    live.set_scenario("free")
    assert "Refused" in live.error_md.content and "scenario" in live.error_md.content
    assert studio.configure.add_mode.disabled and "real robot" in studio.configure.obstacle_md.content
    assert not studio.configure.add_obstacle("box", np.array([0.5, 0.0, 0.0])).ok
    assert studio.editor.workcell.scene_obstacles == ()

    browser = Browser(studio)
    wait_for(lambda: live.clients_connected() == 1)
    live.start()
    assert live.worker.idle(30.0) and live._running, live.error_md.content
    source = live.sim
    assert isinstance(source, RealSource) and source.running
    session = source.session
    assert session is not None
    with pytest.raises(ToolawareError, match="scenario"):
        source.set_scenario("free")

    # ticks reach the critic plot buffer; the heartbeat of the connected browser keeps it running
    f = _frame(live, lambda f: not f.hold and f.branch == "ik")
    assert f.scenario == "real robot (dry run)" and f.obstacles == () and len(f.points) > 0
    wait_for(lambda: len(live._samples) >= 5 and live.frames >= 2 and live.heartbeats >= 2)
    assert len(live.plot.data[0]) >= 2
    assert "branch IK" in live.status.content and "real robot (dry run)" in live.status.content

    # a target and a mode change reach the loop
    assert studio.scene.robot is not None
    T_world = studio.scene.robot.T_world_base @ f.T_base_target
    T_world[:3, 3] += (0.0, 0.05, -0.03)
    live._user_target = True
    live.set_target_world(T_world)
    want = np.linalg.inv(studio.scene.robot.T_world_base) @ T_world
    f = _frame(live, lambda f: np.allclose(f.T_base_target, want, atol=1e-9) and not f.hold)
    assert not np.allclose(f.q_des, f.q)  # a step toward it was computed (dry run: nothing sent)
    live.mode_group.value = "Engage"  # type: ignore[misc]
    _frame(live, lambda f: f.mode == "engage")

    # the last browser disconnects: heartbeats stop, the loop holds (dead-man), and resumes with one
    browser.close()
    wait_for(lambda: live.clients_connected() == 0)
    f = _frame(live, lambda f: f.hold and f.hold_reason == "deadman_heartbeat")
    assert f.branch == "hold" and "heartbeat" in (f.fault or "")
    wait_for(lambda: "HOLD (deadman_heartbeat)" in studio.status.content)
    browser = Browser(studio)
    _frame(live, lambda f: not f.hold)
    browser.close()

    # Stop stops the loop and closes the driver
    live.stop()
    assert live.worker.idle(30.0)
    assert not session.running and session.closed and source.session is None
    assert not live.start_btn.disabled and live.stop_btn.disabled
    assert "stopped, driver closed" in studio.status.content
    assert set(fake.calls) == {"GetControlData"} and not fake.moves  # a dry run only ever read


def test_streaming_stop_restart_and_fault(
    make_studio: Any, cell: tuple[Path, Path], fake: FakeIndyController
) -> None:
    studio = make_studio(cell[0], _options(fake, cell[1], dry_run=False))
    live: LivePanel = studio.live
    assert "STREAMING" in live.real_md.content
    browser = Browser(studio)
    try:
        live.start()
        assert live.worker.idle(30.0) and live._running, live.error_md.content
        wait_for(lambda: len(fake.moves) >= 3)
        live.stop()
        assert live.worker.idle(30.0)
        assert fake.calls[-2:] == ["StopMotion", "StopTeleOp"] and fake.op_state == "OP_IDLE"
        # Start connects again (a new session); a dropped controller is a fault in the Live tab
        live.start()
        assert live.worker.idle(30.0) and live._running, live.error_md.content
        source = live.sim
        assert isinstance(source, RealSource)
        session = source.session
        assert session is not None
        n = len(fake.moves)
        wait_for(lambda: len(fake.moves) >= n + 3)
        fake.stop()
        wait_for(lambda: "FAULT" in live.error_md.content)
        assert "RobotConnectionError" in live.error_md.content
        assert "FAULT" in studio.status.content and "RobotConnectionError" in studio.status.content
        assert session.closed and not live._running and not live.start_btn.disabled
        wait_for(lambda: "HOLD (driver" in live.status.content)
        live.start()  # nothing listens now: the connect fails, is shown, and nothing is left running
        assert live.worker.idle(30.0) and not live._running
        assert "Error" in live.error_md.content and "RobotConnectionError" in live.error_md.content
        assert isinstance(live.sim, RealSource) and live.sim.session is None
    finally:
        browser.close()


def test_command_line_real_robot_options() -> None:
    p = argparse.ArgumentParser()
    studio_cmd.add_arguments(p)
    assert studio_cmd.real_options(p.parse_args([])) is None  # the default stays the simulation
    args = p.parse_args(["--robot", "indy", "--robot-ip", "10.0.0.2", "--camera", "recorded:/tmp/c.npz"])
    o = studio_cmd.real_options(args)
    assert o is not None and o.dry_run and o.speed_scale == 0.5 and o.robot_ip == "10.0.0.2"
    assert o.recorded_path == Path("/tmp/c.npz")
    o = studio_cmd.real_options(p.parse_args(["--robot", "indy", "--robot-ip", "h", "--no-dry-run"]))
    assert o is not None and not o.dry_run and o.camera == "realsense"
    assert p.parse_args(["--scene-hz", "20"]).scene_hz == 20.0
    for bad in (
        ["--robot-ip", "h"],
        ["--robot", "indy"],
        ["--robot", "indy", "--robot-ip", "h", "--camera", "x"],
    ):
        with pytest.raises(SystemExit):
            studio_cmd.real_options(p.parse_args(bad))
