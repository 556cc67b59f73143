"""The guarded switch's veto: the perceived teacher's check of the nominal IK step (docs/policy.md, session 12).

The paper's switch hands the robot to the iterative IK wherever the learned critic says it is safe. In the
random scenes of the batched world the body value stays below the 0.8 threshold before most collisions
(docs/perception.md), so the IK branch drives the arm into obstacles the perception does show. The guard adds a model-based check on
the same perception: the perceived teacher's scene (:class:`~toolaware_core.policy.perceived_scene.PerceivedScene`,
the cells the perception model predicts occupied, their closing speeds, the known robot and fixtures) scores
the nominal IK step alone (:meth:`~toolaware_core.policy.teacher.SamplingTeacher.nominal_cost`); where that
step would bring a capsule, or in Protective mode the tool box, closer than ``min(d0, its clearance now)``
within the teacher's horizons (cost above ``cost``), the policy acts whatever the critic says.

:class:`SwitchGuard` does this for a batched world (``eval policy --guarded``; training rollouts with
``P3OConfig.rollout_guard_cost`` take the same cost from the training teacher's own step,
``SamplingTeacher.act_and_nominal_cost``). :class:`RuntimeGuard`
keeps a one-env batched world of the robot and the fixtures (no obstacles) whose state it sets from the
runtime controller's inputs every tick.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from toolaware_core.errors import ToolawareError
from toolaware_core.perception.cloud_near_points import CloudNearPoints, robot_world
from toolaware_core.perception.features import MODE_ENGAGE, MODE_PROTECTIVE
from toolaware_core.perception.near_points import NearPointsConfig
from toolaware_core.policy.perceived_scene import PerceivedScene, PerceivedSceneConfig
from toolaware_core.policy.teacher import SamplingTeacher, TeacherConfig
from toolaware_core.workcell.schema import ToolBox, Workcell

GUARD_TEACHER = TeacherConfig(
    scene="perceived", clearance_m=0.1, near_target_m=0.15, clearance_near_m=0.03, closing_tau_s=0.5
)
"""The teacher constants the guard was measured with (docs/policy.md, session 12): the perceived scene with
closing speeds over 0.5 s, body d0 10 cm falling to 3 cm within 15 cm of the target, tool d0 2 cm."""


class SwitchGuard:
    """The veto of a batched world (module docstring).

    Args:
        world: the batched world (``num_envs`` envs): robot geometry, fixtures, nominal IK.
        perception_model: the frozen perception model (it needs its ``self_distance`` channel).
        workcell: the cell (voxel centres).
        bound: (nq,) the policy's action bound [rad per tick] (the nominal step is clipped to it).
        teacher: the teacher constants (d0, horizons, closing-speed time).
        cost: the nominal step's cost above which the guard fires (0: any clearance penalty).
        hold_s: once fired, the guard stays on this long [s] (0: it decides every tick afresh).
    """

    def __init__(
        self,
        world: Any,
        perception_model: Any,
        workcell: Workcell,
        bound: torch.Tensor,
        teacher: TeacherConfig = GUARD_TEACHER,
        cost: float = 0.0,
        hold_s: float = 0.0,
    ) -> None:
        if not cost >= 0:
            raise ToolawareError(f"switch guard cost: got {cost}; allowed: >= 0")
        if not hold_s >= 0:
            raise ToolawareError(f"switch guard hold_s: got {hold_s}; allowed: >= 0 [s]")
        self.cost = float(cost)
        self.hold_ticks = int(round(hold_s / float(world.dt)))
        self.left = torch.zeros(int(world.num_envs), dtype=torch.long, device=world.cap_r.device)
        """(N,) ticks the guard stays on after its last firing."""
        scene_cfg = PerceivedSceneConfig(closing_tau_s=teacher.closing_tau_s)
        self.scene = PerceivedScene.for_perception(world, perception_model, workcell, scene_cfg)
        self.teacher = SamplingTeacher(self.scene, bound, teacher)

    @torch.no_grad()
    def unsafe(
        self,
        occupancy: torch.Tensor,
        proprio: torch.Tensor,
        q: torch.Tensor,
        mode: torch.Tensor,
        q_ik: torch.Tensor,
        target_error: torch.Tensor,
        reset: torch.Tensor | None = None,
        near_points: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """(N,) bool: the guard fires. Takes this tick's predicted occupancy (N, nx, ny, nz) at proprio
        (N, P), the joints q (N, nq), mode (N,), the nominal IK target q_ik (N, nq), the flange's
        distance to its target (N,) [m], ``reset`` (N,) bool (envs whose episode just began) and the
        measured obstacle points next to the robot (N, K, 3) (``PerceivedScene.update``), if any."""
        self.scene.update(occupancy, proprio, reset=reset, near_points=near_points)
        fires = self.teacher.nominal_cost(q, mode, q_ik, target_error=target_error) > self.cost
        if reset is not None:
            self.left = torch.where(reset, torch.zeros_like(self.left), self.left)
        on = fires | (self.left > 0)
        self.left = torch.where(
            fires, torch.full_like(self.left, self.hold_ticks), (self.left - 1).clamp(min=0)
        )
        return on


class RuntimeGuard:
    """The veto at run time: one env, its state set from the controller's inputs every tick.

    Args:
        workcell: the cell; perception_model: the frozen perception model (with ``self_distance``);
        bound: (nq,) the policy's action bound [rad per tick]; teacher, cost, hold_s: as
        :class:`SwitchGuard`; device: torch device.
    """

    def __init__(
        self,
        workcell: Workcell,
        perception_model: Any,
        bound: torch.Tensor,
        teacher: TeacherConfig = GUARD_TEACHER,
        cost: float = 0.0,
        device: str | torch.device = "cpu",
        hold_s: float = 0.0,
        near_points: NearPointsConfig | None = None,
    ) -> None:
        self.world = robot_world(workcell, device)
        self.guard = SwitchGuard(
            self.world, perception_model, workcell, bound.to(device), teacher, cost, hold_s
        )
        self._fresh = True
        self.near_points = near_points
        """With it, :meth:`unsafe` also takes the cloud and counts its obstacle returns next to the robot
        (:mod:`toolaware_core.perception.near_points`); None: the cells alone."""
        self._near = CloudNearPoints(workcell, near_points, device, self.world) if near_points else None

    def reset(self) -> None:
        """Restart the closing-speed estimate (a new episode or a jump in the scene)."""
        self._fresh = True

    @torch.no_grad()
    def unsafe(
        self,
        occupancy: torch.Tensor,
        proprio: torch.Tensor,
        q: np.ndarray,
        T_base_target: np.ndarray,
        tool_box: ToolBox,
        mode: str,
        points: np.ndarray | None = None,
        q_points: np.ndarray | None = None,
    ) -> bool:
        """Whether the guard fires this tick: occupancy (1, nx, ny, nz) and proprio (1, P) as the
        controller has them, joints q (nq,) [rad], the target flange pose (4, 4) in the base frame,
        the tool box and the mode (``engage`` or ``protective``); with ``near_points`` set, the cloud
        ``points`` (P, 3) world frame [m] and the joints ``q_points`` (nq,) it was taken at (default q),
        with which the robot's own returns are removed."""
        w = self.world
        dev = w.q.device
        w.q = torch.as_tensor(q, dtype=torch.float32, device=dev)[None]
        w.T_base_target = torch.as_tensor(T_base_target, dtype=torch.float32, device=dev)[None]
        w.tool.size = torch.as_tensor(tool_box.size, dtype=torch.float32, device=dev)[None]
        w.tool.offset = torch.as_tensor(tool_box.offset, dtype=torch.float32, device=dev)[None]
        near = None
        if self._near is not None and points is not None:
            near = self._near(points, q if q_points is None else q_points)
        m = torch.full((1,), float(MODE_PROTECTIVE if mode == "protective" else MODE_ENGAGE), device=dev)
        T_ee = w.kin.frame_transforms(w.q)[:, 0]
        err = (T_ee[:, :3, 3] - w.T_base_target[:, :3, 3]).norm(dim=-1)
        reset = torch.full((1,), self._fresh, dtype=torch.bool, device=dev)
        self._fresh = False
        fires = self.guard.unsafe(
            occupancy.to(dev), proprio.to(dev), w.q, m, w.nominal_action(), err, reset=reset, near_points=near
        )
        return bool(fires[0])


__all__ = ["GUARD_TEACHER", "RuntimeGuard", "SwitchGuard"]
