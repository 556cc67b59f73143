"""count_nonfinite (the depth fault check) against numpy's element-wise count."""

from __future__ import annotations

import numpy as np
import pytest

from toolaware_core.perception.voxelizer import count_nonfinite


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("k", [0, 1, 7])
def test_counts_every_kind_of_non_finite_value(bad: float, k: int) -> None:
    rng = np.random.default_rng(k)
    d = rng.random((48, 64)).astype(np.float32) * 3
    d.flat[rng.choice(d.size, k, replace=False)] = bad
    assert count_nonfinite(d) == int(np.count_nonzero(~np.isfinite(d))) == k


def test_mixed_and_empty() -> None:
    d = np.ones((4, 4), np.float32)
    d[0, 0], d[1, 1], d[2, 2] = np.nan, np.inf, -np.inf
    assert count_nonfinite(d) == 3
    assert count_nonfinite(np.zeros((0,), np.float32)) == 0
