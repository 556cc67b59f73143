"""The controller on CUDA gives what it gives on the CPU (untrained bundle, depth and points input)."""

from __future__ import annotations

import numpy as np
import pytest

from toolaware_core.control.controller import ControllerConfig, ToolAwareController
from toolaware_core.sim.synthetic import synthetic_frame
from toolaware_core.workcell import Workcell


@pytest.mark.gpu
def test_cuda_matches_cpu(tiny_workcell: Workcell) -> None:
    from toolaware_core.geometry.transforms import make_transform

    box = [(make_transform((0.5, 0.1, 0.15), (0, 0, 0)), np.array([0.12, 0.1, 0.3]))]
    depth, pts = synthetic_frame(tiny_workcell, box, seed=0)
    out = {}
    for dev in ("cpu", "cuda"):
        c = ToolAwareController(tiny_workcell, config=ControllerConfig(device=dev))
        q = c.kin.chain.q_home.copy()
        c.reset(q)
        T = c.kin.fk(q + 0.05)
        a = c.step(None, q, np.zeros(6), T, stamp=0.0, now=0.0, depth=depth)
        b = c.step(pts, a.q_des, np.zeros(6), T, stamp=0.02, now=0.02)
        out[dev] = (a, b)
    for k in range(2):
        ca, cu = out["cpu"][k], out["cuda"][k]
        assert ca.diag.branch == cu.diag.branch
        assert ca.diag.v_body == pytest.approx(cu.diag.v_body, abs=1e-4)
        assert ca.diag.occupancy is not None and cu.diag.occupancy is not None
        np.testing.assert_allclose(ca.diag.occupancy, cu.diag.occupancy, atol=1e-4)
        np.testing.assert_allclose(ca.q_des, cu.q_des, atol=1e-6)
