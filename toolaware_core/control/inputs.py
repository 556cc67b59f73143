"""What every runtime controller takes and returns, and the protocol they share.

The tool-aware controller, the nominal IK and the baselines (APF, MPPI) all implement
:class:`Controller`, so the live simulation and the benchmark can swap them by name
(:mod:`toolaware_core.control.registry`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from toolaware_core.workcell.schema import ShapeName, ToolBox

Branch = Literal["ik", "rl", "hold"]
ModeName = Literal["engage", "protective"]
FaultCode = Literal["stale_cloud", "non_finite_input", "ik_failure", "no_cloud"]


@dataclass(frozen=True)
class ObstacleState:
    """Ground-truth state of one obstacle (simulation only; GT-perception baselines read it)."""

    shape: ShapeName
    """``box`` (size = edge lengths) or ``cylinder`` (size = (diameter, diameter, height))."""
    T_world_obstacle: np.ndarray
    """(4, 4) pose of the shape's centre in the world."""
    size: tuple[float, float, float]
    """Dimensions [m] (see ``shape``)."""
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Linear velocity of the centre, world frame [m/s]."""


@dataclass(frozen=True)
class ControlInput:
    """One tick of sensor data and user command."""

    q: np.ndarray
    """(nq,) measured joint positions [rad]."""
    dq: np.ndarray
    """(nq,) measured joint speeds [rad/s]."""
    T_base_target: np.ndarray
    """(4, 4) target flange pose in the robot base frame."""
    points: np.ndarray | None = None
    """(N, 3) float32 point cloud, world frame [m]; None when no cloud has arrived."""
    depth: np.ndarray | None = None
    """(H, W) float32 depth image [m] of workcell camera ``camera`` (0 = no return); when given, the
    tool-aware controller voxelizes it directly (faster) and ``points`` may be None."""
    camera: str | None = None
    """Name of the workcell camera of ``depth`` (None: the first camera)."""
    stamp: float | None = None
    """Capture time of the cloud / depth image [s] (same clock as ``now``)."""
    now: float | None = None
    """Controller clock at this tick [s]; None means ``time.monotonic()``."""
    tool_box: ToolBox | None = None
    """Tool box on the flange; None keeps the current one."""
    mode: ModeName | None = None
    """Interaction mode; None keeps the current one."""
    obstacles: tuple[ObstacleState, ...] = ()
    """Ground-truth obstacles (simulation only; empty on a real cell)."""


@dataclass(frozen=True)
class Diagnostics:
    """What a controller did on one tick."""

    branch: Branch
    """``ik`` (V below the threshold: IK seeded by the policy), ``rl`` (policy output) or ``hold``."""
    v_body: float = float("nan")
    """Body safety-critic value in [0, 1] (NaN when not computed)."""
    v_tool: float = float("nan")
    """Tool safety-critic value in [0, 1] (NaN when not computed)."""
    v: float = float("nan")
    """The value the switch used: max(v_body, v_tool) in Protective, v_body in Engage."""
    timings: dict[str, float] = field(default_factory=dict)
    """Per-stage wall time [ms]: voxelize_ms, inference_ms, ik_ms, limits_ms, total_ms."""
    occupancy: np.ndarray | None = None
    """(nx, ny, nz) float32 predicted obstacle probability (robot and tool removed)."""
    fault: FaultCode | None = None
    """Why the controller held, or None."""
    fault_message: str = ""
    """Readable explanation of ``fault``."""
    ik_pos_err: float = float("nan")
    """Position error left by the IK refinement [m] (NaN when IK did not run)."""
    mode: ModeName = "protective"
    """Mode in effect on this tick."""
    guard: bool = False
    """The switch guard fired (the policy acts although V is below the threshold; ``ControllerConfig.
    switch_guard_cost``)."""


@dataclass(frozen=True)
class ControlCommand:
    """The joint target of one tick and its diagnostics."""

    q_des: np.ndarray
    """(nq,) joint position target [rad], within position and speed limits."""
    hold: bool
    """True when a fault made the controller hold its last safe command."""
    diag: Diagnostics
    """What happened on this tick."""


class Controller(Protocol):
    """A runtime controller the live loop and the benchmark can drive."""

    name: str
    """Registry name, e.g. ``ours``."""

    def reset(self, q: np.ndarray) -> None:
        """Forget all state (memory, history, last command) and start from measured q (nq,) [rad]."""
        ...

    def compute(self, inp: ControlInput) -> ControlCommand:
        """One control tick."""
        ...
