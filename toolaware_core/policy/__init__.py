"""Policy: the P3O-trained evasion policy (actor-critic, loss, storage, training loop, evaluation)."""

from toolaware_core.policy.actor_critic import ActorCritic, Policy
from toolaware_core.policy.config import COST_NAMES, P3OConfig, PolicyConfigError
from toolaware_core.policy.p3o import kappa_schedule, p3o_policy_loss
from toolaware_core.policy.storage import RolloutStorage, compute_gae

__all__ = [
    "COST_NAMES",
    "ActorCritic",
    "P3OConfig",
    "Policy",
    "PolicyConfigError",
    "RolloutStorage",
    "compute_gae",
    "kappa_schedule",
    "p3o_policy_loss",
]
