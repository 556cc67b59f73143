"""One control tick of the simulated cell, and whole trials (``run_trial``).

A tick (period ``workcell.dt``, 50 Hz): render a frame when the camera is due (``rate_hz``), ask the
scenario (or the user's overrides) for target and mode, run the controller on (cloud, joints, target,
tool, mode), then step the physics (lock-step: physics waits for the controller, as the paper's
evaluation). Ground truth decides the outcome.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from toolaware_core.control.inputs import ControlCommand, ControlInput, Controller, ModeName, ObstacleState
from toolaware_core.drivers.base import PointCloud
from toolaware_core.drivers.sim import SimDepthSource, SimRobotDriver
from toolaware_core.sim.camera import RayBackend
from toolaware_core.sim.recorder import BRANCH_CODES, TrajectoryRecorder
from toolaware_core.sim.scenarios import Scenario, make_scenario
from toolaware_core.sim.world import SimWorld
from toolaware_core.workcell.schema import ToolBox, Workcell

Outcome = str
"""``running`` | ``success`` | ``collision`` | ``timeout``."""


@dataclass(frozen=True)
class SimSnapshot:
    """The state of the live cell after one control tick (immutable; safe to hand to other threads)."""

    t: float
    """Simulation time [s]."""
    tick: int
    """Control ticks since reset."""
    q: np.ndarray
    """(nq,) joint positions [rad]."""
    dq: np.ndarray
    """(nq,) joint speeds [rad/s]."""
    q_des: np.ndarray
    """(nq,) last command [rad]."""
    T_world_ee: np.ndarray
    """(4, 4) flange pose in the world."""
    T_base_target: np.ndarray
    """(4, 4) target flange pose, base frame."""
    v_body: float
    """Body critic value (NaN for controllers without one)."""
    v_tool: float
    """Tool critic value."""
    v: float
    """Value the switch used."""
    branch: str
    """``ik`` | ``rl`` | ``hold``."""
    hold: bool
    """The controller held because of a fault."""
    fault: str | None
    """Fault code or None."""
    mode: ModeName
    """Mode in effect."""
    tool_box: ToolBox
    """Tool on the flange."""
    timings: dict[str, float]
    """Controller stage timings plus ``camera_ms`` and ``physics_ms`` [ms]."""
    points: np.ndarray
    """(M, 3) float32 latest cloud, world frame (subsampled)."""
    occupancy: np.ndarray | None
    """(nx, ny, nz) float32 predicted obstacle occupancy, or None."""
    obstacles: tuple[ObstacleState, ...]
    """Ground-truth obstacles."""
    clearance: float
    """Smallest robot/tool-to-obstacle distance [m] (capped at 0.5)."""
    collision: bool
    """A collision (as the scenario counts it) happened during this tick."""
    tool_contact: bool
    """The tool touched something during this tick."""
    scenario: str
    """Scenario name."""
    phase: str
    """Scenario phase."""
    done: bool
    """The trial has ended."""
    outcome: Outcome
    """``running`` | ``success`` | ``collision`` | ``timeout``."""
    rtf: float = float("nan")
    """Real-time factor (simulated / wall time), in real-time mode."""

    @property
    def min_distance(self) -> float:
        """Alias of :attr:`clearance` [m]."""
        return self.clearance


@dataclass(frozen=True)
class TrialResult:
    """Outcome of one trial."""

    scenario: str
    """Scenario name."""
    controller: str
    """Controller name."""
    seed: int
    """Seed."""
    success: bool
    """No collision and the goal reached."""
    collision: bool
    """A collision happened (the trial stopped there)."""
    outcome: Outcome
    """``success`` | ``collision`` | ``timeout``."""
    steps: int
    """Control ticks run."""
    time_s: float
    """Simulated time [s]."""
    min_clearance: float
    """Smallest robot/tool-to-obstacle distance seen [m]."""
    final_pos_err: float
    """EE distance to the final target at the end [m]."""
    branch_counts: dict[str, int] = field(default_factory=dict)
    """Ticks per branch."""
    timing_p50_ms: dict[str, float] = field(default_factory=dict)
    """Median of each controller timing [ms]."""


class SimLoop:
    """The simulated cell stepped one control tick at a time (single thread; LiveSim adds threads).

    Args:
        workcell: the cell.
        controller: any :class:`~toolaware_core.control.inputs.Controller`.
        scenario: what to run (obstacles, schedule, duration).
        camera_backend, camera_decimation, physics_hz: see :class:`SimWorld`.
        record_path: write the trajectory there on :meth:`close` (npz).
        snapshot_points: at most this many cloud points in a snapshot.
        stop_on_collision: end the trial at the first collision.
    """

    def __init__(
        self,
        workcell: Workcell,
        controller: Controller,
        scenario: Scenario,
        *,
        camera_backend: RayBackend = "mujoco",
        camera_decimation: int = 1,
        physics_hz: float = 500.0,
        record_path: str | Path | None = None,
        snapshot_points: int = 20000,
        stop_on_collision: bool = True,
        tool_box: ToolBox | None = None,
        camera_noise: bool = True,
    ) -> None:
        self.workcell = workcell
        self.controller = controller
        self.scenario = scenario
        self.world = SimWorld(
            workcell,
            scenario.obstacles,
            tool_box=tool_box,
            physics_hz=physics_hz,
            camera_backend=camera_backend,
            camera_decimation=camera_decimation,
            seed=scenario.seed,
            camera_noise=camera_noise,
        )
        self.pass_depth = camera_decimation == 1
        """Hand the controller the depth image as well as the points (full resolution only)."""
        self.robot = SimRobotDriver(self.world)
        self.camera = SimDepthSource(self.world)
        self.dt = workcell.dt
        self.cam_period = 1.0 / self.world.camera.cam.rate_hz
        self.snapshot_points = snapshot_points
        self.stop_on_collision = stop_on_collision
        self.recorder = TrajectoryRecorder(record_path, {"scenario": scenario.name}) if record_path else None
        self.target_override: np.ndarray | None = None
        self.mode_override: ModeName | None = None
        self._rng = np.random.default_rng(scenario.seed)
        self.reset()

    def reset(self) -> None:
        """Back to t = 0 at the scenario's start configuration."""
        self.world.reset(self.scenario.q0)
        self.robot.target = self.scenario.q0.copy()
        self.scenario.reset()
        self.controller.reset(self.scenario.q0)
        self.tick = 0
        self.next_cam = 0.0
        self.outcome: Outcome = "running"
        self.min_clearance = float("inf")
        self.branch_counts: dict[str, int] = {}
        self.timings: list[dict[str, float]] = []
        self.last_cmd: ControlCommand | None = None
        self.last_snapshot: SimSnapshot | None = None
        self.last_target = np.eye(4)
        self.camera_ms = 0.0

    @property
    def done(self) -> bool:
        """The trial has ended."""
        return self.outcome != "running"

    def set_tool(self, tool_box: ToolBox) -> None:
        """Change the tool in the scene and for the controller (next tick)."""
        self.world.set_tool(tool_box)

    def control(self) -> tuple[ControlCommand, Any]:
        """Camera (when due) and controller for the current state; returns (command, scenario command)."""
        w = self.world
        t = w.t
        if t + 1e-9 >= self.next_cam:
            self.camera.capture()
            self.camera_ms = self.camera.last_ms
            self.next_cam += self.cam_period
        cloud: PointCloud | None = self.camera.latest()
        sc = self.scenario.command(t, w.T_base_ee())
        T_target = sc.T_base_target if self.target_override is None else self.target_override
        mode = self.mode_override or sc.mode
        self.last_target = T_target
        state = self.robot.read_state()
        inp = ControlInput(
            q=state.q,
            dq=state.dq,
            T_base_target=T_target,
            points=None if cloud is None else cloud.points,
            # the depth image itself (faster to voxelize) when it has the workcell camera's resolution
            depth=None if cloud is None or not self.pass_depth else self.camera.last_depth,
            camera=w.camera.cam.name,
            stamp=None if cloud is None else cloud.stamp,
            now=t,
            tool_box=w.tool_box,
            mode=mode,
            obstacles=w.obstacle_states(),
        )
        cmd = self.controller.compute(inp)
        return cmd, sc

    def apply(self, cmd: ControlCommand, duration: float | None = None) -> float:
        """Send the command and step the physics for ``duration`` (default: one period); wall ms."""
        self.robot.send_target(cmd.q_des)
        return self.world.step(cmd.q_des, self.dt if duration is None else duration)

    def step(self) -> SimSnapshot:
        """One lock-step tick: control, then one period of physics; returns the snapshot."""
        cmd, sc = self.control()
        physics_ms = self.apply(cmd)
        return self.finish_tick(cmd, sc, physics_ms)

    def finish_tick(
        self, cmd: ControlCommand, sc: Any, physics_ms: float, rtf: float = float("nan")
    ) -> SimSnapshot:
        """Outcome bookkeeping, recording and the snapshot after the physics of a tick ran."""
        w = self.world
        self.tick += 1
        self.last_cmd = cmd
        mode = cmd.diag.mode if cmd.diag.mode else sc.mode
        contacts = w.step_contacts
        collision = contacts.body or (contacts.tool and (self.mode_override or sc.mode) == "protective")
        clearance = w.clearance() if w.obstacle_geoms else 0.5
        self.min_clearance = min(self.min_clearance, clearance)
        self.branch_counts[cmd.diag.branch] = self.branch_counts.get(cmd.diag.branch, 0) + 1
        timings = dict(cmd.diag.timings, camera_ms=self.camera_ms, physics_ms=physics_ms)
        self.camera_ms = 0.0
        self.timings.append(timings)
        if self.outcome == "running":
            if collision and self.stop_on_collision:
                self.outcome = "collision"
            elif sc.goal_reached and self.target_override is None:
                self.outcome = "success"
            elif w.t >= self.scenario.duration_s - 1e-9:
                self.outcome = "timeout"
        if self.recorder is not None:
            self.recorder.add(
                t=w.t,
                q=w.q,
                dq=w.dq,
                q_des=cmd.q_des,
                p_world_ee=w.T_world_ee()[:3, 3],
                T_base_target=self.last_target,
                v_body=cmd.diag.v_body,
                v_tool=cmd.diag.v_tool,
                v=cmd.diag.v,
                branch=BRANCH_CODES[cmd.diag.branch],
                hold=cmd.hold,
                collision=collision,
                tool_contact=contacts.tool,
                clearance=clearance,
                mode=int(mode == "protective"),
                timings=timings,
            )
        cloud = self.camera.latest()
        pts = np.zeros((0, 3), np.float32) if cloud is None else cloud.points
        if len(pts) > self.snapshot_points:
            pts = pts[self._rng.choice(len(pts), self.snapshot_points, replace=False)]
        snap = SimSnapshot(
            t=w.t,
            tick=self.tick,
            q=w.q,
            dq=w.dq,
            q_des=cmd.q_des.copy(),
            T_world_ee=w.T_world_ee(),
            T_base_target=self.last_target.copy(),
            v_body=cmd.diag.v_body,
            v_tool=cmd.diag.v_tool,
            v=cmd.diag.v,
            branch=cmd.diag.branch,
            hold=cmd.hold,
            fault=cmd.diag.fault,
            mode=mode,
            tool_box=w.tool_box,
            timings=timings,
            points=pts,
            occupancy=None if cmd.diag.occupancy is None else cmd.diag.occupancy.copy(),
            obstacles=w.obstacle_states(),
            clearance=clearance,
            collision=collision,
            tool_contact=contacts.tool,
            scenario=self.scenario.name,
            phase=sc.phase,
            done=self.done,
            outcome=self.outcome,
            rtf=rtf,
        )
        self.last_snapshot = snap
        return snap

    def result(self, controller_name: str) -> TrialResult:
        """The trial's result so far."""
        w = self.world
        sc = self.scenario.command(w.t, w.T_base_ee())
        err = float(np.linalg.norm(w.T_base_ee()[:3, 3] - sc.T_base_target[:3, 3]))
        p50: dict[str, float] = {}
        for k in ("voxelize_ms", "inference_ms", "ik_ms", "total_ms", "camera_ms", "physics_ms"):
            vals = [t[k] for t in self.timings if k in t]
            if vals:
                p50[k] = float(np.median(vals))
        return TrialResult(
            scenario=self.scenario.name,
            controller=controller_name,
            seed=self.scenario.seed,
            success=self.outcome == "success",
            collision=self.outcome == "collision",
            outcome=self.outcome if self.outcome != "running" else "timeout",
            steps=self.tick,
            time_s=w.t,
            min_clearance=self.min_clearance,
            final_pos_err=err,
            branch_counts=dict(self.branch_counts),
            timing_p50_ms=p50,
        )

    def close(self) -> Path | None:
        """Write the recording, if any."""
        return self.recorder.close() if self.recorder is not None else None


