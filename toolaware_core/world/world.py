"""``BatchedWorld``: N training environments of one workcell in torch (CPU or CUDA), docs/interfaces.md.

One tick (``dt = 1 / control.rate_hz``) of :meth:`BatchedWorld.step`:

1. the joint servo moves toward ``q_des`` (:mod:`toolaware_core.world.dynamics`);
2. obstacles move at constant velocity and bounce off the workspace footprint's edges;
3. costs (:mod:`.costs`) and rewards (:mod:`.rewards`) of the transition;
4. done envs (10 s time-out, or a body collision when ``terminate_on_collision``) are reset, so
   ``obs`` is then the first observation of the new episode;
5. on camera ticks (every ``camera_every``; and for envs just reset) every camera casts its rays
   and the returns are voxelized; labels (ESDF, occupancy, visibility) are computed for ``obs``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch

from toolaware_core.errors import ToolawareError
from toolaware_core.geometry.sdf_torch import prism_sdf, segment_prism_distance
from toolaware_core.perception.features import (
    JOINT_HISTORY,
    MODE_ENGAGE,
    MODE_PROTECTIVE,
    build_proprio,
    target_velocity,
)
from toolaware_core.perception.near_points import near_obstacle_points
from toolaware_core.perception.voxelizer import UNSEEN
from toolaware_core.robot.chain import KinematicChain, load_chain
from toolaware_core.robot.fk_torch import BatchedKinematics
from toolaware_core.workcell.schema import Workcell
from toolaware_core.world import costs as C
from toolaware_core.world.camera import DepthCamera, DynamicPrimitives
from toolaware_core.world.config import WorldConfig
from toolaware_core.world.dynamics import JointServo
from toolaware_core.world.nominal_ik import diff_ik_step_batched, nominal_ik_config
from toolaware_core.world.rewards import compute_rewards
from toolaware_core.world.scene import (
    ToolSample,
    bounce,
    fixture_prisms,
    sample_obstacle_candidates,
    sample_tools,
)
from toolaware_core.world.targets import build_target_pool
from toolaware_core.world.voxels import EsdfGrid, scatter_occupancy


@dataclass
class WorldObs:
    """Observation of N envs (base frame for poses; see docs/interfaces.md).

    Attributes:
        voxels: (N, nx, ny, nz) float32 observation grid of the latest camera frame (robot and tool
            included): 1 = a return falls in the cell, 0 = the cameras saw the cell's centre and no return
            falls in it, ``UNSEEN`` (-1) = no camera saw it (behind a surface or out of view). Occupancy
            consumers read ``voxels > 0.5``; a perception model clamps at 0 unless it reads visibility.
        new_frame: (N,) bool, True where a camera frame arrived this tick.
        q, dq: (N, nq) joint positions [rad] and velocities [rad/s].
        q_hist: (N, H, nq) joint positions, newest first (H = JOINT_HISTORY).
        T_base_ee: (N, 4, 4) flange pose; T_base_target: (N, 4, 4) target flange pose.
        tool_size, tool_offset: (N, 3) tool box edge lengths and centre in the flange frame [m].
        mode: (N,) float, MODE_ENGAGE (0) or MODE_PROTECTIVE (1).
        proprio: (N, P) from ``build_proprio``.
        target_velocity: (N, 3) the target flange position's velocity [m/s] (``features.target_velocity``:
            a sweeping target's; 0 for a fixed one and on an episode's first tick).
        near_points: (N, K, 3) world-frame obstacle returns next to the robot in the latest frame
            (``WorldConfig.near_points``; rows of inf: none; K = 0 when off).
    """

    voxels: torch.Tensor
    new_frame: torch.Tensor
    q: torch.Tensor
    dq: torch.Tensor
    q_hist: torch.Tensor
    T_base_ee: torch.Tensor
    T_base_target: torch.Tensor
    tool_size: torch.Tensor
    tool_offset: torch.Tensor
    mode: torch.Tensor
    proprio: torch.Tensor
    near_points: torch.Tensor
    target_velocity: torch.Tensor


@dataclass
class WorldLabels:
    """Ground truth for ``obs`` (robot and tool excluded from occupancy and ESDF).

    Attributes:
        occupancy: (N, nx, ny, nz) bool, the cell's cube may hold a point of an obstacle or fixture
            surface: ESDF at the voxel centre < half the cell diagonal (``occupancy_radius``), so every
            cell a camera return of the scene can fall into is occupied.
        visible: (N, nx, ny, nz) bool, voxel centres the cameras saw in the latest frame.
        esdf: (N, nx, ny, nz) float32 [m], signed distance of the centre to obstacles and fixtures.
    """

    occupancy: torch.Tensor
    visible: torch.Tensor
    esdf: torch.Tensor


@dataclass
class StepOutput:
    """What :meth:`BatchedWorld.step` returns.

    Attributes:
        obs: observations (of the new episode where an env was reset).
        rewards: the four paper terms (REWARD_NAMES), each (N,).
        reward: (N,) their sum.
        costs: (N, 4) float 0/1 in COST_NAMES order.
        dones: (N,) bool, episode ended (time-out or terminal collision).
        timeouts: (N,) bool, ended by the 10 s time limit.
        labels: ground truth for ``obs``.
        info: diagnostics: ``min_clearance`` (N,) [m] body-to-scene distance (exact below 0.1 m, a lower
            bound above), ``tool_clearance`` (N,)
            smallest tool corner ESDF [m], ``ee_speed`` (N,) [m/s], ``episode_step`` (N,).
    """

    obs: WorldObs
    rewards: dict[str, torch.Tensor]
    reward: torch.Tensor
    costs: torch.Tensor
    dones: torch.Tensor
    timeouts: torch.Tensor
    labels: WorldLabels
    info: dict[str, torch.Tensor]


def occupancy_radius(resolution: float) -> float:
    """ESDF below which a voxel is labelled occupied [m]: half the cell diagonal, res * sqrt(3) / 2.

    Every point of a cell's cube lies within this distance of its centre, so a cell that holds a
    point of an obstacle's or the table's surface (where the camera's returns fall) is occupied, and
    the label is conservative (a cell whose circumscribed sphere touches an obstacle counts). A
    tighter radius (the cube's inscribed sphere, res / 2) would leave out half the cells the camera
    marks and, with the table top on a cell face, the table's own layer by float rounding."""
    return float(resolution) * math.sqrt(3.0) / 2.0


def _tf(T: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Apply transforms (N, 4, 4) to points (N, k, 3)."""
    return p @ T[:, :3, :3].transpose(-1, -2) + T[:, None, :3, 3]


class BatchedWorld:
    """N environments of a workcell, batched in torch (see the module docstring and docs/world.md).

    Args:
        workcell: the cell.
        num_envs: N.
        device: ``cpu`` or ``cuda``.
        seed: seed of the world's random generator.
        camera_every: a camera frame every this many ticks (default 2: 25 Hz at 50 Hz control).
        mode: None to draw Engage/Protective per episode (probability 1/2), or a fixed mode value.
        config: the remaining settings.
    """

    def __init__(
        self,
        workcell: Workcell,
        num_envs: int,
        device: str | torch.device = "cpu",
        seed: int = 0,
        camera_every: int | None = None,
        mode: float | None = None,
        config: WorldConfig | None = None,
    ) -> None:
        if num_envs < 1:
            raise ToolawareError(f"num_envs: got {num_envs}; allowed: an integer >= 1")
        cfg = config or WorldConfig()
        if camera_every is not None:
            cfg = replace(cfg, camera_every=camera_every)
        self.cfg = cfg
        self.workcell = wc = workcell
        self.num_envs = N = num_envs
        self.device = dev = torch.device(device)
        self.fixed_mode = mode
        f = torch.float32
        self.dt = wc.dt
        self.episode_steps = int(round(wc.control.episode_s * wc.control.rate_hz))
        self.res = wc.workspace.resolution
        self.grid_shape = wc.grid_shape
        self.n_voxels = int(np.prod(self.grid_shape))
        self.gen = torch.Generator(device=dev)
        self.gen.manual_seed(seed)
        # robot
        self.chain: KinematicChain = load_chain(wc)
        self.kin = BatchedKinematics(self.chain, device=dev, dtype=f)
        ch = self.chain
        self.nq = ch.nq
        self.q_lower = torch.as_tensor(ch.q_lower, dtype=f, device=dev)
        self.q_upper = torch.as_tensor(ch.q_upper, dtype=f, device=dev)
        self.dq_max = torch.as_tensor(ch.dq_max, dtype=f, device=dev)
        self.servo = JointServo(self.q_lower, self.q_upper, self.dq_max, self.dt, cfg.servo)
        self.T_world_base = torch.as_tensor(ch.T_world_base, dtype=f, device=dev)
        cj, p0, p1, rad = [], [], [], []
        for c in ch.capsules:
            j = ch.link_joint[c.link]
            T = ch.T_joint_link[c.link]
            cj.append(j + 1)
            p0.append(T[:3, :3] @ c.p0 + T[:3, 3])
            p1.append(T[:3, :3] @ c.p1 + T[:3, 3])
            rad.append(c.radius)
        self.cap_joint = torch.as_tensor(cj, device=dev)
        self.cap_p0_j = torch.as_tensor(np.array(p0), dtype=f, device=dev)
        self.cap_p1_j = torch.as_tensor(np.array(p1), dtype=f, device=dev)
        self.cap_r = torch.as_tensor(rad, dtype=f, device=dev)
        self.self_pairs = torch.as_tensor(ch.self_collision_pairs(), dtype=torch.long, device=dev).reshape(
            -1, 2
        )
        # scene
        self.fixtures, self.fixture_cyl = fixture_prisms(wc.fixtures, dev)
        on_base = torch.as_tensor([cj_ == 0 for cj_ in cj], device=dev)
        self.fixture_mask = (~on_base)[:, None].expand(len(cj), self.fixtures.shape[0]).contiguous()
        ws = wc.workspace
        self.ws_centre_xy = torch.tensor(ws.pose.xyz[:2], dtype=f, device=dev)
        self.ws_half_xy = torch.tensor([ws.size[0] / 2, ws.size[1] / 2], dtype=f, device=dev)
        self.ws_yaw = ws.pose.rpy[2]
        self.K = wc.obstacles.count_max
        self.esdf_grid = EsdfGrid(wc, self.fixtures, dev)
        self.cameras = [
            DepthCamera(wc, cam, (self.fixtures, self.fixture_cyl), cfg.camera, dev) for cam in wc.cameras
        ]
        self.rays_per_frame = sum(c.n_rays for c in self.cameras)
        """Rays cast per env per camera frame (all cameras)."""
        self.ik_cfg = nominal_ik_config(wc, cfg.ik_gain, cfg.ik_speed_margin)
        self.pool = build_target_pool(wc.targets, ch, self.kin, cfg.target_pool, self.gen, self._pool_valid)
        self.pool_T = self.kin.frame_transforms(self.pool)[:, 0]
        self.pool_T_world = self.T_world_base @ self.pool_T
        self.tick = 0
        self._alloc(N)
        self.reset(seed)

    # ------------------------------------------------------------ kinematics
    def _capsules(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Capsule segments (N, C, 3) x 2 in the world and T_world_ee (N, 4, 4) at q (N, nq).

        Also keeps T_base_ee (N, 4, 4) in ``self._last_T_be`` (reused by the observation)."""
        n = q.shape[0]
        Tj = self.kin.joint_transforms(q)
        T_base_ee = self.kin.frame_transforms(q, Tj)[:, 0]
        Tw = self.T_world_base @ torch.cat([torch.eye(4, device=q.device).expand(n, 1, 4, 4), Tj], 1)
        Tc = Tw[:, self.cap_joint]  # (N, C, 4, 4)
        R, t = Tc[..., :3, :3], Tc[..., :3, 3]
        a = (R @ self.cap_p0_j[None, :, :, None]).squeeze(-1) + t
        b = (R @ self.cap_p1_j[None, :, :, None]).squeeze(-1) + t
        self._last_T_be = T_base_ee
        return a, b, self.T_world_base @ T_base_ee

    def _pool_valid(self, q: torch.Tensor) -> torch.Tensor:
        """Pool filter: no self-collision, no non-base capsule touching a fixture."""
        a, b, _ = self._capsules(q)
        ok = ~C.self_collision(a, b, self.cap_r, self.self_pairs)
        if self.fixtures.shape[0]:
            empty = torch.zeros(q.shape[0], 0, 9, device=q.device)
            d = C.capsule_clearance(
                a, b, self.cap_r, empty, empty[..., 0].bool(), self.fixtures, self.fixture_mask
            )
            ok &= (d > 0.0).all(-1)
        return ok

    # ------------------------------------------------------------ state
    def _alloc(self, n: int) -> None:
        dev, f, nq = self.device, torch.float32, self.nq
        z = lambda *s: torch.zeros(*s, dtype=f, device=dev)  # noqa: E731
        self.q, self.dq = z(n, nq), z(n, nq)
        self.q_hist = z(n, JOINT_HISTORY, nq)
        self.q_des_prev, self.q_des_prev2 = z(n, nq), z(n, nq)
        self.T_base_target = torch.eye(4, device=dev).repeat(n, 1, 1)
        self.mode = z(n)
        self.steps = torch.zeros(n, dtype=torch.long, device=dev)
        self.time_limit = torch.full((n,), self.episode_steps, dtype=torch.long, device=dev)
        self.sweep_p0, self.sweep_p1, self.sweep_v = z(n, 3), z(n, 3), z(n)
        self.p_ee_prev = z(n, 3)
        self.p_target_prev, self.target_vel = z(n, 3), z(n, 3)
        self.obst = z(n, self.K, 9)
        self.obst_cyl = torch.zeros(n, self.K, dtype=torch.bool, device=dev)
        self.obst_on = torch.zeros(n, self.K, dtype=torch.bool, device=dev)
        self.obst_vel = z(n, self.K, 2)
        self.tool: ToolSample = sample_tools(self.workcell, n, self.gen, dev)
        self.voxels = torch.full((n, self.n_voxels), UNSEEN, device=dev)  # the observation grid (WorldObs)
        self.visible = torch.zeros(n, self.n_voxels, dtype=torch.bool, device=dev)
        self.new_frame = torch.zeros(n, dtype=torch.bool, device=dev)
        k = self.cfg.near_points.count if self.cfg.near_points is not None else 0
        self.near_points = torch.full((n, k, 3), float("inf"), dtype=f, device=dev)

    def reset(self, seed: int | None = None) -> WorldObs:
        """Reset every env (reseeding the generator when ``seed`` is given); returns the first obs."""
        if seed is not None:
            self.gen.manual_seed(seed)
        self._buf: dict[str, torch.Tensor] | None = None
        self._buf_used = self._buf_size = 0
        self.tick = 0
        idx = torch.arange(self.num_envs, device=self.device)
        self._reset_envs(idx)
        self._frame(idx)
        self.new_frame = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        self._labels = self._compute_labels()
        return self._obs()

    def stagger_time_limits(self, generator: torch.Generator | None = None) -> None:
        """Cut each env's current episode to a random length, uniform in 1 .. ``episode_steps`` ticks.

        After a full :meth:`reset` every env starts together, and where most episodes run to the time
        limit they keep ending together: a training batch then holds a whole batch of episode starts
        every 10 s of simulated time (policy training's KL spikes, docs/policy.md, session 18). Staggered
        first episodes spread the resets (rsl_rl's ``init_at_random_ep_len``). Only the current episodes
        are cut, as time-outs (their values are bootstrapped); every later episode gets the full limit.
        ``generator``: where the lengths come from (default: the world's own generator, on its device).
        """
        g = generator if generator is not None else self.gen
        lim = torch.randint(1, self.episode_steps + 1, (self.num_envs,), generator=g, device=g.device)
        self.time_limit = lim.to(self.device)

    def _reset_envs(self, idx: torch.Tensor) -> None:
        """Start a new episode in envs ``idx`` (tool, mode, start, target, obstacles).

        A full reset samples N episodes at once; partial resets (done envs) take pre-sampled episodes
        from a buffer refilled ``max(32, N / 8)`` at a time, so a tick with a few done envs costs a
        few index operations instead of a full sampling pass (kernel launches dominate on a GPU).
        """
        n = int(idx.numel())
        if n == 0:
            return
        if n == self.num_envs:
            ep = self._sample_episodes(n)
        else:
            if self._buf is None or self._buf_used + n > self._buf_size:
                self._buf_size = max(32, self.num_envs // 8, n)
                self._buf = self._sample_episodes(self._buf_size)
                self._buf_used = 0
            ep = {k: v[self._buf_used : self._buf_used + n] for k, v in self._buf.items()}
            self._buf_used += n
        for name in self.tool.__dataclass_fields__:
            setattr(self.tool, name, getattr(self.tool, name).index_put((idx,), ep["tool_" + name]))
        q0 = ep["q0"]
        self.mode = self.mode.index_put((idx,), ep["mode"])
        self.q = self.q.index_put((idx,), q0)
        self.dq = self.dq.index_put((idx,), torch.zeros_like(q0))
        self.q_hist = self.q_hist.index_put((idx,), q0[:, None].expand(n, JOINT_HISTORY, self.nq))
        self.q_des_prev = self.q_des_prev.index_put((idx,), q0)
        self.q_des_prev2 = self.q_des_prev2.index_put((idx,), q0)
        self.T_base_target = self.T_base_target.index_put((idx,), ep["T_t"])
        self.p_target_prev = self.p_target_prev.index_put((idx,), ep["T_t"][:, :3, 3])
        self.target_vel = self.target_vel.index_fill(0, idx, 0.0)
        for name in ("sweep_p0", "sweep_p1", "sweep_v"):
            setattr(self, name, getattr(self, name).index_put((idx,), ep[name]))
        self.steps = self.steps.index_put((idx,), torch.zeros(n, dtype=torch.long, device=self.device))
        self.time_limit = self.time_limit.index_fill(0, idx, self.episode_steps)
        self._reset_T_be = ep["T_be"]
        self.p_ee_prev = self.p_ee_prev.index_put((idx,), ep["p_ee"])
        if self.K:
            for name in ("obst", "obst_cyl", "obst_vel", "obst_on"):
                setattr(self, name, getattr(self, name).index_put((idx,), ep[name]))

    def _sample_episodes(self, n: int) -> dict[str, torch.Tensor]:
        """Initial states of ``n`` new episodes (tensors with a leading dim n)."""
        dev, gen, wc = self.device, self.gen, self.workcell
        tool = sample_tools(wc, n, gen, dev)
        ep = {"tool_" + k: getattr(tool, k) for k in tool.__dataclass_fields__}
        if self.fixed_mode is None:
            ep["mode"] = torch.where(
                torch.rand(n, generator=gen, device=dev) < 0.5, MODE_ENGAGE, MODE_PROTECTIVE
            )
        else:
            ep["mode"] = torch.full((n,), float(self.fixed_mode), device=dev)
        P, tries = self.pool.shape[0], 8
        corners = tool.corners()  # (n, 8, 3) flange frame
        i_s = self._pick_clear(torch.randint(0, P, (n, tries), generator=gen, device=dev), corners)
        step = torch.randint(1, max(P, 2), (n, tries), generator=gen, device=dev)
        i_t = self._pick_clear((i_s[:, None] + step) % P, corners)
        ep["q0"] = q0 = self.pool[i_s]
        T_t = self.pool_T[i_t]  # the final target
        a, b, T_we = self._capsules(q0)
        ep["T_be"] = T_be = self._last_T_be
        ep["p_ee"] = T_we[:, :3, 3]
        # sweeping targets start at the start EE position and move to the final target
        # (drawn only when on: the random scenes of a world without sweeps stay as they were)
        v = torch.zeros(n, device=dev)
        if self.cfg.sweep_fraction > 0:
            lo, hi = self.cfg.sweep_speed_mps
            on = torch.rand(n, generator=gen, device=dev) < self.cfg.sweep_fraction
            v = torch.where(on, lo + (hi - lo) * torch.rand(n, generator=gen, device=dev), v)
        sweeps = v > 0
        ep["sweep_v"] = v
        ep["sweep_p0"], ep["sweep_p1"] = T_be[:, :3, 3].clone(), T_t[:, :3, 3].clone()
        T_first = T_t.clone()
        T_first[:, :3, 3] = torch.where(sweeps[:, None], T_be[:, :3, 3], T_t[:, :3, 3])
        ep["T_t"] = T_first
        if self.K:  # in chunks of envs: the candidate tests are (n, K, tries, capsules, samples) large
            # (obstacles keep clear of the final target and head for / block the whole path)
            per_env = self.K * self.cfg.obstacle_tries * len(self.chain.capsules) * 17
            chunk = max(1, 16_000_000 // per_env)
            T_wt = self.T_world_base @ T_t
            parts = [
                self._place_obstacles(corners[sl], a[sl], b[sl], T_we[sl], T_wt[sl])
                for sl in (slice(s, s + chunk) for s in range(0, n, chunk))
            ]
            for i, name in enumerate(("obst", "obst_cyl", "obst_vel", "obst_on")):
                ep[name] = torch.cat([p[i] for p in parts])
        return ep

    def _pick_clear(self, cand: torch.Tensor, corners: torch.Tensor) -> torch.Tensor:
        """First pool index of ``cand`` (n, tries) whose tool box (corners (n, 8, 3), flange frame) is
        more than half a voxel plus 1 cm from the fixtures (else the first candidate)."""
        if self.fixtures.shape[0] == 0:
            return cand[:, 0]
        T = self.pool_T_world[cand]  # (n, tries, 4, 4)
        pts = corners[:, None] @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]  # (n, tries, 8, 3)
        d = prism_sdf(pts[..., None, :], self.fixtures).amin(-1).amin(-1)  # (n, tries)
        ok = d > self.res / 2 + 0.01
        first = torch.argmax(ok.int(), dim=-1)
        return torch.gather(cand, 1, first[:, None]).squeeze(1)

    def _place_obstacles(
        self,
        corners_f: torch.Tensor,
        a: torch.Tensor,
        b: torch.Tensor,
        T_we: torch.Tensor,
        T_wt: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Choose, per obstacle slot, the first candidate that keeps the start and the target clear.

        Args: tool corners (n, 8, 3) flange frame, start capsules a, b (n, C, 3), T_world_ee and
        T_world_target (n, 4, 4). Returns prisms, cylinder flags, velocities and presence (n, K, ...).
        """
        cfg, wc = self.cfg, self.workcell
        n, Tn = int(a.shape[0]), cfg.obstacle_tries
        mid = (T_we[:, :2, 3] + T_wt[:, :2, 3]) / 2
        cand = sample_obstacle_candidates(
            wc,
            n,
            Tn,
            mid,
            cfg.toward_time_s,
            self.gen,
            self.device,
            block_path_fraction=cfg.block_path_fraction,
            path_ends=(T_we[:, :3, 3], T_wt[:, :3, 3]),
        )
        pr = cand.prism  # (n, K, T, 9)
        # inside the workspace footprint
        c, s = np.cos(self.ws_yaw), np.sin(self.ws_yaw)
        dx, dy = pr[..., 0] - self.ws_centre_xy[0], pr[..., 1] - self.ws_centre_xy[1]
        inside = ((c * dx + s * dy).abs() <= self.ws_half_xy[0]) & (
            (-s * dx + c * dy).abs() <= self.ws_half_xy[1]
        )
        # target clearance (ESDF at the target flange position > min_clearance_m), and the tool box at
        # the target clear of the tool-violation band (corners and centre farther than half a voxel
        # plus 1 cm), so that every target can be reached in Protective mode too
        d_t = prism_sdf(T_wt[:, None, None, :3, 3], pr)
        ok = inside & (d_t > wc.targets.min_clearance_m)
        box_f = torch.cat([corners_f, corners_f.mean(1, keepdim=True)], 1)  # (n, 9, 3) flange frame
        d_tt = prism_sdf(_tf(T_wt, box_f)[:, None, None], pr[:, :, :, None]).amin(-1)
        ok &= d_tt > self.res / 2 + 0.01
        # start robot clearance: capsules and tool box corners
        d_r = segment_prism_distance(a[:, None, None], b[:, None, None], pr[:, :, :, None], rounds=3)
        d_r = (d_r - self.cap_r).amin(-1)
        corners = _tf(T_we, corners_f)  # (n, 8, 3)
        d_c = prism_sdf(corners[:, None, None], pr[:, :, :, None]).amin(-1)
        ok &= (d_r > cfg.obstacle_robot_clearance_m) & (d_c > cfg.obstacle_robot_clearance_m)
        first = torch.argmax(ok.int(), dim=-1)  # first valid try (0 if none)
        any_ok = ok.any(-1)

        def pick(x: torch.Tensor) -> torch.Tensor:
            g = first.view(*first.shape, 1, *([1] * (x.dim() - 3)))
            return torch.gather(x, 2, g.expand(*x.shape[:2], 1, *x.shape[3:])).squeeze(2)

        return pick(pr), pick(cand.is_cyl), pick(cand.velocity), cand.present & any_ok

    # ------------------------------------------------------------ sensing
    def _primitives(self, idx: torch.Tensor) -> DynamicPrimitives:
        """The moving geometry of envs ``idx``: robot and cable capsules, tool boxes, obstacles."""
        q = self.q[idx]
        a, b, T_we = self._capsules(q)
        n, Cn = a.shape[:2]
        tool = self.tool
        ca = _tf(T_we, tool.cable_p0[idx])
        cb = _tf(T_we, tool.cable_p1[idx])
        R = T_we[:, :3, :3]
        return DynamicPrimitives(
            cap_p0=torch.cat([a, ca], 1),
            cap_p1=torch.cat([b, cb], 1),
            cap_r=torch.cat([self.cap_r.expand(n, Cn), tool.cable_radius[idx]], 1),
            cap_on=torch.cat(
                [torch.ones(n, Cn, dtype=torch.bool, device=self.device), tool.cable_active[idx]], 1
            ),
            box_c=_tf(T_we, tool.part_centre[idx]),
            box_R=R[:, None].expand(n, tool.part_half.shape[1], 3, 3),
            box_h=tool.part_half[idx],
            box_on=tool.part_active[idx],
            prism=self.obst[idx],
            prism_cyl=self.obst_cyl[idx],
            prism_on=self.obst_on[idx],
        )

    def _frame(self, idx: torch.Tensor) -> None:
        """Cast a camera frame for envs ``idx``: voxels and visibility (in chunks of envs that bound
        the rays per chunk to ``camera.env_chunk_rays``)."""
        if idx.numel() == 0:
            return
        chunk = max(1, self.cfg.camera.env_chunk_rays // max(self.rays_per_frame, 1))
        occs, viss, nears = [], [], []
        for a in range(0, int(idx.numel()), chunk):
            sub = idx[a : a + chunk]
            prims = self._primitives(sub)
            occ = torch.zeros(sub.numel(), self.n_voxels, device=self.device)
            vis = torch.zeros(sub.numel(), self.n_voxels, dtype=torch.bool, device=self.device)
            pts = []
            for cam in self.cameras:
                t_clean = cam.cast(prims)
                tn, ret = cam.returns(t_clean, self.gen)
                ok, flat = cam.voxel_indices_of(tn, ret)
                occ = torch.maximum(occ, scatter_occupancy(flat, ok, self.n_voxels))
                vis |= cam.visible(t_clean)
                if self.cfg.near_points is not None:
                    pts.append(cam.points_of(tn, ret))
            occs.append(occ)
            viss.append(vis)
            if pts:
                nears.append(self._near_points(sub, torch.cat(pts, 1)))
        occ, vis = (occs[0], viss[0]) if len(occs) == 1 else (torch.cat(occs), torch.cat(viss))
        occ = torch.where(vis | (occ > 0.5), occ, UNSEEN)  # the observation grid, once per frame
        if idx.numel() == self.num_envs:
            self.voxels, self.visible = occ, vis
        else:
            self.voxels = self.voxels.index_put((idx,), occ)
            self.visible = self.visible.index_put((idx,), vis)
        if nears:
            near = torch.cat(nears)
            self.near_points = (
                near if idx.numel() == self.num_envs else self.near_points.index_put((idx,), near)
            )

    def _near_points(self, idx: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """The obstacle returns next to the robot (``WorldConfig.near_points``) of envs ``idx`` among
        their frame's ``points`` (n, R, 3), at the current joint positions."""
        a, b, T_we = self.capsules_at(self.q[idx])
        return near_obstacle_points(
            points,
            a,
            b,
            self.cap_r,
            T_we,
            self.tool.size[idx],
            self.tool.offset[idx],
            self.fixtures,
            self.cfg.near_points,
        )

    def point_cloud(self, env: int = 0) -> torch.Tensor:
        """Noisy world-frame returns (M, 3) [m] of every camera for one env (for pictures and checks)."""
        idx = torch.tensor([env], device=self.device)
        prims = self._primitives(idx)
        out = []
        for cam in self.cameras:
            p = cam.points(cam.cast(prims), self.gen)[0]
            out.append(p[torch.isfinite(p).all(-1)])
        return torch.cat(out)

    def _compute_labels(self) -> WorldLabels:
        shape = (self.num_envs, *self.grid_shape)
        if not self.cfg.labels:
            z = torch.zeros(shape, device=self.device)
            return WorldLabels(z.bool(), self.visible.reshape(shape), z)
        esdf = self.esdf_grid(self.obst, self.obst_on).reshape(shape)
        return WorldLabels(esdf < occupancy_radius(self.res), self.visible.reshape(shape), esdf)

    def _obs(self, T_base_ee: torch.Tensor | None = None) -> WorldObs:
        if T_base_ee is None:
            T_base_ee = self.kin.frame_transforms(self.q)[:, 0]
        ts = self.tool
        proprio = build_proprio(self.q_hist, T_base_ee, self.T_base_target, ts.size, ts.offset, self.mode)
        return WorldObs(
            voxels=self.voxels.reshape(self.num_envs, *self.grid_shape),
            new_frame=self.new_frame,
            q=self.q,
            dq=self.dq,
            q_hist=self.q_hist,
            T_base_ee=T_base_ee,
            T_base_target=self.T_base_target,
            tool_size=ts.size,
            tool_offset=ts.offset,
            mode=self.mode,
            proprio=proprio,
            near_points=self.near_points,
            target_velocity=self.target_vel,
        )

    def capsules_at(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The robot's capsule segments (B, C, 3) x 2 and T_world_ee (B, 4, 4) at joint positions
        q (B, nq) [rad], world frame [m], leaving the current state as it is (robot geometry only: no
        obstacle is read; radii in ``cap_r``)."""
        T_keep = self._last_T_be
        out = self._capsules(q)
        self._last_T_be = T_keep
        return out

    def clearances(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Ground-truth clearances at the current joint positions, (N,) each [m]: the body capsules to
        the obstacles (fixtures left out: the arm always stands next to the table), and the tool box's
        corners to obstacles and fixtures (their signed distance; the tool constraint flags < res / 2).
        Exact below 0.1 m, a lower bound above (:func:`~toolaware_core.world.costs.capsule_clearance`).
        For diagnostics and the ground-truth switch of the evaluation; the policy never sees them."""
        a, b, T_we = self.capsules_at(self.q)
        body = C.capsule_clearance(
            a, b, self.cap_r, self.obst, self.obst_on, self.fixtures, torch.zeros_like(self.fixture_mask)
        ).amin(-1)
        corners = _tf(T_we, self.tool.corners())
        tool = C.scene_sdf(corners, self.obst, self.obst_on, self.fixtures).amin(-1)
        return body, tool

    def clearances_at(
        self, q: torch.Tensor, ahead_s: float | torch.Tensor = 0.0
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Ground-truth clearances of candidate configurations ``q`` (N, M, nq) [rad], with every obstacle
        moved ``ahead_s`` [s] along its current velocity (a straight line: no bounce); ``ahead_s`` may be
        an (M,) tensor, one time per candidate.

        Returns:
            body (N, M, C): each capsule's signed distance to the obstacles and fixtures, over the pairs
                the collision cost counts (the base link on the table left out) [m];
            tool (N, M): the tool box corners' smallest ESDF minus the tool constraint's half-voxel
                margin (< 0: a tool violation in Protective mode) [m];
            self_hit (N, M) bool: a self-collision pair overlaps.
        For the privileged teacher of policy training (:mod:`toolaware_core.policy.teacher`); the policy
        never sees them."""
        N, M, nq = q.shape
        if N != self.num_envs or nq != self.nq:
            raise ToolawareError(f"q: got shape {tuple(q.shape)}; allowed: ({self.num_envs}, M, {self.nq})")
        a, b, T_we = self.capsules_at(q.reshape(N * M, nq))
        obst = self.obst
        if isinstance(ahead_s, torch.Tensor) and ahead_s.shape != (M,):
            raise ToolawareError(f"ahead_s: got shape {tuple(ahead_s.shape)}; allowed: a float or ({M},)")
        if isinstance(ahead_s, torch.Tensor) and self.K:  # one time per candidate
            xy = obst[:, None, :, :2] + self.obst_vel[:, None] * ahead_s.to(obst)[None, :, None, None]
            rest = obst[:, None, :, 2:].expand(N, M, *obst.shape[1:-1], obst.shape[-1] - 2)
            obst_m = torch.cat([xy, rest], -1).reshape(N * M, *obst.shape[1:])
        else:
            if self.K and not isinstance(ahead_s, torch.Tensor) and ahead_s:
                obst = torch.cat([obst[..., :2] + self.obst_vel * float(ahead_s), obst[..., 2:]], -1)
            obst_m = obst.repeat_interleave(M, 0)
        on_m = self.obst_on.repeat_interleave(M, 0)
        body = C.capsule_clearance(a, b, self.cap_r, obst_m, on_m, self.fixtures, self.fixture_mask)
        self_hit = C.self_collision(a, b, self.cap_r, self.self_pairs)
        corners = _tf(T_we, self.tool.corners().repeat_interleave(M, 0))
        tool = C.scene_sdf(corners, obst_m, on_m, self.fixtures).amin(-1) - self.res / 2
        return body.view(N, M, -1), tool.view(N, M), self_hit.view(N, M)

    def target_error_at(self, q: torch.Tensor) -> torch.Tensor:
        """(N, M) the flange's distance to each env's target position [m] at candidate configurations
        q (N, M, nq) [rad] (robot geometry and targets only; the state is left as it is)."""
        N, M, nq = q.shape
        if N != self.num_envs or nq != self.nq:
            raise ToolawareError(f"q: got shape {tuple(q.shape)}; allowed: ({self.num_envs}, M, {self.nq})")
        p = self.kin.frame_transforms(q.reshape(N * M, nq))[:, 0, :3, 3].view(N, M, 3)
        return (p - self.T_base_target[:, None, :3, 3]).norm(dim=-1)

    @property
    def labels(self) -> WorldLabels:
        """Labels of the latest observation."""
        return self._labels

    # ------------------------------------------------------------ control
    def nominal_action(self) -> torch.Tensor:
        """q_des (N, nq) [rad] of the nominal differential IK toward each env's target."""
        return diff_ik_step_batched(
            self.kin,
            self.q,
            self.T_base_target,
            self.dt,
            self.q_lower,
            self.q_upper,
            self.dq_max,
            self.ik_cfg,
        )

    def _advance_sweeps(self) -> None:
        """Move sweeping targets along their straight line (``steps`` ticks into the episode)."""
        d = self.sweep_p1 - self.sweep_p0
        length = d.norm(dim=-1).clamp(min=1e-6)
        s = (self.sweep_v * self.steps.to(d.dtype) * self.dt / length).clamp(max=1.0)
        s = torch.where(self.sweep_v > 0, s, torch.ones_like(s))
        T = self.T_base_target.clone()
        T[:, :3, 3] = self.sweep_p0 + s[:, None] * d
        self.T_base_target = T

    def step(self, q_des: torch.Tensor) -> StepOutput:
        """Advance every env one control tick toward joint targets q_des (N, nq) [rad]."""
        if q_des.shape != (self.num_envs, self.nq):
            raise ToolawareError(
                f"q_des: got shape {tuple(q_des.shape)}; allowed: ({self.num_envs}, {self.nq})"
            )
        q_des = torch.minimum(torch.maximum(q_des.to(self.q.dtype), self.q_lower), self.q_upper)
        q, dq = self.servo.step(self.q, self.dq, q_des)
        self.q, self.dq = q, dq
        self.q_hist = torch.cat([q[:, None], self.q_hist[:, :-1]], 1)
        if self.K:
            self.obst, self.obst_vel = bounce(
                self.obst, self.obst_vel, self.dt, self.ws_centre_xy, self.ws_half_xy, self.ws_yaw
            )
        # costs
        a, b, T_we = self._capsules(q)
        clear = C.capsule_clearance(
            a, b, self.cap_r, self.obst, self.obst_on, self.fixtures, self.fixture_mask
        )
        collision = (clear < 0).any(-1) | C.self_collision(a, b, self.cap_r, self.self_pairs)
        corners = _tf(T_we, self.tool.corners())
        corner_sdf = C.scene_sdf(corners, self.obst, self.obst_on, self.fixtures)
        tool_v = C.tool_violation(corner_sdf, self.mode == MODE_PROTECTIVE, self.res)
        v_ee = (T_we[:, :3, 3] - self.p_ee_prev) / self.dt
        self.p_ee_prev = T_we[:, :3, 3]
        ee_v = C.ee_speed_violation(v_ee, self.workcell.limits.ee_speed)
        js_v = C.joint_speed_violation(dq, self.dq_max, self.workcell.limits.joint_speed_fraction)
        costs = torch.stack([collision, tool_v, ee_v, js_v], -1).float()
        # rewards
        T_be = self._last_T_be
        rewards = compute_rewards(T_be, self.T_base_target, q_des, self.q_des_prev, self.q_des_prev2)
        reward = torch.stack(list(rewards.values()), 0).sum(0)
        self.q_des_prev2, self.q_des_prev = self.q_des_prev, q_des
        # episode ends
        self.steps = self.steps + 1
        if self.cfg.sweep_fraction > 0:
            self._advance_sweeps()
        p_target = self.T_base_target[:, :3, 3]
        self.target_vel = target_velocity(p_target, self.p_target_prev, self.dt)
        self.p_target_prev = p_target.clone()
        timeouts = self.steps >= self.time_limit
        dones = timeouts | (collision if self.cfg.terminate_on_collision else torch.zeros_like(collision))
        info = {
            "min_clearance": clear.amin(-1),
            "tool_clearance": corner_sdf.amin(-1),
            "ee_speed": v_ee.norm(dim=-1),
            "episode_step": self.steps.clone(),
        }
        done_idx = torch.nonzero(dones).squeeze(-1)
        self._reset_envs(done_idx)
        T_obs = T_be if done_idx.numel() == 0 else T_be.index_put((done_idx,), self._reset_T_be)
        # camera
        self.tick += 1
        frame = self.tick % self.cfg.camera_every == 0
        if frame:
            self._frame(torch.arange(self.num_envs, device=self.device))
            self.new_frame = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        else:  # envs reset between frames see no cloud until the next camera tick (as a real camera)
            if done_idx.numel():
                self.voxels = self.voxels.index_fill(0, done_idx, UNSEEN)
                self.visible = self.visible.index_fill(0, done_idx, False)
                self.near_points = self.near_points.index_fill(0, done_idx, float("inf"))
            self.new_frame = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        self._labels = self._compute_labels()
        return StepOutput(
            obs=self._obs(T_obs),
            rewards=rewards,
            reward=reward,
            costs=costs,
            dones=dones,
            timeouts=timeouts & dones,
            labels=self._labels,
            info=info,
        )
