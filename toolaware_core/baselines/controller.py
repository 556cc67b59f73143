"""The baselines as runtime controllers: one perception variant + one planner (APF or MPPI).

``BaselineController`` implements :class:`toolaware_core.control.inputs.Controller`, so the live
simulation and the benchmark drive it like ``ours``. Registered names (``-`` stands for the ``+`` of
the benchmark keys, which registry names cannot hold): ``gt-apf``, ``hull-apf``, ``lsdf-apf``,
``gt-mppi``, ``hull-mppi``, ``lsdf-mppi``; ``apf`` and ``mppi`` are the ground-truth variants.

Every command goes through the same :class:`~toolaware_core.control.limits.StepLimiter` as the
other controllers (joint speed, EE speed and position limits from the last command).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from toolaware_core.baselines.field import GroundTruthField, ObstacleField, PerceptionInput, ToolSpec
from toolaware_core.baselines.shapes import Primitive
from toolaware_core.control.inputs import ControlCommand, ControlInput, Diagnostics
from toolaware_core.control.limits import StepLimiter
from toolaware_core.errors import ToolawareError
from toolaware_core.robot.chain import KinematicChain
from toolaware_core.workcell.schema import ToolBox, Workcell

if TYPE_CHECKING:  # the planners import this module to register themselves
    from toolaware_core.control.apf import ApfConfig, ApfController
    from toolaware_core.control.mppi import MppiConfig, MppiController

PerceptionName = Literal["gt", "hull", "lsdf"]
PlannerName = Literal["apf", "mppi"]
PERCEPTIONS: tuple[PerceptionName, ...] = ("gt", "hull", "lsdf")
PLANNERS: tuple[PlannerName, ...] = ("apf", "mppi")


def _chain_of(robot: object) -> KinematicChain:
    if isinstance(robot, KinematicChain):
        return robot
    chain = getattr(robot, "chain", None)
    if not isinstance(chain, KinematicChain):
        raise ToolawareError(f"robot: got {type(robot).__name__}; allowed: a KinematicChain or a RobotModel")
    return chain


def make_field(
    perception: str, workcell: Workcell, chain: KinematicChain, lsdf_path: str | Path | None = None
) -> ObstacleField:
    """The perception variant named ``perception`` (``gt``, ``hull`` or ``lsdf``)."""
    if perception == "gt":
        return GroundTruthField(workcell)
    if perception == "hull":
        from toolaware_core.baselines.hull import HullField

        return HullField(workcell, chain)
    if perception == "lsdf":
        from toolaware_core.baselines.lsdf import LearnedSdfField

        return LearnedSdfField.load(workcell, chain, lsdf_path)
    raise ToolawareError(f"perception: got {perception!r}; allowed: {list(PERCEPTIONS)}")


def tool_spec(tb: ToolBox | None) -> ToolSpec | None:
    """(size, offset) of a ToolBox."""
    return None if tb is None else (tuple(tb.size), tuple(tb.offset))  # type: ignore[return-value]


class BaselineController:
    """A perception variant feeding APF or MPPI, behind the runtime Controller protocol.

    Args:
        workcell: the cell (control rate, limits, default tool).
        robot: RobotModel or KinematicChain.
        perception: ``gt``, ``hull`` or ``lsdf``.
        planner: ``apf`` or ``mppi``.
        device: torch device of MPPI (``cpu`` or ``cuda``).
        lsdf_path: learned-SDF weights (default ``models/lsdf_<workcell stem>.pt``).
        apf: APF gains; mppi: MPPI settings (e.g. ``MppiConfig(num_samples=500)``).
    """

    def __init__(
        self,
        workcell: Workcell,
        robot: object,
        perception: str = "gt",
        planner: str = "apf",
        *,
        device: str = "cpu",
        lsdf_path: str | Path | None = None,
        apf: ApfConfig | None = None,
        mppi: MppiConfig | None = None,
        **_: Any,
    ) -> None:
        if planner not in PLANNERS:
            raise ToolawareError(f"planner: got {planner!r}; allowed: {list(PLANNERS)}")
        self.workcell = workcell
        self.chain = _chain_of(robot)
        self.name = f"{perception}-{planner}"
        self.field = make_field(perception, workcell, self.chain, lsdf_path)
        self.tool: ToolSpec | None = tool_spec(workcell.tool.default)
        from toolaware_core.control.apf import ApfController
        from toolaware_core.control.mppi import MppiController

        dt = workcell.dt
        self.planner: ApfController | MppiController
        if planner == "apf":
            self.planner = ApfController(self.chain, self.field, dt, apf, self.tool)
        else:
            self.planner = MppiController(self.chain, self.field, dt, mppi, self.tool, device=device)
        c = self.chain
        self.limiter = StepLimiter(
            c.q_lower,
            c.q_upper,
            c.dq_max * workcell.limits.joint_speed_fraction,
            dt,
            workcell.limits.ee_speed,
        )
        from toolaware_core.robot.fk_torch import BatchedKinematics

        kin = self.planner.kin
        self._kin_cpu = kin if kin.device.type == "cpu" else BatchedKinematics(self.chain, dtype=kin.dtype)
        self._last: np.ndarray | None = None
        self.mode = workcell.control.mode

    def reset(self, q: np.ndarray) -> None:
        """New episode: forget tracks, the MPPI mean and the last command."""
        self._last = np.asarray(q, float).copy()
        self.field.reset()
        self.planner.reset(self._last)

    def _jac_lin(self, q: np.ndarray) -> np.ndarray:
        import torch

        kin = self._kin_cpu  # the limiter's Jacobian on the CPU, whatever the planner's device
        _, J = kin.jacobian(torch.as_tensor(q, dtype=kin.dtype)[None])
        return J[0, :3].double().numpy()

    def compute(self, inp: ControlInput) -> ControlCommand:
        """Perceive, plan one step, limit."""
        t0 = time.perf_counter()
        q = np.asarray(inp.q, float)
        if self._last is None:
            self._last = q.copy()
        if inp.mode is not None:
            self.mode = inp.mode
        finite = bool(np.all(np.isfinite(q)) and np.all(np.isfinite(inp.T_base_target)))
        if inp.points is not None:
            finite = bool(finite) and bool(np.all(np.isfinite(inp.points)))
        if not finite:
            diag = Diagnostics(
                branch="hold", fault="non_finite_input", fault_message="q, target or cloud not finite"
            )
            return ControlCommand(self._last.copy(), True, diag)
        if inp.tool_box is not None and tool_spec(inp.tool_box) != self.tool:
            self.tool = tool_spec(inp.tool_box)
            self.planner.set_tool(self.tool)
        now = inp.now if inp.now is not None else time.monotonic()
        stamp = inp.stamp if inp.stamp is not None else now
        obstacles = tuple(
            Primitive(o.shape, np.asarray(o.T_world_obstacle, float), tuple(o.size), tuple(o.velocity))  # type: ignore[arg-type]
            for o in inp.obstacles
        )
        self.field.update(
            PerceptionInput(q=q, stamp=stamp, points=inp.points, obstacles=obstacles, tool=self.tool)
        )
        t1 = time.perf_counter()
        # plan from the last command, not the measured q: a position-servoed arm lags its command,
        # and re-planning from the lagging measurement would slow every motion down to a crawl
        q_goal = self.planner.step(self._last, inp.T_base_target)
        t2 = time.perf_counter()
        q_des = self.limiter(self._last, q_goal, self._jac_lin)
        self._last = q_des
        t3 = time.perf_counter()
        timings = {
            "perception_ms": (t1 - t0) * 1e3,
            "plan_ms": (t2 - t1) * 1e3,
            "limits_ms": (t3 - t2) * 1e3,
            "total_ms": (t3 - t0) * 1e3,
        }
        return ControlCommand(q_des.copy(), False, Diagnostics(branch="rl", timings=timings, mode=self.mode))


def register_baselines(planner: PlannerName) -> None:
    """Register ``<perception>-<planner>`` for every perception, and ``<planner>`` (ground truth)."""
    from toolaware_core.control.registry import register_controller

    def factory(perception: str):  # noqa: ANN202
        def make(workcell: Workcell, robot: object, **opts: Any) -> BaselineController:
            return BaselineController(workcell, robot, perception, planner, **opts)

        return make

    for p in PERCEPTIONS:
        register_controller(f"{p}-{planner}", factory(p), replace=True)
    register_controller(planner, factory("gt"), replace=True)


__all__ = ["BaselineController", "make_field", "register_baselines"]