def run_trial(
    workcell: Workcell,
    scenario: str | Scenario,
    controller: str | Controller = "ours",
    seed: int = 0,
    *,
    max_steps: int | None = None,
    record_path: str | Path | None = None,
    controller_options: dict[str, Any] | None = None,
    camera_decimation: int = 1,
    camera_backend: RayBackend = "mujoco",
    progress: bool = False,
) -> TrialResult:
    """Run one lock-step trial to its end (or ``max_steps`` ticks) and return its outcome.

    Args:
        workcell: the cell.
        scenario: a name of :func:`~toolaware_core.sim.scenarios.scenario_names` or a Scenario.
        controller: a registered controller name or a Controller instance.
        seed: scenario seed (obstacle placement, sizes, camera noise).
        max_steps: stop after this many ticks (the outcome is then ``timeout`` unless decided).
        record_path: write the trajectory (npz).
        controller_options: keyword options for the registry factory.
        camera_decimation: render every k-th pixel (1 = the camera's full resolution).
        camera_backend: ``mujoco`` or ``warp``.
        progress: show a tqdm bar.
    """
    from toolaware_core.control.registry import make_controller

    sc = make_scenario(scenario, workcell, seed) if isinstance(scenario, str) else scenario
    ctrl = (
        make_controller(controller, workcell, **(controller_options or {}))
        if isinstance(controller, str)
        else controller
    )
    loop = SimLoop(
        workcell,
        ctrl,
        sc,
        record_path=record_path,
        camera_decimation=camera_decimation,
        camera_backend=camera_backend,
    )
    n_max = int(np.ceil(sc.duration_s / workcell.dt)) + 1
    if max_steps is not None:
        n_max = min(n_max, max_steps)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_max, desc=f"{sc.name} seed {seed}", unit="tick")
    t0 = time.perf_counter()
    for _ in range(n_max):
        loop.step()
        if bar is not None:
            bar.update(1)
        if loop.done:
            break
    if bar is not None:
        bar.close()
    loop.close()
    res = loop.result(getattr(ctrl, "name", str(controller)))
    _ = t0
    return dataclasses.replace(res)
