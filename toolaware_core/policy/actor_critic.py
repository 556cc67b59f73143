"""The actor-critic of the evasion policy and its deployable wrapper :class:`Policy`.

Observation: ``[latent (L), proprio (P), pose-error features (15), inputs (E)]`` normalized by running
statistics; the optional inputs (``ik_step``, ``clearance``: :mod:`toolaware_core.policy.inputs`) are
chosen per policy and recorded in its hparams (E = 0 for a policy without them).
The pose-error features are computed from the proprio layout of
:func:`toolaware_core.perception.features.build_proprio` (nothing new is observed, they only make
tracking easy to learn): ``p_target - p_ee`` in base axes (3) and in flange axes (3), the relative
rotation ``R_ee^T R_target`` in 6D (6) and its axis-sine vector (3).

Action: a Gaussian in normalized units; the joint-position residual is
``a = clamp(u, -1, 1) * action_scale`` [rad] with ``action_scale_j = s * joint_speed_fraction * dq_max_j * dt``,
and the robot is commanded ``q_des = q + a``.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.distributions import Normal

from toolaware_core.errors import ToolawareError
from toolaware_core.perception.features import JOINT_HISTORY
from toolaware_core.policy.inputs import check_inputs, input_columns

POSE_FEATURES = 15
"""Number of derived pose-error features appended to the observation."""


def pose_error_features(proprio: torch.Tensor, nq: int) -> torch.Tensor:
    """Derived tracking features (N, 15) from a proprio vector (N, P) (layout of ``build_proprio``)."""
    o = JOINT_HISTORY * nq
    p_ee = proprio[:, o : o + 3]
    r_ee = proprio[:, o + 3 : o + 9]
    p_t = proprio[:, o + 9 : o + 12]
    r_t = proprio[:, o + 12 : o + 18]
    R_ee = _from_6d(r_ee)
    R_t = _from_6d(r_t)
    dp = p_t - p_ee
    dp_ee = torch.einsum("nji,nj->ni", R_ee, dp)  # R_ee^T dp
    R_err = R_ee.transpose(1, 2) @ R_t
    axis_sin = 0.5 * torch.stack(
        [R_err[:, 2, 1] - R_err[:, 1, 2], R_err[:, 0, 2] - R_err[:, 2, 0], R_err[:, 1, 0] - R_err[:, 0, 1]],
        dim=-1,
    )
    return torch.cat([dp, dp_ee, R_err[:, :, 0], R_err[:, :, 1], axis_sin], dim=-1)


def _from_6d(r: torch.Tensor) -> torch.Tensor:
    """Rotation (N, 3, 3) from the 6D code (first two columns), Gram-Schmidt for robustness."""
    a, b = r[:, :3], r[:, 3:6]
    x = a / a.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    b = b - (x * b).sum(-1, keepdim=True) * x
    y = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    z = torch.cross(x, y, dim=-1)
    return torch.stack([x, y, z], dim=-1)


class RunningNormalizer(nn.Module):
    """Running mean / variance of observations (Chan's parallel update); frozen unless ``update`` is called.

    Args:
        dim: feature count D.
        clip: normalized values are clipped to [-clip, clip].
    """

    mean: torch.Tensor
    var: torch.Tensor
    count: torch.Tensor

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-4) -> None:
        super().__init__()
        self.clip = clip
        self.eps = eps
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.tensor(eps, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Fold a batch x (B, D) into the statistics."""
        b = x.shape[0]
        if b == 0:
            return
        mean_b = x.mean(0)
        var_b = x.var(0, unbiased=False)
        tot = self.count + b
        delta = mean_b - self.mean
        self.mean += delta * (b / tot).to(x.dtype)
        m2 = (
            self.var * self.count.to(x.dtype)
            + var_b * b
            + delta.square() * (self.count * b / tot).to(x.dtype)
        )
        self.var = m2 / tot.to(x.dtype)
        self.count = tot

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalized x (B, D)."""
        return ((x - self.mean) / torch.sqrt(self.var + self.eps)).clamp(-self.clip, self.clip)


def mlp(inp: int, hidden: tuple[int, ...], out: int) -> nn.Sequential:
    """ELU MLP inp -> hidden... -> out."""
    layers: list[nn.Module] = []
    d = inp
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ELU()]
        d = h
    layers.append(nn.Linear(d, out))
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    """Gaussian actor and a critic with one reward head and one head per cost.

    Args:
        obs_dim: normalized observation size D.
        nq: action size (joints).
        num_costs: number of cost heads (4).
        actor_hidden, critic_hidden: MLP widths.
        init_std: initial action standard deviation (normalized units).
    """

    def __init__(
        self,
        obs_dim: int,
        nq: int,
        num_costs: int,
        actor_hidden: tuple[int, ...],
        critic_hidden: tuple[int, ...],
        init_std: float,
    ) -> None:
        super().__init__()
        self.actor = mlp(obs_dim, actor_hidden, nq)
        self.critic_trunk = mlp(obs_dim, critic_hidden[:-1], critic_hidden[-1])
        self.reward_head = nn.Linear(critic_hidden[-1], 1)
        self.cost_heads = nn.Linear(critic_hidden[-1], num_costs)
        self.log_std = nn.Parameter(torch.full((nq,), float(torch.log(torch.tensor(init_std)))))
        # Small last actor layer: the initial policy is near zero residual plus exploration noise.
        last = self.actor[-1]
        assert isinstance(last, nn.Linear)
        nn.init.uniform_(last.weight, -1e-3, 1e-3)
        nn.init.zeros_(last.bias)

    def distribution(self, obs: torch.Tensor) -> Normal:
        """Action distribution for normalized observations obs (B, D); mean and std in normalized units."""
        mu = self.actor(obs)
        std = self.log_std.clamp(-5.0, 1.0).exp().expand_as(mu)
        return Normal(mu, std)

    def values(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reward value (B,) and cost values (B, C) of normalized observations."""
        h = torch.nn.functional.elu(self.critic_trunk(obs))
        return self.reward_head(h).squeeze(-1), self.cost_heads(h)


class Policy(nn.Module):
    """The deployable policy: observation features, normalizer and actor-critic.

    Args:
        latent_dim: perception latent size L.
        proprio_dim: proprio size P.
        action_scale: (nq,) residual bound per joint [rad per tick].
        actor_hidden, critic_hidden, init_std, num_costs: see :class:`ActorCritic`.
        inputs: the optional observation inputs (names of :data:`~toolaware_core.policy.inputs.POLICY_INPUTS`).
        inputs_dim: their total length E (:func:`~toolaware_core.policy.inputs.inputs_dim`).
    """

    action_scale: torch.Tensor

    def __init__(
        self,
        latent_dim: int,
        proprio_dim: int,
        action_scale: torch.Tensor,
        actor_hidden: tuple[int, ...] = (256, 256, 128),
        critic_hidden: tuple[int, ...] = (256, 256, 128),
        init_std: float = 0.3,
        num_costs: int = 4,
        inputs: tuple[str, ...] = (),
        inputs_dim: int = 0,
    ) -> None:
        super().__init__()
        self.nq = int(action_scale.shape[0])
        self.latent_dim = int(latent_dim)
        self.proprio_dim = int(proprio_dim)
        self.inputs = check_inputs(inputs)
        self.inputs_dim = int(inputs_dim)
        if bool(self.inputs) != (self.inputs_dim > 0):
            raise ToolawareError(f"policy inputs {list(self.inputs)} with inputs_dim {inputs_dim}: "
                                 "allowed: no inputs and 0, or inputs and their length > 0")  # fmt: skip
        self.obs_dim = self.latent_dim + self.proprio_dim + POSE_FEATURES + self.inputs_dim
        self.hparams: dict[str, object] = {
            "latent_dim": self.latent_dim,
            "proprio_dim": self.proprio_dim,
            "actor_hidden": list(actor_hidden),
            "critic_hidden": list(critic_hidden),
            "init_std": float(init_std),
            "num_costs": int(num_costs),
        }
        if self.inputs:  # absent for a policy without them (bundles made before they existed match)
            self.hparams["inputs"] = list(self.inputs)
            self.hparams["inputs_dim"] = self.inputs_dim
        self.register_buffer("action_scale", action_scale.detach().clone().float())
        self.normalizer = RunningNormalizer(self.obs_dim)
        self.ac = ActorCritic(self.obs_dim, self.nq, num_costs, actor_hidden, critic_hidden, init_std)

    def raw_obs(
        self, latent: torch.Tensor, proprio: torch.Tensor, extra: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Unnormalized observation (N, D) = [latent, proprio, pose-error features, extra inputs].

        Args:
            extra: (N, inputs_dim) the optional inputs (:func:`~toolaware_core.policy.inputs.policy_inputs`),
                None for a policy without them.
        """
        parts = [latent, proprio, pose_error_features(proprio, self.nq)]
        if self.inputs_dim:
            if extra is None or extra.shape[-1] != self.inputs_dim:
                got = None if extra is None else tuple(extra.shape)
                raise ToolawareError(f"policy inputs {list(self.inputs)}: got extra of shape {got}; "
                                     f"allowed: (N, {self.inputs_dim})")  # fmt: skip
            parts.append(extra)
        elif extra is not None and extra.shape[-1]:
            raise ToolawareError(f"policy without extra inputs: got extra of shape {tuple(extra.shape)}")
        return torch.cat(parts, dim=-1)

    def obs(
        self, latent: torch.Tensor, proprio: torch.Tensor, extra: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Normalized observation (N, D)."""
        return self.normalizer(self.raw_obs(latent, proprio, extra))

    def to_residual(self, u: torch.Tensor) -> torch.Tensor:
        """Joint-position residual [rad] (N, nq) from normalized actions u (N, nq)."""
        return u.clamp(-1.0, 1.0) * self.action_scale

    @torch.no_grad()
    def act(
        self,
        latent: torch.Tensor,
        proprio: torch.Tensor,
        deterministic: bool = True,
        extra: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Joint-position residual a (N, nq) [rad], bounded by ``action_scale``; q_des = q + a."""
        dist = self.ac.distribution(self.obs(latent, proprio, extra))
        u = dist.mean if deterministic else dist.sample()
        return self.to_residual(u)

    @classmethod
    def from_hparams(cls, hparams: dict[str, object], action_scale: torch.Tensor) -> Policy:
        """Rebuild from :attr:`hparams` (as stored in a bundle)."""
        h = dict(hparams)
        return cls(
            latent_dim=int(h["latent_dim"]),  # type: ignore[call-overload]
            proprio_dim=int(h["proprio_dim"]),  # type: ignore[call-overload]
            action_scale=action_scale,
            actor_hidden=tuple(h["actor_hidden"]),  # type: ignore[arg-type]
            critic_hidden=tuple(h["critic_hidden"]),  # type: ignore[arg-type]
            init_std=float(h["init_std"]),  # type: ignore[arg-type]
            num_costs=int(h["num_costs"]),  # type: ignore[call-overload]
            inputs=tuple(h.get("inputs", ())),  # type: ignore[arg-type]
            inputs_dim=int(h.get("inputs_dim", 0)),  # type: ignore[call-overload]
        )

    def load_with_fewer_inputs(
        self, state: dict[str, torch.Tensor], inputs: tuple[str, ...], num_capsules: int
    ) -> None:
        """Load the weights of a policy trained with a subset ``inputs`` of this one's inputs: its
        observation columns go to theirs here, each new input's first-layer weights are zero and its
        normalizer statistics mean 0, variance 1, so this policy acts exactly as that one until trained.

        Raises:
            ToolawareError: ``inputs`` is not a subset of this policy's, or the state does not fit.
        """
        old = check_inputs(inputs)
        if not set(old) <= set(self.inputs):
            raise ToolawareError(f"policy init: inputs {list(old)} are not a subset of {list(self.inputs)}")
        base = self.obs_dim - self.inputs_dim
        new_cols = input_columns(self.inputs, self.nq, num_capsules)
        old_cols = input_columns(old, self.nq, num_capsules)
        idx = list(range(base))
        for n in old:
            s_new, s_old = new_cols[n], old_cols[n]
            if s_new.stop - s_new.start != s_old.stop - s_old.start:
                raise ToolawareError(f"policy init: input {n!r} has another length")
            idx += list(range(base + s_new.start, base + s_new.stop))
        cols = torch.tensor(idx, dtype=torch.long)
        wide = {k: v.clone() for k, v in self.state_dict().items()}
        missing = sorted(set(wide) - set(state))
        if missing:
            raise ToolawareError(f"policy init: the state lacks {missing}")
        first = ("ac.actor.0.weight", "ac.critic_trunk.0.weight")
        for k, v in state.items():
            if k not in wide:
                raise ToolawareError(f"policy init: unexpected weight {k!r}")
            if k in first:
                if v.shape != (wide[k].shape[0], len(idx)):
                    raise ToolawareError(f"policy init: {k} has shape {tuple(v.shape)}")
                w = torch.zeros_like(wide[k])
                w[:, cols.to(w.device)] = v.to(w.device, w.dtype)
                wide[k] = w
            elif k in ("normalizer.mean", "normalizer.var"):
                stat = torch.zeros_like(wide[k]) if k.endswith("mean") else torch.ones_like(wide[k])
                stat[cols.to(stat.device)] = v.to(stat.device, stat.dtype)
                wide[k] = stat
            else:
                wide[k] = v
        self.load_state_dict(wide)
