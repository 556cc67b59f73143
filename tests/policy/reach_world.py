"""A small kinematic reaching world with the BatchedWorld interface, for testing the training loop alone.

Test double only: the real training world is ``toolaware_core.world.BatchedWorld``. The arm follows joint
targets at the speed limits; the reward is the negative flange position error [m]; the collision cost
flags a flange below z = 0.05 m (a stand-in table), the speed costs are the paper's.
"""

from __future__ import annotations

from types import SimpleNamespace

import torch
from torch import nn

from toolaware_core.perception.features import JOINT_HISTORY, build_proprio
from toolaware_core.perception.self_geometry import SelfDistance
from toolaware_core.robot import BatchedKinematics, load_chain
from toolaware_core.workcell import Workcell


class ReachWorld:
    def __init__(
        self, workcell: Workcell, num_envs: int, episode_steps: int = 40, seed: int = 0, spread: float = 0.8
    ) -> None:
        self.spread = spread
        self.workcell = workcell
        self.num_envs = num_envs
        self.chain = load_chain(workcell)
        self.kin = BatchedKinematics(self.chain)
        self.dt = workcell.dt
        self.episode_steps = episode_steps
        self.grid_shape = workcell.grid_shape
        self.nq = self.chain.nq
        self.dq_max = torch.as_tensor(self.chain.dq_max, dtype=torch.float32)
        # centre of starts and targets: home moved away from its wrist singularity
        self.home = torch.as_tensor(self.chain.q_home, dtype=torch.float32) + torch.tensor(
            [0.0, 0.3, 0.3, 0.5, 0.4, 0.0]
        )
        self.gen = torch.Generator().manual_seed(seed)
        self.forced_mode: torch.Tensor | None = None

    def _sample(self, idx: torch.Tensor) -> None:
        n = int(idx.numel())
        self.q[idx] = self.home + 0.1 * (torch.rand(n, self.nq, generator=self.gen) - 0.5)
        q_t = self.home + self.spread * (torch.rand(n, self.nq, generator=self.gen) - 0.5)
        self.T_target[idx] = self.kin.frame_transforms(q_t)[:, 0]
        self.q_hist[idx] = self.q[idx, None, :].expand(n, JOINT_HISTORY, self.nq)
        self.t[idx] = 0
        self.time_limit[idx] = self.episode_steps
        self.mode[idx] = (
            self.forced_mode.expand(n).clone()
            if self.forced_mode is not None
            else (torch.rand(n, generator=self.gen) < 0.5).float()
        )

    def reset(self, seed: int | None = None) -> SimpleNamespace:
        if seed is not None:
            self.gen.manual_seed(seed)
        N = self.num_envs
        self.q = torch.zeros(N, self.nq)
        self.dq = torch.zeros(N, self.nq)
        self.q_hist = torch.zeros(N, JOINT_HISTORY, self.nq)
        self.T_target = torch.eye(4).repeat(N, 1, 1)
        self.t = torch.zeros(N, dtype=torch.long)
        self.time_limit = torch.full((N,), self.episode_steps, dtype=torch.long)
        self.mode = torch.zeros(N)
        self._sample(torch.arange(N))
        return self._obs()

    def _obs(self) -> SimpleNamespace:
        T_ee = self.kin.frame_transforms(self.q)[:, 0]
        N = self.num_envs
        size = torch.full((N, 3), 0.1)
        off = torch.tensor([0.0, 0.0, 0.05]).expand(N, 3)
        return SimpleNamespace(
            voxels=torch.zeros(N, *self.grid_shape),
            new_frame=torch.ones(N, dtype=torch.bool),
            q=self.q.clone(),
            dq=self.dq.clone(),
            q_hist=self.q_hist.clone(),
            T_base_ee=T_ee,
            T_base_target=self.T_target.clone(),
            tool_size=size,
            tool_offset=off,
            mode=self.mode.clone(),
            proprio=build_proprio(self.q_hist, T_ee, self.T_target, size, off, self.mode),
        )

    def clearances(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Ground-truth body and tool clearances [m]: ``self.clearance`` for every env (no obstacles
        here; tests set it to put the ground-truth switch in or out of danger)."""
        c = torch.full((self.num_envs,), float(getattr(self, "clearance", 1.0)))
        return c, c.clone()

    def clearances_at(
        self, q: torch.Tensor, ahead_s: float = 0.0
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The teacher's view (BatchedWorld.clearances_at): no obstacles, so every capsule is 1 m clear."""
        N, M, _ = q.shape
        return torch.ones(N, M, 2), torch.ones(N, M), torch.zeros(N, M, dtype=torch.bool)

    def nominal_action(self) -> torch.Tensor:
        T, J = self.kin.jacobian(self.q)
        err = torch.cat([self.T_target[:, :3, 3] - T[:, :3, 3], torch.zeros(self.num_envs, 3)], -1) * 5.0
        Jp = J[:, :3]
        dq = (
            Jp.transpose(1, 2)
            @ torch.linalg.solve(Jp @ Jp.transpose(1, 2) + 0.0025 * torch.eye(3), err[:, :3, None])
        ).squeeze(-1)
        s = (dq.abs() / (0.8 * self.dq_max)).amax(-1, keepdim=True).clamp_min(1.0)
        return self.q + dq / s * self.dt

    def stagger_time_limits(self, generator: torch.Generator | None = None) -> None:
        g = generator if generator is not None else self.gen
        self.time_limit = torch.randint(1, self.episode_steps + 1, (self.num_envs,), generator=g)

    def step(self, q_des: torch.Tensor) -> SimpleNamespace:
        step = (q_des - self.q).clamp(-self.dq_max * self.dt, self.dq_max * self.dt)
        q_new = self.q + step
        self.dq = step / self.dt
        T_old = self.kin.frame_transforms(self.q)[:, 0]
        self.q = q_new
        T_ee = self.kin.frame_transforms(self.q)[:, 0]
        err = (T_ee[:, :3, 3] - self.T_target[:, :3, 3]).norm(dim=-1)
        rewards = {"position": -err, "orientation": torch.zeros_like(err)}
        ee_speed = (T_ee[:, :3, 3] - T_old[:, :3, 3]).norm(dim=-1) / self.dt
        costs = torch.stack(
            [
                (T_ee[:, 2, 3] < 0.05).float(),
                torch.zeros_like(err),
                (ee_speed > 0.5).float(),
                (self.dq.abs() > 0.8 * self.dq_max).any(-1).float(),
            ],
            -1,
        )
        self.q_hist = torch.cat([self.q[:, None], self.q_hist[:, :-1]], 1)
        self.t += 1
        timeouts = self.t >= self.time_limit
        dones = timeouts.clone()
        if bool(dones.any()):
            self._sample(dones.nonzero().squeeze(-1))
        labels = SimpleNamespace(esdf=torch.ones(self.num_envs, *self.grid_shape))
        return SimpleNamespace(
            obs=self._obs(), rewards=rewards, reward=rewards["position"], costs=costs, dones=dones,
            timeouts=timeouts, labels=labels,
        )  # fmt: skip


class TinyPerception(nn.Module):
    """A small model with the PerceptionModel interface (latent from proprio and voxel mean)."""

    def __init__(self, proprio_dim: int, latent_dim: int = 8, workcell: Workcell | None = None) -> None:
        super().__init__()
        self.latent_dim = latent_dim
        self.net = nn.Linear(proprio_dim + 1, latent_dim + 2)
        # the real model's voxel distances to capsules and tool box (perceived clearances need them)
        self.self_distance = SelfDistance.from_workcell(workcell) if workcell is not None else None

    def forward(self, voxels: torch.Tensor, prev_occ: torch.Tensor, proprio: torch.Tensor) -> SimpleNamespace:
        h = self.net(torch.cat([proprio, voxels.flatten(1).mean(-1, keepdim=True)], -1))
        return SimpleNamespace(
            latent=torch.tanh(h[:, : self.latent_dim]),
            occ_logits=torch.zeros_like(voxels) - 4.0 + prev_occ,
            v_body=torch.sigmoid(h[:, -2]),
            v_tool=torch.sigmoid(h[:, -1]),
        )


def record_steps(world: object) -> list[torch.Tensor]:
    """Wrap ``world.step`` so that each executed command (q_des) is appended to the returned list."""
    stepped: list[torch.Tensor] = []
    real_step = world.step  # type: ignore[attr-defined]

    def step(q_des: torch.Tensor) -> object:
        stepped.append(q_des.clone())
        return real_step(q_des)

    world.step = step  # type: ignore[attr-defined]
    return stepped


def record_switch(monkeypatch: object, module: object) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Patch ``module.switch_command`` so that each call's (V given to the switch, its command) is
    appended to the returned list (the real switch still runs)."""
    from toolaware_core.policy.switch import switch_command

    calls: list[tuple[torch.Tensor, torch.Tensor]] = []

    def spy(*args: object, **kw: object) -> tuple[torch.Tensor, torch.Tensor]:
        out = switch_command(*args, **kw)  # type: ignore[arg-type]
        calls.append((args[4].clone(), out[0].clone()))  # type: ignore[attr-defined]
        return out

    monkeypatch.setattr(module, "switch_command", spy)  # type: ignore[attr-defined]
    return calls
