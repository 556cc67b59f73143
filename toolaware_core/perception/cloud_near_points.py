"""The near points of one point cloud at run time: the cloud's obstacle returns next to the robot.

:func:`~toolaware_core.perception.near_points.near_obstacle_points` works on the batched world's
geometry (capsules, tool box, fixtures). :class:`CloudNearPoints` gives the runtime the same function for
one cloud: a one-env world of the workcell (no obstacles, no labels) holds the robot's capsules and the
fixtures; the robot sits at the joints the cloud was taken at, with the current tool box. The switch
guard (:mod:`toolaware_core.policy.guard`) and a perception model that reads the near points
(``PerceptionConfig.critic_near_points``) both call it.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from toolaware_core.perception.near_points import NearPointsConfig, crop_near, near_obstacle_points
from toolaware_core.workcell.schema import ToolBox, Workcell

if TYPE_CHECKING:
    from toolaware_core.world import BatchedWorld


def robot_world(workcell: Workcell, device: str | torch.device = "cpu") -> BatchedWorld:
    """A one-env batched world of ``workcell`` without obstacles or labels: the robot's geometry."""
    from toolaware_core.world import BatchedWorld, WorldConfig

    wc = dataclasses.replace(
        workcell, obstacles=dataclasses.replace(workcell.obstacles, count_min=0, count_max=0)
    )
    return BatchedWorld(wc, 1, device=device, config=WorldConfig(target_pool=16, labels=False))


class CloudNearPoints:
    """``(points (P, 3) world frame [m], q (nq,) [rad] at capture, tool box) -> (1, K, 3)`` near points
    (rows of inf: none; K = ``config.count``), on ``device``."""

    def __init__(
        self,
        workcell: Workcell,
        config: NearPointsConfig | None = None,
        device: str | torch.device = "cpu",
        world: object | None = None,
    ) -> None:
        self.config = config if config is not None else NearPointsConfig()
        self.world = world if world is not None else robot_world(workcell, device)
        """The robot's geometry (capsules, tool box, fixtures) for one env (``robot_world``; a caller's
        own, shared, where given)."""

    @torch.no_grad()
    def __call__(self, points: np.ndarray, q: np.ndarray, tool_box: ToolBox | None = None) -> torch.Tensor:
        w: Any = self.world
        dev = w.q.device
        if tool_box is not None:
            w.tool.size = torch.as_tensor(tool_box.size, dtype=torch.float32, device=dev)[None]
            w.tool.offset = torch.as_tensor(tool_box.offset, dtype=torch.float32, device=dev)[None]
        qp = torch.as_tensor(np.asarray(q, np.float32), device=dev)[None]
        a, b, T_we = w.capsules_at(qp)
        corners = w.tool.corners() @ T_we[:, :3, :3].transpose(-1, -2) + T_we[:, None, :3, 3]
        cloud = np.asarray(points, np.float32).reshape(-1, 3)
        step = max(1, -(-cloud.shape[0] // self.config.cloud_points_max))  # ceil: thinned evenly
        pts = torch.as_tensor(cloud[::step][None], device=dev)
        reach = float(w.cap_r.max()) + self.config.radius_m
        return near_obstacle_points(
            crop_near(pts, torch.cat([a, b, corners], 1), reach),
            a, b, w.cap_r, T_we, w.tool.size, w.tool.offset, w.fixtures, self.config,
        )  # fmt: skip


__all__ = ["CloudNearPoints", "robot_world"]
