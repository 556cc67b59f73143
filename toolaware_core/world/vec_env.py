"""A gymnasium-style vector env over :class:`BatchedWorld` (duck-typed; gymnasium is optional).

``reset(seed=None, options=None) -> (obs, infos)`` and ``step(actions) -> (obs, rewards, terminations,
truncations, infos)`` as in ``gymnasium.vector.VectorEnv`` (autoreset in the same step, like the
world). Observations are a dict of tensors: ``voxels`` (N, nx, ny, nz), the observation grid (1 = a
return, 0 = seen free, -1 = not seen this frame; ``WorldObs.voxels``), ``proprio`` (N, P).
Actions are joint-position residuals (N, nq) [rad]: ``q_des = q + a`` (the paper's action space).
``infos`` holds the four costs (``cost_<name>``), the reward terms (``reward_<name>``) and the labels.
When gymnasium is installed, ``single_observation_space`` / ``single_action_space`` are Box spaces.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from toolaware_core.perception.features import proprio_dim
from toolaware_core.world.costs import COST_NAMES
from toolaware_core.world.world import BatchedWorld, StepOutput, WorldObs


class BatchedWorldVecEnv:
    """Vector-env view of a world. ``action_scale`` [rad] multiplies actions in [-1, 1] (1: raw radians)."""

    metadata: dict[str, Any] = {"autoreset_mode": "SameStep"}

    def __init__(self, world: BatchedWorld, action_scale: float = 1.0) -> None:
        self.world = world
        self.num_envs = world.num_envs
        self.action_scale = action_scale
        self._obs: WorldObs | None = None
        self.single_observation_space: Any = None
        self.single_action_space: Any = None
        try:
            from gymnasium import spaces
        except ImportError:
            return
        nx, ny, nz = world.grid_shape
        P = proprio_dim(world.nq)
        self.single_observation_space = spaces.Dict(
            {
                "voxels": spaces.Box(-1.0, 1.0, (nx, ny, nz), np.float32),
                "proprio": spaces.Box(-np.inf, np.inf, (P,), np.float32),
            }
        )
        self.single_action_space = spaces.Box(-np.inf, np.inf, (world.nq,), np.float32)

    @staticmethod
    def _pack(obs: WorldObs) -> dict[str, torch.Tensor]:
        return {"voxels": obs.voxels, "proprio": obs.proprio}

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """Reset every env; returns (obs, infos)."""
        self._obs = self.world.reset(seed)
        return self._pack(self._obs), {"labels": self.world.labels}

    def step(
        self, actions: torch.Tensor
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        """Apply residual actions (N, nq); returns (obs, rewards, terminations, truncations, infos)."""
        if self._obs is None:
            self.reset()
        assert self._obs is not None
        q_des = self._obs.q + self.action_scale * actions.to(self._obs.q)
        out: StepOutput = self.world.step(q_des)
        self._obs = out.obs
        infos: dict[str, Any] = {f"cost_{n}": out.costs[:, i] for i, n in enumerate(COST_NAMES)}
        infos.update({f"reward_{k}": v for k, v in out.rewards.items()})
        infos["costs"] = out.costs
        infos["labels"] = out.labels
        infos.update(out.info)
        terminations = out.dones & ~out.timeouts
        return self._pack(out.obs), out.reward, terminations, out.timeouts, infos

    def close(self) -> None:
        """Nothing to release (kept for the gymnasium interface)."""
