"""Test scenarios of the live simulation, deterministic per seed (paper, Experimental Results).

- ``free``: targets drawn from the workcell's target box, no obstacles (free-space tracking).
- ``dynamic_static``, ``dynamic_0.2``, ``dynamic_0.4``: the paper's dynamic test. The EE target sweeps
  across the workspace (along the base y axis, "right to left") at 0.25 m/s. The obstacle stands at
  the middle of the path, or is spawned at the side the EE moves toward and moves at 0.2 / 0.4 m/s
  toward the middle of the path (opposite to the target, as the paper's Fig. 5A), stopping there.
- ``detour_engage``, ``detour_protective``: the same sweep over a low box whose top is below the
  flange but above the tool tip: in Engage mode the tool may touch it, in Protective mode it must not.
- ``pick_place``: a state machine (approach, descend, grasp, lift, transit, descend, release, lift)
  with Engage near the pick and place poses and Protective in transit, around a box between them.

Outcome per trial: ``collision`` (a robot link touches an obstacle or a fixture, or the tool does in
Protective mode), ``success`` (no collision and the scenario's goal reached: the EE within
``success_tol_m`` of the final target at the end, every pick-and-place phase done), else ``timeout``.
Poses are in the robot base frame; obstacles in the world frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from toolaware_core.control.inputs import ModeName
from toolaware_core.errors import ToolawareError
from toolaware_core.geometry.transforms import invert_transform, make_transform
from toolaware_core.sim.obstacles import ScriptedObstacle
from toolaware_core.workcell.schema import Workcell


def _R_home(wc: Workcell) -> np.ndarray:
    """Flange orientation at the home configuration (base frame): every scenario target keeps it,
    so the wrist stays in the middle of its range (tool pointing down for the built-in robots)."""
    from toolaware_core.robot.chain import load_chain

    chain = load_chain(wc)
    return chain.link_pose(chain.q_home, chain.ee_frame)[:3, :3]


@dataclass(frozen=True)
class ScenarioCommand:
    """What the scenario asks for at one instant."""

    T_base_target: np.ndarray
    """(4, 4) target flange pose, base frame."""
    mode: ModeName
    """Interaction mode."""
    phase: str
    """Readable phase name."""
    goal_reached: bool = False
    """The scenario's task is complete (the trial may end as a success)."""


@dataclass
class Scenario:
    """A scripted trial: obstacles, a command schedule, a duration.

    ``command(t, T_base_ee)`` may keep state (the pick-and-place state machine); :meth:`reset` clears it.
    """

    name: str
    """Scenario name."""
    seed: int
    """Seed it was drawn with."""
    obstacles: tuple[ScriptedObstacle, ...]
    """Scripted obstacles (world frame)."""
    duration_s: float
    """Trial length [s]."""
    q0: np.ndarray
    """(nq,) start configuration [rad]."""
    schedule: Callable[[float, np.ndarray], ScenarioCommand]
    """(t [s], T_base_ee (4, 4)) -> command."""
    success_tol_m: float = 0.01
    """EE-to-final-target distance that counts as reached [m]."""
    reset_fn: Callable[[], None] = field(default=lambda: None)
    """Clears the schedule's state."""

    def command(self, t: float, T_base_ee: np.ndarray) -> ScenarioCommand:
        """The command at time t given the current flange pose."""
        return self.schedule(t, T_base_ee)

    def reset(self) -> None:
        """Restart the schedule."""
        self.reset_fn()


def _T_base_world(wc: Workcell) -> np.ndarray:
    return invert_transform(make_transform(wc.robot.base.xyz, wc.robot.base.rpy))


def _to_world(wc: Workcell, p_base: np.ndarray) -> tuple[float, float, float]:
    T = invert_transform(_T_base_world(wc))
    p = T[:3, :3] @ p_base + T[:3, 3]
    return (float(p[0]), float(p[1]), float(p[2]))


def _table_top(wc: Workcell) -> float:
    """World z of the highest fixture top (0 without fixtures) [m]."""
    tops = [f.pose.xyz[2] + f.size[2] / 2 for f in wc.fixtures]
    return max(tops) if tops else 0.0


def _ik_q0(wc: Workcell, T_base_target: np.ndarray) -> np.ndarray:
    """A start configuration at the first target (IK from home), pinocchio-free."""
    from toolaware_core.control.kin_backend import ChainKinematics
    from toolaware_core.robot.chain import load_chain

    chain = load_chain(wc)
    q, ok, err = ChainKinematics(chain, max_iters=200).ik(T_base_target, chain.q_home)
    if not ok:
        raise ToolawareError(f"scenario start pose unreachable for {wc.robot.model} (IK error {err:.3g} m)")
    return q


