"""The policy section of a model bundle: save, load, rebuild, errors."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from toolaware_core.errors import BundleError
from toolaware_core.perception.bundle import ModelBundle
from toolaware_core.perception.features import proprio_dim
from toolaware_core.policy.bundle_io import flatten_metrics, load_policy, policy_section
from toolaware_core.policy.config import P3OConfig
from toolaware_core.policy.runner import make_policy
from toolaware_core.robot import load_chain
from toolaware_core.workcell import Workcell


def test_bundle_roundtrip_with_policy(tiny_workcell: Workcell, tmp_path: Path) -> None:
    b = ModelBundle.untrained(tiny_workcell)
    with pytest.raises(BundleError, match="no trained policy"):
        load_policy(b)
    cfg = P3OConfig.smoke()
    pol = make_policy(tiny_workcell, load_chain(tiny_workcell), b.perception.latent_dim, proprio_dim(6), cfg)
    with torch.no_grad():
        pol.normalizer.mean.fill_(0.3)
        pol.ac.actor[-1].bias.fill_(0.2)
    sec = policy_section(pol, cfg, {"iterations": 3}, {"protective.success": 50.0})
    path = b.with_policy(sec).save(tmp_path / "b.pt")
    loaded = ModelBundle.load(path, tiny_workcell)
    pol2 = load_policy(loaded)
    assert loaded.policy is not None and loaded.policy["train"]["iterations"] == 3
    assert P3OConfig.from_dict(loaded.policy["config"]) == cfg
    assert pol2.inputs == pol.inputs == ("ik_step", "clearance") and pol2.inputs_dim == pol.inputs_dim
    lat = torch.zeros(2, pol.latent_dim)
    prop = torch.randn(2, proprio_dim(6))
    extra = torch.randn(2, pol.inputs_dim)
    torch.testing.assert_close(pol2.act(lat, prop, extra=extra), pol.act(lat, prop, extra=extra))
    # a policy for another latent size does not fit this perception
    bad = dict(sec, hparams={**sec["hparams"], "latent_dim": 7})
    with pytest.raises(BundleError):
        load_policy(b.with_policy(bad))


def test_flatten_metrics() -> None:
    d = {
        "episodes": 4,
        "protective": {"success": 50.0},
        "rl_only": {"engage": {"collision": 1.0}},
        "device": "cpu",
    }
    assert flatten_metrics(d) == {
        "episodes": 4.0,
        "protective.success": 50.0,
        "rl_only.engage.collision": 1.0,
    }
