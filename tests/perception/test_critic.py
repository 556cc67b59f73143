import math

import torch

from toolaware_core.perception.config import PerceptionTrainConfig
from toolaware_core.perception.critic import (
    fvi_targets,
    occupancy_pos_weight,
    polyak_update,
    weighted_bce_with_logits,
)


def test_gamma_means_half_a_second_at_50hz():
    assert abs(PerceptionTrainConfig().horizon_s - 0.5) < 1e-9


def test_value_iteration_converges_to_discounted_violation_probability():
    """Tabular FVI on one deterministic episode s0..s4 whose step from s3 collides (C_3 = 1, done).

    Exact discounted probability: V(s_t) = gamma^(4 - t) (the violating state is 4 - t ticks ahead).
    """
    g = 0.9
    T = 4
    k = torch.zeros(T)
    c = torch.tensor([0.0, 0.0, 0.0, 1.0])
    d = torch.tensor([False, False, False, True])
    V = torch.zeros(T + 1)  # V[T] is the next episode's first state, never used (done)
    for _ in range(10):
        V[:T] = fvi_targets(k, c, d, V[1:], g)
    ref = torch.tensor([g**4, g**3, g**2, g])
    torch.testing.assert_close(V[:T], ref)


def test_fvi_target_of_violating_state_is_one_and_by_hand():
    y = fvi_targets(
        torch.tensor([1.0, 0.0, 0.0]),
        torch.tensor([0.0, 1.0, 0.0]),
        torch.tensor([False, True, False]),
        torch.tensor([0.3, 0.7, 0.5]),
        0.96,
    )
    torch.testing.assert_close(y, torch.tensor([1.0, 0.96 * 1.0, 0.96 * 0.5]))


def test_weighted_bce_by_hand():
    x = torch.tensor([2.0, -1.0, 0.5])
    y = torch.tensor([1.0, 0.0, 1.0])
    w = 3.0
    sig = lambda v: 1 / (1 + math.exp(-v))  # noqa: E731
    ref = (-w * math.log(sig(2.0)) - math.log(1 - sig(-1.0)) - w * math.log(sig(0.5))) / 3
    assert abs(float(weighted_bce_with_logits(x, y, w)) - ref) < 1e-6
    m = torch.tensor([True, True, False])
    ref_m = (-w * math.log(sig(2.0)) - math.log(1 - sig(-1.0))) / 2
    assert abs(float(weighted_bce_with_logits(x, y, w, m)) - ref_m) < 1e-6
    u = torch.tensor([1.0, 5.0, 2.0])  # per-cell weights on top of the class weight
    ref_u = (-w * math.log(sig(2.0)) - 5 * math.log(1 - sig(-1.0)) - 2 * w * math.log(sig(0.5))) / 3
    assert abs(float(weighted_bce_with_logits(x, y, w, cell_weight=u)) - ref_u) < 1e-6


def test_pos_weight():
    lab = torch.zeros(100)
    lab[:4] = 1
    assert abs(occupancy_pos_weight(lab, 10.0) - math.sqrt(96 / 4)) < 1e-9
    assert occupancy_pos_weight(lab, 2.0) == 2.0
    assert occupancy_pos_weight(lab, 0.7) == 0.7  # a cap below 1: occupied cells count less
    assert occupancy_pos_weight(torch.zeros(5), 10.0) == 1.0


def test_polyak():
    a, b = torch.nn.Linear(2, 1), torch.nn.Linear(2, 1)
    with torch.no_grad():
        a.weight.fill_(0.0)
        b.weight.fill_(1.0)
    polyak_update(a, b, 0.25)
    torch.testing.assert_close(a.weight, torch.full((1, 2), 0.25))
