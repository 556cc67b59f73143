"""GAE for the reward and each cost against hand-computed advantages; rollout storage shapes."""

from __future__ import annotations

import pytest
import torch

from toolaware_core.policy.storage import RolloutStorage, compute_gae


def test_gae_reward_by_hand() -> None:
    # gamma 0.9, lambda 0.8; episode ends after t = 1
    r = torch.tensor([[1.0], [0.0], [2.0]])
    v = torch.tensor([[0.5], [1.0], [1.5]])
    d = torch.tensor([[0.0], [1.0], [0.0]])
    adv, ret = compute_gae(r, v, d, torch.tensor([2.0]), 0.9, 0.8)
    # t2: 2 + 0.9 * 2 - 1.5 = 2.3; t1: 0 - 1 = -1 (done, no carry); t0: 1 + 0.9 - 0.5 + 0.72 * -1 = 0.68
    assert adv[:, 0].tolist() == pytest.approx([0.68, -1.0, 2.3])
    assert ret[:, 0].tolist() == pytest.approx([1.18, 0.0, 3.8])


def test_gae_costs_per_column_by_hand() -> None:
    # two cost columns; column 0 is the reward example above, column 1 its own
    c = torch.tensor([[[1.0, 0.0]], [[0.0, 1.0]], [[2.0, 1.0]]])
    vc = torch.tensor([[[0.5, 0.2]], [[1.0, 0.1]], [[1.5, 0.0]]])
    d = torch.tensor([[0.0], [1.0], [0.0]])
    adv, _ = compute_gae(c, vc, d, torch.tensor([[2.0, 0.5]]), 0.9, 0.8)
    assert adv.shape == (3, 1, 2)
    assert adv[:, 0, 0].tolist() == pytest.approx([0.68, -1.0, 2.3])
    # t2: 1 + 0.45 - 0 = 1.45; t1: 1 - 0.1 = 0.9; t0: 0 + 0.09 - 0.2 + 0.72 * 0.9 = 0.538
    assert adv[:, 0, 1].tolist() == pytest.approx([0.538, 0.9, 1.45])


def test_storage_minibatches_cover_batch() -> None:
    T, N, D, A, C = 4, 3, 5, 2, 4
    st = RolloutStorage(T, N, D, A, C, "cpu")
    for t in range(T):
        st.add(
            obs=torch.full((N, D), float(t)),
            actions=torch.zeros(N, A),
            logp=torch.zeros(N),
            mu=torch.zeros(N, A),
            std=torch.ones(N, A),
            rewards=torch.ones(N),
            costs=torch.zeros(N, C),
            dones=torch.zeros(N, dtype=torch.bool),
            values=torch.zeros(N),
            cost_values=torch.zeros(N, C),
            nominal=torch.zeros(N, A),
            imitation_weight=None if t < 2 else torch.full((N,), 3.0),
        )
    with pytest.raises(IndexError):
        st.add(
            st.obs[0],
            st.actions[0],
            st.logp[0],
            st.mu[0],
            st.std[0],
            st.rewards[0],
            st.costs[0],
            st.dones[0],
            st.values[0],
            st.cost_values[0],
            st.nominal[0],
        )
    st.compute_returns(torch.zeros(N), torch.zeros(N, C), 0.5, 1.0)
    # r = 1 every step, V = 0, bootstrap 0: A_0 = 1 + 0.5 + 0.25 + 0.125
    assert st.advantages[0, 0].item() == pytest.approx(1.875)
    mbs = list(st.minibatches(num_minibatches=2, num_epochs=1, generator=torch.Generator().manual_seed(0)))
    assert len(mbs) == 2 and mbs[0].obs.shape == (6, D)
    seen = torch.cat([m.obs[:, 0] for m in mbs]).sort().values
    assert seen.tolist() == sorted([float(t) for t in range(T) for _ in range(N)])
    # each sample keeps its weight: 1 (the default) for ticks 0-1, 3 for ticks 2-3
    for m in mbs:
        assert torch.equal(m.imitation_weight, torch.where(m.obs[:, 0] < 2, 1.0, 3.0))
