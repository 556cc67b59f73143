"""The sampling teacher's scene as the perception model sees it (no ground-truth obstacles).

:class:`~toolaware_core.policy.teacher.SamplingTeacher` scores candidate joint steps by their clearances
(``clearances_at``). Given the batched world itself it reads the true obstacle prisms and velocities:
a privileged teacher whose evasive steps the student cannot infer from its own inputs (docs/policy.md,
session 8: held-out departure error 0.58-0.68). :class:`PerceivedScene` answers the same question from
what the deployed system knows:

* the robot's capsules, its self-collision pairs, the tool box and the workcell's fixtures (the robot
  and workcell model, as the runtime has them);
* the obstacles as the cells the perception model predicts occupied this tick (probability above
  ``threshold``; cells inside a fixture are left to the fixture's geometry), each a point at the cell
  centre less ``cell_margin_m``.

Cells whose centre lies within ``shell_m`` of the body or the tool box now are left out: the camera's
returns of the robot itself fall there, and so do the decoder's false positives on the robot, which
move with the arm and hold it back (kept, they cost 10.87 points of Protective success on the 50
CPU episodes, derived; docs/policy.md, session 10). An obstacle inside that shell is not seen. Of the
rest, the ``max_points`` nearest to the body count (a bound on the cost per tick: a large obstacle next
to one link can crowd out a second one farther from another).

Near points (``update``'s ``near_points``, :mod:`toolaware_core.perception.near_points`): camera returns
next to the robot that the robot model says are not the robot's count as obstacle points too, each less
``point_margin_m``; they see inside the shell (docs/policy.md, session 13).

Motion: with ``closing_tau_s`` set, each capsule's (and the tool box's) closing speed is estimated at the
current joint positions from two consecutive ticks' cells (both filtered by the current shell, so the
arm's own motion through the shell does not count), each tick's change clipped to one cell and averaged
over ``closing_tau_s`` (a flickering cell cancels out; a steady approach at v crosses a cell every
res / v). ``clearances_at(q, ahead_s)`` subtracts ``max(0, speed) * ahead_s``. Without it the scene is
static and ``ahead_s`` is ignored.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from toolaware_core.errors import ToolawareError
from toolaware_core.geometry.sdf_torch import prism_sdf, segment_point_distance
from toolaware_core.perception.self_geometry import SelfDistance, voxel_centres_world
from toolaware_core.world import costs as C

FAR_M = 1.0
"""Clearance of a capsule when no perceived cell qualifies [m] (beyond any teacher ``d0``)."""


@dataclass(frozen=True)
class PerceivedSceneConfig:
    """Constants of :class:`PerceivedScene`."""

    threshold: float = 0.5
    """A cell is an obstacle where its predicted occupancy probability is above this."""
    shell_m: float = 0.055
    """Cells whose centre is within this of the body or tool box now are left out [m] (the
    perception inputs' self-shell: 5.5 cm on 5 cm cells)."""
    cell_margin_m: float = 0.025
    """A capsule's distance to an occupied cell is that to its centre less this [m] (half a 5 cm cell)."""
    fixture_margin_m: float = 0.0375
    """Cells whose centre lies within this of a fixture are the fixture's (its exact geometry counts
    instead) [m]."""
    max_points: int = 64
    """Occupied cells kept per env (the nearest to the body)."""
    point_margin_m: float = 0.01
    """A capsule's distance to a measured point next to the robot (``update``'s ``near_points``) is that
    to the point less this [m] (the camera's noise)."""
    closing_tau_s: float | None = None
    """Averaging time of the closing-speed estimate [s] (module docstring); None: a static scene."""
    clip_m: float = 0.3
    """Clearances are clipped to [-0.05, clip_m] before the closing speed is taken from them [m]."""

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold < 1.0:
            raise ToolawareError(f"perceived scene threshold: got {self.threshold}; allowed: in (0, 1)")
        for name in ("shell_m", "cell_margin_m", "fixture_margin_m", "point_margin_m"):
            v = getattr(self, name)
            if not v >= 0:
                raise ToolawareError(f"perceived scene {name}: got {v}; allowed: >= 0 [m]")
        if self.max_points < 1:
            raise ToolawareError(f"perceived scene max_points: got {self.max_points}; allowed: >= 1")
        if self.closing_tau_s is not None and not self.closing_tau_s > 0:
            raise ToolawareError(
                f"perceived scene closing_tau_s: got {self.closing_tau_s}; allowed: > 0 [s] or none"
            )
        if not self.clip_m > 0:
            raise ToolawareError(f"perceived scene clip_m: got {self.clip_m}; allowed: > 0 [m]")


class PerceivedScene:
    """Clearances of candidate configurations against the perceived obstacles (module docstring).

    It stands in for the world in :class:`~toolaware_core.policy.teacher.SamplingTeacher`: ``chain``,
    ``dt`` and ``nominal_action`` are the world's (the robot and its nominal IK), ``clearances_at``
    measures against the cells of the latest :meth:`update`.

    Args:
        world: the batched world (robot geometry: ``capsules_at``, ``cap_r``, ``self_pairs``,
            ``tool``; ``fixtures``, ``fixture_mask``, ``res``). Its obstacles are never read.
        self_distance: the perception model's voxel distance to body and tool box.
        centres_world: (nx, ny, nz, 3) voxel centres in the world frame [m].
        cfg: constants.
    """

    def __init__(
        self,
        world: Any,
        self_distance: SelfDistance,
        centres_world: np.ndarray,
        cfg: PerceivedSceneConfig | None = None,
    ) -> None:
        self.world = world
        self.cfg = cfg if cfg is not None else PerceivedSceneConfig()
        self.self_distance = self_distance
        dev = world.cap_r.device
        self.centres = torch.as_tensor(centres_world.reshape(-1, 3), dtype=torch.float32, device=dev)
        fx = world.fixtures
        if fx.shape[0]:
            d_fx = prism_sdf(self.centres[:, None], fx[None]).amin(-1)
            self.not_fixture = d_fx > self.cfg.fixture_margin_m
        else:
            self.not_fixture = torch.ones(self.centres.shape[0], dtype=torch.bool, device=dev)
        n = int(world.num_envs)
        self.points = torch.zeros(n, 1, 3, device=dev)
        self.valid = torch.zeros(n, 1, dtype=torch.bool, device=dev)
        self.margin = torch.zeros(n, 1, device=dev)
        """(N, P) what each point's distance is reduced by [m] (cells: ``cell_margin_m``; measured
        points: ``point_margin_m``)."""
        nc = int(world.cap_r.shape[0])
        self.closing = torch.zeros(n, nc + 1, device=dev)
        """(N, C + 1) estimated closing speed of the obstacles toward each capsule and the tool box [m/s]."""
        self._prev_occ: torch.Tensor | None = None
        self._prev_near: torch.Tensor | None = None

    @classmethod
    def for_perception(
        cls, world: Any, model: Any, workcell: Any, cfg: PerceivedSceneConfig | None = None
    ) -> PerceivedScene:
        """The scene of ``world`` seen through perception ``model`` (it needs its ``self_distance``);
        ``cfg`` default: :class:`PerceivedSceneConfig` defaults."""
        sd = getattr(model, "self_distance", None)
        if sd is None:
            raise ToolawareError(
                "teacher scene 'perceived': the perception model has no self-distance channel; allowed: a "
                "model built with config.self_distance on"
            )
        return cls(world, sd, voxel_centres_world(workcell), cfg)

    @property
    def chain(self) -> Any:
        """The world's kinematic chain."""
        return self.world.chain

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return float(self.world.dt)

    def nominal_action(self) -> torch.Tensor:
        """The world's nominal differential-IK step (q_des (N, nq))."""
        return self.world.nominal_action()  # type: ignore[no-any-return]

    def target_error_at(self, q: torch.Tensor) -> torch.Tensor:
        """The world's :meth:`~toolaware_core.world.BatchedWorld.target_error_at` (robot and targets are
        known; nothing perceived)."""
        return self.world.target_error_at(q)  # type: ignore[no-any-return]

    def _cells(
        self, occupancy: torch.Tensor, d_self: torch.Tensor, near_points: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The kept cells (N, k, 3) of an occupancy grid, and after them the measured points
        ``near_points`` (N, K, 3) where given; their validity (N, k + K) and margins (N, k + K) [m]."""
        n = occupancy.shape[0]
        ok = (occupancy.reshape(n, -1) > self.cfg.threshold) & self.not_fixture[None]
        ok &= d_self > self.cfg.shell_m
        k = min(self.cfg.max_points, d_self.shape[1])
        key = torch.where(ok, d_self, torch.full_like(d_self, float("inf")))
        near, idx = torch.topk(key, k, dim=1, largest=False)
        pts, valid = self.centres[idx], torch.isfinite(near)
        margin = torch.full_like(near, self.cfg.cell_margin_m)
        if near_points is None or near_points.shape[1] == 0:
            return pts, valid, margin
        seen = torch.isfinite(near_points).all(-1)
        return (
            torch.cat([pts, torch.where(seen[..., None], near_points, torch.zeros_like(near_points))], 1),
            torch.cat([valid, seen], 1),
            torch.cat([margin, torch.full_like(seen, self.cfg.point_margin_m, dtype=margin.dtype)], 1),
        )

    @torch.no_grad()
    def update(
        self,
        occupancy: torch.Tensor,
        proprio: torch.Tensor,
        reset: torch.Tensor | None = None,
        near_points: torch.Tensor | None = None,
    ) -> None:
        """Take this tick's predicted occupancy (N, nx, ny, nz) (probabilities) at proprio (N, P) (the
        world's current state); ``reset`` (N,) bool: envs whose episode just began (their closing-speed
        estimate restarts); ``near_points`` (N, K, 3): the measured obstacle returns next to the robot
        (:mod:`toolaware_core.perception.near_points`; rows of inf: none), which count besides the cells
        and see inside the shell."""
        n = occupancy.shape[0]
        d_self = self.self_distance(proprio).reshape(n, -1)
        self.points, self.valid, self.margin = self._cells(occupancy, d_self, near_points)
        tau = self.cfg.closing_tau_s
        if tau is None:
            return
        if self._prev_occ is not None:
            q = self.world.q
            geom = self._geometry(q[:, None])  # both ticks' cells are measured from the current pose
            c_new = self._clear_now(q, self.points, self.valid, self.margin, geom)
            c_old = self._clear_now(q, *self._cells(self._prev_occ, d_self, self._prev_near), geom)
            res = float(self.world.res)
            change = (c_old - c_new).clamp(-res, res) / self.dt
            alpha = min(1.0, self.dt / tau)
            self.closing = (1.0 - alpha) * self.closing + alpha * change
        if reset is not None:
            self.closing = torch.where(reset[:, None], torch.zeros_like(self.closing), self.closing)
        self._prev_occ = occupancy
        self._prev_near = near_points

    def _clear_now(
        self,
        q: torch.Tensor,
        points: torch.Tensor,
        valid: torch.Tensor,
        margin: torch.Tensor,
        geom: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """(N, C + 1) clipped clearances of the capsules and the tool box at q (N, nq) to given cells
        (``geom``: :meth:`_geometry` of ``q[:, None]`` when the caller has it)."""
        body, tool, _ = self._point_clearances(q[:, None], points, valid, margin, geom)
        return torch.cat([body, tool[:, None]], 1).clamp(-0.05, self.cfg.clip_m)

    def _geometry(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Capsule ends (N M, C, 3) x 2 and tool box corners (N M, 8, 3), world frame, at q (N, M, nq)."""
        N, M, nq = q.shape
        a, b, T_we = self.world.capsules_at(q.reshape(N * M, nq))
        corners = self.world.tool.corners().repeat_interleave(M, 0)
        corners = corners @ T_we[:, :3, :3].transpose(-1, -2) + T_we[:, None, :3, 3]
        return a, b, corners

    def _point_clearances(
        self,
        q: torch.Tensor,
        points: torch.Tensor,
        valid: torch.Tensor,
        margin: torch.Tensor,
        geom: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        """Capsule (N M, C) and tool-corner (N M,) distances [m] at q (N, M, nq) to the points alone
        (each less its ``margin`` (N, P)), and the geometry they were measured on (:meth:`_geometry`;
        ``geom``: given, not recomputed)."""
        M = q.shape[1]
        a, b, corners = self._geometry(q) if geom is None else geom
        pts = points.repeat_interleave(M, 0)
        ok = valid.repeat_interleave(M, 0)
        mg = margin.repeat_interleave(M, 0)[:, None]  # (B, 1, P)
        d = segment_point_distance(a, b, pts) - self.world.cap_r[None, :, None] - mg
        body = torch.where(ok[:, None], d, torch.full_like(d, FAR_M)).amin(-1)
        dc = (corners[:, :, None] - pts[:, None]).norm(dim=-1) - mg  # (B, 8, P)
        tool = torch.where(ok[:, None], dc, torch.full_like(dc, FAR_M)).amin(-1).amin(-1)
        return body, tool, (a, b, corners)

    @torch.no_grad()
    def clearances_at(
        self, q: torch.Tensor, ahead_s: float | torch.Tensor = 0.0
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Clearances of candidate configurations q (N, M, nq) [rad], in the layout of
        :meth:`BatchedWorld.clearances_at`: body (N, M, C) [m] (perceived cells and fixtures), tool
        (N, M) (the tool box corners' distance less the tool constraint's half-voxel margin) [m],
        self_hit (N, M) bool. The cells move toward each capsule by its closing speed times ``ahead_s``
        (``closing_tau_s``; otherwise ``ahead_s`` is ignored); ``ahead_s`` may be an (M,) tensor, one time
        per candidate."""
        w = self.world
        N, M, nq = q.shape
        if N != self.points.shape[0]:
            raise ToolawareError(f"q: got {N} envs; allowed: {self.points.shape[0]} (the last update's)")
        if isinstance(ahead_s, torch.Tensor) and ahead_s.shape != (M,):
            raise ToolawareError(f"ahead_s: got shape {tuple(ahead_s.shape)}; allowed: a float or ({M},)")
        body, tool, (a, b, corners) = self._point_clearances(q, self.points, self.valid, self.margin)
        if isinstance(ahead_s, torch.Tensor) and self.cfg.closing_tau_s is not None:
            v = (self.closing.clamp(min=0.0)[:, None] * ahead_s.to(body)[None, :, None]).reshape(N * M, -1)
            body = body - v[:, :-1]
            tool = tool - v[:, -1]
        elif not isinstance(ahead_s, torch.Tensor) and ahead_s and self.cfg.closing_tau_s is not None:
            v = self.closing.clamp(min=0.0).repeat_interleave(M, 0) * float(ahead_s)
            body = body - v[:, :-1]
            tool = tool - v[:, -1]
        if w.fixtures.shape[0]:
            none = torch.zeros(N * M, 0, w.fixtures.shape[1], device=q.device)
            off = torch.zeros(N * M, 0, dtype=torch.bool, device=q.device)
            body = torch.minimum(
                body, C.capsule_clearance(a, b, w.cap_r, none, off, w.fixtures, w.fixture_mask)
            )
            tool = torch.minimum(tool, C.scene_sdf(corners, none, off, w.fixtures).amin(-1))
        tool = tool - w.res / 2
        self_hit = C.self_collision(a, b, w.cap_r, w.self_pairs)
        return body.view(N, M, -1), tool.view(N, M), self_hit.view(N, M)


__all__ = ["FAR_M", "PerceivedScene", "PerceivedSceneConfig"]
