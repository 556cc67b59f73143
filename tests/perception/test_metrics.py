import itertools

import numpy as np

from toolaware_core.perception.metrics import (
    auroc,
    calibration_bins,
    iou,
    ticks_to_violation,
    violation_within,
)


def test_iou_against_loops():
    rng = np.random.default_rng(1)
    p, y, m = (rng.random((4, 5, 3)) < f for f in (0.3, 0.4, 0.7))
    inter = union = 0
    for idx in itertools.product(range(4), range(5), range(3)):
        if m[idx]:
            inter += int(p[idx] and y[idx])
            union += int(p[idx] or y[idx])
    assert iou(p, y, m) == inter / union
    assert np.isnan(iou(np.zeros(3, bool), np.zeros(3, bool)))


def test_auroc_against_pairwise_count():
    rng = np.random.default_rng(2)
    s = rng.integers(0, 6, 200).astype(float)  # many ties
    y = rng.random(200) < 0.3
    pos, neg = s[y], s[~y]
    ref = np.mean([(a > b) + 0.5 * (a == b) for a in pos for b in neg])
    assert abs(auroc(s, y) - ref) < 1e-12
    assert auroc(np.array([0.1, 0.9]), np.array([False, True])) == 1.0
    assert np.isnan(auroc(np.ones(3), np.zeros(3, bool)))


def _brute_labels(k, c, d, h):
    """Per env: walk forward through the states of the episode from each tick."""
    T, N = k.shape
    lab = np.zeros((T, N), bool)
    val = np.zeros((T, N), bool)
    for n in range(N):
        for t in range(T):
            seq = [k[t, n]]  # costs of states t, t+1, ... of the same episode
            ended = False
            for u in range(t, T):
                seq.append(c[u, n])
                if d[u, n]:
                    ended = True
                    break
            hit = [j for j, v in enumerate(seq) if v]
            lab[t, n] = bool(hit) and hit[0] <= h
            val[t, n] = lab[t, n] or ended or len(seq) - 1 >= h
    return lab, val


def test_violation_within_matches_brute_force():
    rng = np.random.default_rng(3)
    T, N = 40, 6
    c = (rng.random((T, N)) < 0.08).astype(float)
    d = rng.random((T, N)) < 0.05
    # k_t = C_{t-1} unless the previous step reset the episode
    k = np.zeros((T, N))
    k[1:] = np.where(d[:-1], 0.0, c[:-1])
    for h in (0, 1, 3, 10):
        lab, val = violation_within(k, c, d, h)
        rl, rv = _brute_labels(k, c, d, h)
        np.testing.assert_array_equal(lab, rl)
        np.testing.assert_array_equal(val, rv)


def test_ticks_to_violation_hand_example():
    # one env: states s0..s4, violation reached by the step from s2 (C_2 = 1), reset after s3's step
    k = np.array([[0.0], [0.0], [0.0], [1.0], [0.0]])
    c = np.array([[0.0], [0.0], [1.0], [0.0], [0.0]])
    d = np.array([[False], [False], [False], [True], [False]])
    dist, known = ticks_to_violation(k, c, d)
    assert dist[:, 0].tolist() == [3.0, 2.0, 1.0, 0.0, np.inf]
    assert known[:4, 0].tolist() == [np.inf] * 4 and known[4, 0] == 1.0


def test_calibration_bins():
    p = np.array([0.05, 0.05, 0.95, 0.5, 0.55])
    y = np.array([0, 1, 1, 0, 1])
    mean_p, freq, count = calibration_bins(p, y, n_bins=2)
    assert count.tolist() == [2, 3]
    np.testing.assert_allclose(mean_p, [0.05, 2.0 / 3.0])
    np.testing.assert_allclose(freq, [0.5, 2.0 / 3.0])
