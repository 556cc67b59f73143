"""The perception protocol of the baselines: obstacles as signed-distance queries.

Every baseline perception (ground truth, convex hulls, learned SDF) turns one tick of sensing into
an :class:`ObstacleField`, which answers "how far is this world point from the nearest obstacle"
(negative inside) for a batch of points: the APF and MPPI controllers query it at the centres of
the robot's collision spheres. Known fixtures of the workcell (the table) are added by every
variant the same way, so the variants differ only in how they see the obstacles.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import torch

from toolaware_core.baselines.shapes import CachedUnion, Primitive
from toolaware_core.geometry.transforms import make_transform
from toolaware_core.workcell.schema import Workcell

ToolSpec = tuple[tuple[float, float, float], tuple[float, float, float]]
"""(size, offset) of a tool box in the flange frame [m]."""


@dataclass(frozen=True)
class PerceptionInput:
    """What a baseline perception receives on one control tick."""

    q: np.ndarray
    """(nq,) measured joint positions [rad] (robot filtering uses it)."""
    stamp: float
    """Capture time of the sensing [s]."""
    points: np.ndarray | None = None
    """(M, 3) float32 camera point cloud, world frame [m] (robot, tool, table and obstacles)."""
    obstacles: tuple[Primitive, ...] = ()
    """Ground-truth obstacles (for the GT variant only; empty on a real cell)."""
    tool: ToolSpec | None = None
    """Current tool box, or None."""


class ObstacleField(Protocol):
    """Signed distance to the obstacles as currently perceived."""

    name: str
    """Short name used in benchmark keys: ``gt``, ``hull`` or ``lsdf``."""

    def reset(self) -> None:
        """Forget everything tracked so far (new episode)."""

    def update(self, inp: PerceptionInput) -> None:
        """Take one tick of sensing."""

    def distance(self, p_world: torch.Tensor) -> torch.Tensor:
        """Signed distance (...,) [m] of world points (..., 3) to the perceived obstacles and fixtures."""
        ...


def fixture_primitives(wc: Workcell) -> list[Primitive]:
    """The workcell's fixtures (table, ...) as primitives."""
    return [
        Primitive(f.shape, make_transform(f.pose.xyz, f.pose.rpy), tuple(f.size))  # type: ignore[arg-type]
        for f in wc.fixtures
    ]


@dataclass
class GroundTruthField:
    """Exact distances to the true obstacle shapes and poses (the paper's "GT Pose" rows)."""

    workcell: Workcell
    """The cell (its fixtures are part of the field)."""
    include_fixtures: bool = True
    """Whether the fixtures count as obstacles."""
    name: str = "gt"
    """Benchmark key."""
    prims: list[Primitive] = field(default_factory=list)
    """Obstacles of the latest update."""
    _union: CachedUnion = field(default_factory=CachedUnion, init=False, repr=False)

    def __post_init__(self) -> None:
        self._set(self.prims)

    def _set(self, prims: list[Primitive]) -> None:
        self.prims = list(prims)
        fixtures = fixture_primitives(self.workcell) if self.include_fixtures else []
        self._union.set(self.prims + fixtures)  # tensors per device built on the first query

    def reset(self) -> None:
        """Forget the obstacles."""
        self._set([])

    def update(self, inp: PerceptionInput) -> None:
        """Use the ground-truth obstacles of this tick."""
        self._set(list(inp.obstacles))

    def distance(self, p_world: torch.Tensor) -> torch.Tensor:
        """Exact signed distance to obstacles and fixtures [m] (no host copy after the first query)."""
        return self._union(p_world)
