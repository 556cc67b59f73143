"""Controllers by name, for ``toolaware sim --controller`` and the benchmark.

Built in: ``ours`` (:class:`~toolaware_core.control.controller.ToolAwareController`; without a
``bundle`` option it loads the shipped ``models/<workcell stem>.pt`` when there is one, else an
untrained bundle) and ``ik`` (the iterative IK alone, no avoidance). Other parts add theirs at import time::

    from toolaware_core.control.registry import register_controller
    register_controller("apf", lambda workcell, robot, **opts: ApfController(workcell, robot, **opts))

A factory takes the workcell, the runtime robot (a RobotModel, or a KinematicChain without pinocchio)
and keyword options, and returns an object implementing
:class:`~toolaware_core.control.inputs.Controller`. Modules listed in ``PLUGIN_MODULES`` are imported
on the first lookup so that their ``register_controller`` calls run.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import numpy as np

from toolaware_core.control.inputs import ControlCommand, ControlInput, Controller, Diagnostics
from toolaware_core.errors import ToolawareError
from toolaware_core.workcell.schema import Workcell

ControllerFactory = Callable[..., Controller]
"""``factory(workcell, robot, **options) -> Controller``."""

_REGISTRY: dict[str, ControllerFactory] = {}

PLUGIN_MODULES: tuple[str, ...] = ("toolaware_core.control.apf", "toolaware_core.control.mppi")
"""Modules imported on first lookup; each may call :func:`register_controller` (missing ones are skipped)."""

_plugins_loaded = False


def register_controller(name: str, factory: ControllerFactory, *, replace: bool = False) -> None:
    """Make ``factory`` available as ``name``.

    Raises:
        ToolawareError: ``name`` is taken and ``replace`` is False.
    """
    if not name or not name.replace("_", "").replace("-", "").isalnum():
        raise ToolawareError(f"controller name: got {name!r}; allowed: letters, digits, '-' and '_'")
    if name in _REGISTRY and not replace:
        raise ToolawareError(
            f"controller name: got {name!r}; allowed: a name not yet registered {sorted(_REGISTRY)}"
        )
    _REGISTRY[name] = factory


def _load_plugins() -> None:
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    for mod in PLUGIN_MODULES:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name != mod:  # the module exists but one of its imports is missing: say so
                raise


def controller_names() -> list[str]:
    """Registered names, sorted."""
    _load_plugins()
    return sorted(_REGISTRY)


def make_controller(name: str, workcell: Workcell, robot: object | None = None, **options: Any) -> Controller:
    """Build the controller registered as ``name``.

    Raises:
        ToolawareError: unknown name (the message lists the registered ones).
    """
    _load_plugins()
    if name not in _REGISTRY:
        raise ToolawareError(f"controller: got {name!r}; allowed: {sorted(_REGISTRY)}")
    if robot is None:
        from toolaware_core.control.controller import _load_runtime_robot

        robot = _load_runtime_robot(workcell)
    return _REGISTRY[name](workcell, robot, **options)


class IKController:
    """The nominal precise controller alone: iterative IK to the target, rate-limited; no avoidance."""

    name = "ik"

    def __init__(self, workcell: Workcell, robot: object) -> None:
        import time

        from toolaware_core.control.kin_backend import runtime_kinematics
        from toolaware_core.control.limits import StepLimiter

        self._time = time
        self.kin = runtime_kinematics(robot)
        c = self.kin.chain
        self.limiter = StepLimiter(
            c.q_lower,
            c.q_upper,
            c.dq_max * workcell.limits.joint_speed_fraction,
            workcell.dt,
            workcell.limits.ee_speed,
        )
        self._last: np.ndarray | None = None
        self.mode = workcell.control.mode

    def reset(self, q: np.ndarray) -> None:
        """Start from q."""
        self._last = np.asarray(q, float).copy()

    def compute(self, inp: ControlInput) -> ControlCommand:
        """IK from the measured q toward the target, then the step limits."""
        t0 = self._time.perf_counter()
        if self._last is None:
            self._last = inp.q.copy()
        if inp.mode is not None:
            self.mode = inp.mode
        if not (np.all(np.isfinite(inp.q)) and np.all(np.isfinite(inp.T_base_target))):
            diag = Diagnostics(
                branch="hold", fault="non_finite_input", fault_message="q or target not finite"
            )
            return ControlCommand(self._last.copy(), True, diag)
        q_goal, ok, err = self.kin.ik(inp.T_base_target, inp.q)
        t1 = self._time.perf_counter()
        if not ok:
            diag = Diagnostics(
                branch="hold", fault="ik_failure", fault_message=f"IK error {err:.3g} m", ik_pos_err=err
            )
            return ControlCommand(self._last.copy(), True, diag)
        q_des = self.limiter(self._last, q_goal, self.kin.jac_lin)
        self._last = q_des
        t2 = self._time.perf_counter()
        timings = {"ik_ms": (t1 - t0) * 1e3, "limits_ms": (t2 - t1) * 1e3, "total_ms": (t2 - t0) * 1e3}
        return ControlCommand(
            q_des.copy(), False, Diagnostics(branch="ik", timings=timings, ik_pos_err=err, mode=self.mode)
        )


def _ours(workcell: Workcell, robot: object, **options: Any) -> Controller:
    from toolaware_core.control.controller import ControllerConfig, ToolAwareController

    cfg_keys = set(ControllerConfig.__dataclass_fields__)
    cfg = ControllerConfig(**{k: v for k, v in options.items() if k in cfg_keys})
    rest = {k: v for k, v in options.items() if k not in cfg_keys}
    if rest.get("bundle") is None and rest.get("perception") is None:
        from toolaware_core.sim.live import default_bundle_path  # models/<workcell>.pt when shipped

        rest["bundle"] = default_bundle_path(workcell)
    return ToolAwareController(workcell, robot=robot, config=cfg, **rest)


register_controller("ours", _ours)
register_controller(
    "ours-guard", lambda workcell, robot, **o: _ours(workcell, robot, **{"switch_guard_cost": 0.0, **o})
)  # the guarded switch (docs/policy.md, session 12)
register_controller(
    "ours-guard-near",
    lambda workcell, robot, **o: _ours(
        workcell, robot, **{"switch_guard_cost": 0.0, "switch_guard_near_points": True, **o}
    ),
)  # the guard also sees the cloud's obstacle returns next to the robot (docs/policy.md, session 13)
register_controller("ik", lambda workcell, robot, **_: IKController(workcell, robot))