def _sweep(
    wc: Workcell,
    name: str,
    seed: int,
    obstacles: tuple[ScriptedObstacle, ...],
    p_start: np.ndarray,
    p_end: np.ndarray,
    mode: ModeName,
    speed: float = 0.25,
    settle_s: float = 2.0,
) -> Scenario:
    length = float(np.linalg.norm(p_end - p_start))
    t_move = length / speed
    R = _R_home(wc)

    def schedule(t: float, T_base_ee: np.ndarray) -> ScenarioCommand:
        s = min(max(t / t_move, 0.0), 1.0)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = p_start + (p_end - p_start) * s
        phase = "sweep" if s < 1.0 else "hold_end"
        reached = s >= 1.0 and float(np.linalg.norm(T_base_ee[:3, 3] - p_end)) < 0.01
        return ScenarioCommand(T, mode, phase, reached)

    T0 = np.eye(4)
    T0[:3, :3], T0[:3, 3] = R, p_start
    return Scenario(name, seed, obstacles, t_move + settle_s, _ik_q0(wc, T0), schedule)


def _path(wc: Workcell, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Start and end of the sweep in the base frame: across y, 0.7 m long, jittered per seed."""
    lo, hi = np.asarray(wc.targets.position_min), np.asarray(wc.targets.position_max)
    x = float(np.clip(0.55 + rng.uniform(-0.03, 0.03), lo[0], hi[0]))
    z = float(np.clip(0.30 + rng.uniform(-0.02, 0.02), lo[2], hi[2]))
    half = min(0.35, (hi[1] - lo[1]) / 2)
    yc = (lo[1] + hi[1]) / 2
    return np.array([x, yc - half, z]), np.array([x, yc + half, z])


def _dynamic(wc: Workcell, seed: int, speed: float | None) -> Scenario:
    rng = np.random.default_rng(seed)
    p0, p1 = _path(wc, rng)
    mid = (p0 + p1) / 2
    top = _table_top(wc)
    fp = float(rng.uniform(0.08, 0.12))
    h = float(mid[2] + 0.15 - top + rng.uniform(0.0, 0.05))  # stands above the path
    centre = np.array(_to_world(wc, mid))
    centre[2] = top + h / 2
    shape = "box" if rng.random() < 0.5 else "cylinder"
    size = (fp, fp, h)
    if speed is None:
        ob = ScriptedObstacle(shape, size, tuple(centre))  # type: ignore[arg-type]
        name = "dynamic_static"
    else:
        # spawned at the side the EE moves toward (+y end of the path), heading for the middle
        start = centre + np.array([rng.uniform(-0.05, 0.05), 0.45 + rng.uniform(0.0, 0.1), 0.0])
        d = centre - start
        dist = float(np.linalg.norm(d))
        ob = ScriptedObstacle(
            shape,  # type: ignore[arg-type]
            size,
            tuple(start),  # type: ignore[arg-type]
            "line",
            tuple(d / dist * speed),  # type: ignore[arg-type]
            duration=dist / speed,
        )
        name = f"dynamic_{speed:g}"
    return _sweep(wc, name, seed, (ob,), p0, p1, "protective")


def _detour(wc: Workcell, seed: int, mode: ModeName) -> Scenario:
    rng = np.random.default_rng(seed)
    p0, p1 = _path(wc, rng)
    mid = (p0 + p1) / 2
    top = _table_top(wc)
    tool = wc.tool.default
    tip_below_flange = tool.offset[2] + tool.size[2] / 2
    # the box top sits between the tool tip and the flange: the tool would touch, the flange not
    z_top = float(_to_world(wc, mid)[2] - tip_below_flange + 0.4 * tip_below_flange)
    h = max(z_top - top, 0.05)
    centre = np.array(_to_world(wc, mid))
    centre[2] = top + h / 2
    fp = float(rng.uniform(0.12, 0.18))
    ob = ScriptedObstacle("box", (fp, fp, h), tuple(centre))  # type: ignore[arg-type]
    return _sweep(wc, f"detour_{mode}", seed, (ob,), p0, p1, mode)


def _free(wc: Workcell, seed: int) -> Scenario:
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(wc.targets.position_min), np.asarray(wc.targets.position_max)
    c = (lo + hi) / 2
    span = (hi - lo) / 4  # the middle half of the box: reachable with a downward flange
    goals = [c + rng.uniform(-span, span) for _ in range(3)]
    R = _R_home(wc)
    seg = 2.0

    def schedule(t: float, T_base_ee: np.ndarray) -> ScenarioCommand:
        k = min(int(t // seg), len(goals) - 1)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, goals[k]
        reached = k == len(goals) - 1 and float(np.linalg.norm(T_base_ee[:3, 3] - goals[k])) < 1e-5
        return ScenarioCommand(T, "protective", f"goal_{k}", reached)

    T0 = np.eye(4)
    T0[:3, :3], T0[:3, 3] = R, c
    return Scenario("free", seed, (), seg * len(goals), _ik_q0(wc, T0), schedule, success_tol_m=1e-5)


def _pick_place(wc: Workcell, seed: int) -> Scenario:
    rng = np.random.default_rng(seed)
    p0, p1 = _path(wc, rng)
    top_base = _table_top(wc) - float(make_transform(wc.robot.base.xyz, wc.robot.base.rpy)[2, 3])
    tool = wc.tool.default
    reach = tool.offset[2] + tool.size[2] / 2  # tool tip below the flange
    grasp_z = top_base + reach + 0.02
    above_z = grasp_z + 0.12
    pick = np.array([p0[0], p0[1] + 0.05, grasp_z])
    place = np.array([p1[0], p1[1] - 0.05, grasp_z])
    phases: list[tuple[str, np.ndarray, ModeName, float]] = [
        ("approach_pick", pick + [0, 0, above_z - grasp_z], "protective", 0.0),
        ("descend_pick", pick, "engage", 0.0),
        ("grasp", pick, "engage", 0.3),
        ("lift_pick", pick + [0, 0, above_z - grasp_z], "engage", 0.0),
        ("transit", place + [0, 0, above_z - grasp_z], "protective", 0.0),
        ("descend_place", place, "engage", 0.0),
        ("release", place, "engage", 0.3),
        ("lift_place", place + [0, 0, above_z - grasp_z], "engage", 0.0),
    ]
    mid = (pick + place) / 2
    top = _table_top(wc)
    h = float(above_z + 0.1 + float(make_transform(wc.robot.base.xyz, wc.robot.base.rpy)[2, 3]) - top)
    centre = np.array(_to_world(wc, mid))
    centre[2] = top + h / 2
    fp = float(rng.uniform(0.06, 0.1))
    ob = ScriptedObstacle("cylinder", (fp, fp, h), tuple(centre))  # type: ignore[arg-type]
    R = _R_home(wc)
    state: dict[str, Any] = {"k": 0, "since": None}

    def reset() -> None:
        state["k"], state["since"] = 0, None

    def schedule(t: float, T_base_ee: np.ndarray) -> ScenarioCommand:
        k = int(state["k"])
        if k >= len(phases):
            name, p, mode, _ = phases[-1]
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, p
            return ScenarioCommand(T, mode, "done", True)
        name, p, mode, dwell = phases[k]
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        if float(np.linalg.norm(T_base_ee[:3, 3] - p)) < 0.005:
            if state["since"] is None:
                state["since"] = t
            if t - float(state["since"]) >= dwell:
                state["k"], state["since"] = k + 1, None
        return ScenarioCommand(T, mode, name, False)

    T0 = np.eye(4)
    T0[:3, :3], T0[:3, 3] = R, phases[0][1]
    return Scenario("pick_place", seed, (ob,), 20.0, _ik_q0(wc, T0), schedule, reset_fn=reset)


_BUILDERS: dict[str, Callable[[Workcell, int], Scenario]] = {
    "free": _free,
    "dynamic_static": lambda wc, s: _dynamic(wc, s, None),
    "dynamic_0.2": lambda wc, s: _dynamic(wc, s, 0.2),
    "dynamic_0.4": lambda wc, s: _dynamic(wc, s, 0.4),
    "detour_engage": lambda wc, s: _detour(wc, s, "engage"),
    "detour_protective": lambda wc, s: _detour(wc, s, "protective"),
    "pick_place": _pick_place,
}


def scenario_names() -> list[str]:
    """Names accepted by :func:`make_scenario`."""
    return list(_BUILDERS)


def make_scenario(name: str, workcell: Workcell, seed: int = 0) -> Scenario:
    """Build a scenario for the workcell (deterministic per seed).

    Raises:
        ToolawareError: unknown name (the message lists the valid ones).
    """
    if name not in _BUILDERS:
        raise ToolawareError(f"scenario: got {name!r}; allowed: {scenario_names()}")
    return _BUILDERS[name](workcell, seed)
