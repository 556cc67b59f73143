"""The real loop: sends what the controller computes, holds on the dead-man rule and on faults."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from toolaware_core.control.inputs import ControlCommand, ControlInput, Diagnostics
from toolaware_core.drivers.base import JointState, PointCloud
from toolaware_core.drivers.errors import RobotConnectionError
from toolaware_core.drivers.real_loop import RealLoop, RealLoopConfig, scale_speed
from toolaware_core.errors import ToolawareError
from toolaware_core.workcell import Workcell


class Clock:
    def __init__(self) -> None:
        self.t = 10.0

    def __call__(self) -> float:
        return self.t


class Arm:
    """In-memory RobotDriver that records what it was told."""

    def __init__(self, clock: Clock) -> None:
        self.clock, self.q = clock, np.zeros(6)
        self.sent: list[np.ndarray] = []
        self.holds = 0
        self.fail: Exception | None = None

    def read_state(self) -> JointState:
        return JointState(self.q.copy(), np.zeros(6), self.clock())

    def send_target(self, q_des: np.ndarray) -> None:
        if self.fail is not None:
            raise self.fail
        self.sent.append(np.array(q_des))
        self.q = np.array(q_des)

    def hold(self) -> None:
        self.holds += 1


class Camera:
    def __init__(self, clock: Clock) -> None:
        self.clock, self.age = clock, 0.0

    def latest(self) -> PointCloud | None:
        return PointCloud(np.zeros((10, 3), np.float32), self.clock() - self.age, "d435")


class StepController:
    """Moves every joint by 0.01 rad a tick; holds when told to."""

    name = "step"

    def __init__(self) -> None:
        self.resets = 0
        self.hold = False
        self.inputs: list[ControlInput] = []

    def reset(self, q: np.ndarray) -> None:
        self.resets += 1

    def compute(self, inp: ControlInput) -> ControlCommand:
        self.inputs.append(inp)
        diag = Diagnostics(branch="hold" if self.hold else "ik", timings={"total_ms": 0.1})
        if self.hold:
            diag = Diagnostics(branch="hold", fault="stale_cloud", fault_message="test")
        return ControlCommand(inp.q + 0.01, self.hold, diag)


def _loop(wc: Workcell, **cfg: object) -> tuple[RealLoop, Arm, Camera, StepController, Clock]:
    clock = Clock()
    arm, cam, ctrl = Arm(clock), Camera(clock), StepController()
    loop = RealLoop(wc, arm, cam, ctrl, RealLoopConfig(realtime=False, **cfg), clock=clock)  # type: ignore[arg-type]
    loop.start()
    ctrl.inputs.clear()  # the warm-up ticks of start()
    return loop, arm, cam, ctrl, clock


def test_sends_commands_with_the_start_pose_as_target(tiny_workcell: Workcell) -> None:
    loop, arm, _, ctrl, _ = _loop(tiny_workcell)
    for _ in range(3):
        r = loop.tick()
        assert r.sent and not r.hold and r.branch == "ik"
    np.testing.assert_allclose(arm.q, 0.03)
    assert ctrl.inputs[0].T_base_target.shape == (4, 4) and np.isfinite(ctrl.inputs[0].T_base_target).all()
    assert set(r.timings) >= {"read_ms", "cloud_ms", "control_ms", "send_ms", "tick_ms", "ctrl_total_ms"}


def test_dry_run_computes_and_sends_nothing(tiny_workcell: Workcell) -> None:
    loop, arm, cam, ctrl, _ = _loop(tiny_workcell, dry_run=True)
    r = loop.tick()
    assert r.q_des is not None and not r.sent
    cam.age = 1.0
    r = loop.tick()
    assert r.hold and r.hold_reason == "deadman_cloud" and not r.sent
    assert arm.sent == [] and arm.holds == 0


def test_deadman_stale_cloud_holds_once_then_resumes(tiny_workcell: Workcell) -> None:
    loop, arm, cam, ctrl, _ = _loop(tiny_workcell, cloud_timeout_s=0.2)
    loop.tick()
    cam.age = 0.3
    reps = [loop.tick() for _ in range(3)]
    assert all(r.hold and r.hold_reason == "deadman_cloud" and "old" in r.message for r in reps)
    assert arm.holds == 1 and len(arm.sent) == 1 and len(ctrl.inputs) == 1  # the controller did not run
    cam.age = 0.0
    resets = ctrl.resets
    r = loop.tick()
    assert r.sent and not r.hold and ctrl.resets == resets + 1  # resumes from the measured joints
    assert loop.report()["holds"] == {"deadman_cloud": 3}


def test_deadman_no_cloud(tiny_workcell: Workcell) -> None:
    loop, arm, cam, _, _ = _loop(tiny_workcell)
    cam.latest = lambda: None  # type: ignore[method-assign]
    r = loop.tick()
    assert r.hold and r.hold_reason == "deadman_cloud" and arm.holds == 1


def test_deadman_heartbeat(tiny_workcell: Workcell) -> None:
    loop, arm, _, _, clock = _loop(tiny_workcell, heartbeat_timeout_s=0.5)
    assert loop.tick().sent
    clock.t += 0.6  # the operator's session went quiet
    r = loop.tick()
    assert r.hold and r.hold_reason == "deadman_heartbeat" and arm.holds == 1
    loop.heartbeat()
    assert loop.tick().sent


def test_heartbeat_file(tiny_workcell: Workcell, tmp_path) -> None:
    clock = Clock()
    arm, cam, ctrl = Arm(clock), Camera(clock), StepController()
    beat = tmp_path / "beat"
    beat.touch()
    cfg = RealLoopConfig(realtime=False, heartbeat_timeout_s=5.0)
    loop = RealLoop(tiny_workcell, arm, cam, ctrl, cfg, clock=clock, heartbeat_file=beat)  # type: ignore[arg-type]
    loop.start()
    clock.t += 10.0  # no in-process beat for 10 s, but the file is fresh
    assert loop.tick().sent
    old = time.time() - 60
    os.utime(beat, (old, old))
    assert loop.tick().hold_reason == "deadman_heartbeat"


def test_controller_hold_is_sent_as_a_hold(tiny_workcell: Workcell) -> None:
    loop, arm, _, ctrl, _ = _loop(tiny_workcell)
    ctrl.hold = True
    r = loop.tick()
    assert r.hold and r.hold_reason == "controller" and "stale_cloud" in r.message
    assert arm.holds == 1 and arm.sent == []


def test_driver_fault_ends_the_loop_after_a_hold(tiny_workcell: Workcell) -> None:
    loop, arm, _, _, _ = _loop(tiny_workcell, max_ticks=10)
    arm.fail = RobotConnectionError("gone")
    rep = loop.run()
    assert rep["fault"] == "RobotConnectionError: gone" and rep["ticks"] == 0 and arm.holds == 1


def test_speed_scale_scales_the_limiter(tiny_workcell: Workcell) -> None:
    from toolaware_core.control.registry import make_controller

    ctrl = make_controller("ik", tiny_workcell)
    before = ctrl.limiter  # type: ignore[attr-defined]
    scale_speed(ctrl, 0.25)
    np.testing.assert_allclose(ctrl.limiter.dq_max, before.dq_max * 0.25)  # type: ignore[attr-defined]
    assert ctrl.limiter.ee_speed == pytest.approx(before.ee_speed * 0.25)  # type: ignore[attr-defined]
    with pytest.raises(ToolawareError, match="no StepLimiter"):
        scale_speed(StepController(), 0.5)  # type: ignore[arg-type]
    with pytest.raises(ToolawareError, match=r"speed_scale: got 0; allowed: \(0, 1\]"):
        RealLoopConfig(speed_scale=0)


def test_warmup_runs_the_controller_before_the_first_tick(tiny_workcell: Workcell) -> None:
    clock = Clock()
    arm, cam, ctrl = Arm(clock), Camera(clock), StepController()
    loop = RealLoop(tiny_workcell, arm, cam, ctrl, RealLoopConfig(warmup_ticks=2), clock=clock)  # type: ignore[arg-type]
    loop.start()
    assert len(ctrl.inputs) == 2 and ctrl.resets == 3 and arm.sent == []  # nothing sent while warming up


def test_report(tiny_workcell: Workcell) -> None:
    loop, _, _, _, clock = _loop(tiny_workcell, max_ticks=4)
    rep = loop.run(on_tick=lambda r: setattr(clock, "t", clock.t + 0.02))
    assert rep["ticks"] == 4 and rep["sent"] == 4 and rep["branches"] == {"ik": 4}
    assert rep["rate_hz"] == pytest.approx(50.0) and rep["timings_ms"]["period_ms"]["p50"] == pytest.approx(
        20.0
    )


def test_late_ticks_skip_periods_instead_of_bursting(tiny_workcell: Workcell) -> None:
    clock = Clock()
    arm, cam, ctrl = Arm(clock), Camera(clock), StepController()

    def sleep(dt: float) -> None:
        clock.t += dt

    loop = RealLoop(tiny_workcell, arm, cam, ctrl, RealLoopConfig(max_ticks=3), clock=clock, sleep=sleep)  # type: ignore[arg-type]
    rep = loop.run(on_tick=lambda r: setattr(clock, "t", clock.t + 0.1))  # every tick takes 5 periods
    assert rep["ticks"] == 3 and rep["skipped_periods"] == 8
    starts = [r.t for r in loop.ticks]
    assert min(np.diff(starts)) >= 0.1 - 1e-9  # no back-to-back catch-up ticks
