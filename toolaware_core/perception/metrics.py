"""Evaluation metrics of the perception model: occupancy IoU, critic AUROC, calibration (numpy).

Time-series conventions (T ticks, N envs), as recorded by ``evaluate.py``:
    state_cost[t]  k_t, cost of the state observed at tick t (0 right after a reset);
    step_cost[t]   C_t, cost of the state the step from tick t reached;
    done[t]        that step ended the episode (the next observation is a new episode's).
"""

from __future__ import annotations

import numpy as np


def iou(pred: np.ndarray, label: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Intersection over union of two boolean grids over the cells where ``mask`` (NaN if the union is empty)."""
    p = np.asarray(pred, dtype=bool)
    y = np.asarray(label, dtype=bool)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        p, y = p & m, y & m
    union = int(np.count_nonzero(p | y))
    if union == 0:
        return float("nan")
    return int(np.count_nonzero(p & y)) / union


def auroc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve = P(score of a positive > score of a negative), ties counted half.

    Mann-Whitney U with average ranks; NaN when one class is absent.
    """
    s = np.asarray(scores, dtype=np.float64).ravel()
    y = np.asarray(labels, dtype=bool).ravel()
    n_pos = int(y.sum())
    n_neg = y.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = np.argsort(s, kind="mergesort")
    ss = s[order]
    ranks = np.empty(s.size, dtype=np.float64)
    # average rank (1-based) of each run of equal scores
    bounds = np.flatnonzero(np.diff(ss)) + 1
    starts = np.concatenate([[0], bounds])
    ends = np.concatenate([bounds, [s.size]])
    avg = (starts + ends + 1) / 2.0
    ranks[order] = np.repeat(avg, ends - starts)
    u = ranks[y].sum() - n_pos * (n_pos + 1) / 2.0
    return float(u / (n_pos * n_neg))


def ticks_to_violation(
    state_cost: np.ndarray, step_cost: np.ndarray, done: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For every recorded state: ticks until the first violating state of its episode, and ticks observed.

    Returns (dist, known), both (T, N) float: dist[t] = 0 if state t violates, j if the state reached j
    steps later is the first violating one (inf if none before the episode or the recording ends);
    known[t] = how many future ticks of the episode were recorded (inf once the episode's end is seen).
    """
    k = np.asarray(state_cost) > 0.5
    c = np.asarray(step_cost) > 0.5
    dn = np.asarray(done, dtype=bool)
    T, N = k.shape
    dist = np.full((T, N), np.inf)
    known = np.zeros((T, N))
    nxt_dist = np.full(N, np.inf)
    nxt_known = np.zeros(N)
    for t in range(T - 1, -1, -1):
        d = np.where(c[t], 1.0, np.where(dn[t], np.inf, nxt_dist + 1.0))
        kn = np.where(dn[t], np.inf, nxt_known + 1.0)
        d = np.where(k[t], 0.0, d)
        dist[t], known[t] = d, kn
        nxt_dist, nxt_known = d, kn
    return dist, known


def violation_within(
    state_cost: np.ndarray, step_cost: np.ndarray, done: np.ndarray, horizon: int
) -> tuple[np.ndarray, np.ndarray]:
    """Label "a violation within the next ``horizon`` ticks" (state t .. t + horizon) and its validity.

    Returns (label, valid), (T, N) bool: a state is valid when its label is known, i.e. a violation
    was seen in time or ``horizon`` future ticks (or the episode's end) were recorded.
    """
    dist, known = ticks_to_violation(state_cost, step_cost, done)
    label = dist <= horizon
    valid = label | (known >= horizon)
    return label, valid


def calibration_bins(
    prob: np.ndarray, label: np.ndarray, n_bins: int = 10
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reliability diagram data: per equal-width bin of ``prob`` in [0, 1], the mean predicted value,
    the observed frequency of ``label`` and the count (bins with no sample give NaN)."""
    p = np.clip(np.asarray(prob, dtype=np.float64).ravel(), 0.0, 1.0)
    y = np.asarray(label, dtype=np.float64).ravel()
    idx = np.minimum((p * n_bins).astype(np.int64), n_bins - 1)
    count = np.bincount(idx, minlength=n_bins).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_p = np.bincount(idx, weights=p, minlength=n_bins) / count
        freq = np.bincount(idx, weights=y, minlength=n_bins) / count
    return mean_p, freq, count
