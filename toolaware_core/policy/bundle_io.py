"""The policy section of a model bundle (``ModelBundle.policy``), and the policy rebuilt from it.

Section layout (plain data, readable with ``torch.load(weights_only=True)``)::

    format        "toolaware-policy"
    version       1
    hparams       Policy.hparams (latent_dim, proprio_dim, actor_hidden, critic_hidden, init_std, num_costs)
    action_scale  (nq,) float32 residual bound per joint [rad per tick]
    state_dict    weights and buffers of the Policy (observation normalizer included)
    config        P3OConfig.to_dict() it was trained with
    train         {"iterations", "env_steps", "wall_s", "device"}
    metrics       {name: number} of the evaluation (percent, flattened with dots)
"""

from __future__ import annotations

from typing import Any

import torch

from toolaware_core.errors import BundleError
from toolaware_core.policy.actor_critic import Policy
from toolaware_core.policy.config import P3OConfig

POLICY_FORMAT = "toolaware-policy"
"""Value of the section's ``format`` key."""
POLICY_VERSION = 1
"""Current section layout version."""


def policy_section(
    policy: Policy,
    cfg: P3OConfig,
    train: dict[str, Any] | None = None,
    metrics: dict[str, float] | None = None,
) -> dict[str, Any]:
    """Plain-data policy section for :meth:`ModelBundle.with_policy`."""
    return {
        "format": POLICY_FORMAT,
        "version": POLICY_VERSION,
        "hparams": dict(policy.hparams),
        "action_scale": policy.action_scale.detach().cpu().clone(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in policy.state_dict().items()},
        "config": cfg.to_dict(),
        "train": dict(train or {}),
        "metrics": {k: float(v) for k, v in (metrics or {}).items()},
    }


def load_policy(bundle: Any, device: str | torch.device = "cpu") -> Policy:
    """The trained :class:`Policy` of a bundle (eval mode, on ``device``).

    Raises:
        BundleError: the bundle has no policy section, or it does not fit.
    """
    sec = getattr(bundle, "policy", None)
    if not sec:
        raise BundleError(
            "model bundle has no trained policy: run `toolaware train policy --workcell ...` "
            "(or `toolaware train --workcell ...` for everything)"
        )
    if sec.get("format") != POLICY_FORMAT or int(sec.get("version", -1)) > POLICY_VERSION:
        raise BundleError(f"policy section has format {sec.get('format')!r} version {sec.get('version')!r}; "
                          f"expected {POLICY_FORMAT!r} up to version {POLICY_VERSION}")  # fmt: skip
    try:
        pol = Policy.from_hparams(dict(sec["hparams"]), torch.as_tensor(sec["action_scale"]))
        pol.load_state_dict(sec["state_dict"])
    except (KeyError, RuntimeError, TypeError, ValueError) as e:
        raise BundleError(f"policy section does not fit the policy network: {e}") from e
    latent = getattr(getattr(bundle, "perception", None), "latent_dim", pol.latent_dim)
    if int(latent) != pol.latent_dim:
        raise BundleError(
            f"policy expects latent size {pol.latent_dim}, the bundle's perception gives {latent}"
        )
    return pol.to(device).eval()


def flatten_metrics(d: dict[str, Any], prefix: str = "") -> dict[str, float]:
    """Nested metric dicts -> {"a.b.c": number} (non-numbers dropped)."""
    out: dict[str, float] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten_metrics(v, key + "."))
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out[key] = float(v)
    return out
