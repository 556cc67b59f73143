"""Policy features, normalizer, bounded residual actions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from toolaware_core.perception.features import build_proprio, proprio_dim
from toolaware_core.policy.actor_critic import Policy, RunningNormalizer, pose_error_features


def _proprio(
    n: int, nq: int, R_ee: torch.Tensor, R_t: torch.Tensor, p_ee: torch.Tensor, p_t: torch.Tensor
) -> torch.Tensor:
    T_ee = torch.eye(4).repeat(n, 1, 1)
    T_t = torch.eye(4).repeat(n, 1, 1)
    T_ee[:, :3, :3], T_ee[:, :3, 3] = R_ee, p_ee
    T_t[:, :3, :3], T_t[:, :3, 3] = R_t, p_t
    return build_proprio(torch.zeros(n, 3, nq), T_ee, T_t, torch.ones(n, 3), torch.zeros(n, 3), torch.ones(n))


def test_pose_error_features_by_hand() -> None:
    # flange rotated 90 deg about z, target = flange rotated by a further 0.3 rad about the flange's x
    c, s = 0.0, 1.0
    R_ee = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])[None]
    a = 0.3
    R_x = torch.tensor(
        [[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]], dtype=torch.float32
    )
    R_t = R_ee @ R_x
    f = pose_error_features(
        _proprio(1, 6, R_ee, R_t, torch.tensor([[0.1, 0.2, 0.3]]), torch.tensor([[0.2, 0.2, 0.3]])), 6
    )
    assert f.shape == (1, 15)
    torch.testing.assert_close(f[0, :3], torch.tensor([0.1, 0.0, 0.0]))
    torch.testing.assert_close(f[0, 3:6], torch.tensor([0.0, -0.1, 0.0]))  # R_ee^T (0.1, 0, 0)
    torch.testing.assert_close(f[0, 6:12], torch.cat([R_x[:, 0], R_x[:, 1]]))
    torch.testing.assert_close(f[0, 12:], torch.tensor([np.sin(a), 0.0, 0.0], dtype=torch.float32))


def test_running_normalizer_matches_numpy() -> None:
    g = torch.Generator().manual_seed(0)
    xs = [torch.randn(50, 4, generator=g) * 3 + 1, torch.randn(30, 4, generator=g) - 2]
    norm = RunningNormalizer(4, eps=0.0)
    norm.count.fill_(0.0)
    for x in xs:
        norm.update(x)
    allx = torch.cat(xs).numpy().astype(np.float64)
    np.testing.assert_allclose(norm.mean.numpy(), allx.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(norm.var.numpy(), allx.var(0), rtol=1e-4)


def test_policy_act_is_bounded_residual() -> None:
    nq = 6
    scale = torch.linspace(0.01, 0.06, nq)
    pol = Policy(
        latent_dim=8, proprio_dim=proprio_dim(nq), action_scale=scale, actor_hidden=(16,), critic_hidden=(16,)
    )
    with torch.no_grad():
        pol.ac.actor[-1].bias.fill_(5.0)  # mean far outside [-1, 1]
    prop = _proprio(
        4, nq, torch.eye(3).repeat(4, 1, 1), torch.eye(3).repeat(4, 1, 1), torch.zeros(4, 3), torch.ones(4, 3)
    )
    a = pol.act(torch.zeros(4, 8), prop, deterministic=True)
    torch.testing.assert_close(a, scale.expand(4, nq))
    a_s = pol.act(torch.zeros(4, 8), prop, deterministic=False)
    assert torch.all(a_s.abs() <= scale + 1e-7)
    # rebuilt from its hparams with the same state: same output
    pol2 = Policy.from_hparams(pol.hparams, scale)
    pol2.load_state_dict(pol.state_dict())
    torch.testing.assert_close(pol2.act(torch.zeros(4, 8), prop), a)
    with pytest.raises(RuntimeError):
        pol2.load_state_dict({"bad": torch.zeros(1)})
