"""The batch-1 inference graph (FrozenPerception's fast path) against the eager PerceptionModel."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from toolaware_core.perception.batch1 import Batch1Graph, supports
from toolaware_core.perception.config import PerceptionConfig
from toolaware_core.perception.features import JOINT_HISTORY, build_proprio
from toolaware_core.perception.model import FrozenPerception, PerceptionModel
from toolaware_core.perception.motion import NO_FRAME
from toolaware_core.perception.self_kinematics import SelfKinematics
from toolaware_core.perception.voxelizer import UNSEEN
from toolaware_core.robot import load_chain

# the P3O bundle whose critic reads no near points (perception and policy fuse into one graph)
SHIPPED = Path(__file__).resolve().parents[2] / "models" / "indy7_paper_fast.pt"


def _proprio(chain, rng: np.random.Generator) -> torch.Tensor:  # noqa: ANN001
    """A proprio vector of a random configuration, target and tool box (build_proprio layout)."""
    q = chain.q_home + rng.uniform(-1.5, 1.5, chain.nq)
    f = torch.float32
    q_hist = torch.as_tensor(q + rng.normal(0, 0.01, (JOINT_HISTORY, chain.nq)), dtype=f)[None]
    T = torch.as_tensor(chain.link_pose(q, chain.ee_frame), dtype=f)[None]
    T_t = torch.as_tensor(chain.link_pose(q + rng.normal(0, 0.2, chain.nq), chain.ee_frame), dtype=f)[None]
    size = torch.as_tensor(rng.uniform(0.02, 0.25, (1, 3)), dtype=f)
    offset = torch.as_tensor(rng.uniform(-0.05, 0.15, (1, 3)), dtype=f)
    return build_proprio(q_hist, T, T_t, size, offset, torch.tensor([float(rng.integers(2))]))


def _randomize(m: PerceptionModel, seed: int) -> PerceptionModel:
    """Weights and proprio normalizer away from their initial values (biases too)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in m.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.1)
        m.set_proprio_normalizer(
            torch.randn(m.proprio_dim, generator=g), torch.rand(m.proprio_dim, generator=g) + 0.2
        )
    return m.eval()


def _check(m: PerceptionModel, seed: int, atol: float = 1e-5) -> None:
    rng = np.random.default_rng(seed)
    mask_rng = np.random.default_rng(seed + 1)  # its own stream: the other inputs stay those of seed
    chain = load_chain_cached(m)
    b1 = Batch1Graph(m).eval()
    frozen = FrozenPerception(m)  # the self distance's kinematics in warp, where the model has one
    frozen_torch = FrozenPerception(m, warp_kinematics=False)
    frozen_jit = FrozenPerception(m, static_runtime=False)  # the TorchScript interpreter
    assert frozen.graph == frozen_torch.graph == frozen_jit.graph == "batch1"
    assert frozen.runtime == frozen_torch.runtime == "static" and frozen_jit.runtime == "jit"
    assert frozen.kinematics == ("warp" if m.self_distance is not None else "torch")
    assert frozen_torch.kinematics == "torch"
    kin = SelfKinematics(b1) if m.self_distance is not None else None
    for i in range(6):
        vox = torch.as_tensor(rng.random((1, *m.grid_shape)) < 0.15, dtype=torch.float32)
        unseen = torch.as_tensor(mask_rng.random((1, *m.grid_shape)) < 0.25) & (vox == 0)
        vox[unseen] = UNSEEN  # the observation grid: every model reads occupancy, some "seen" too
        prev = torch.as_tensor(rng.random((1, *m.grid_shape)), dtype=torch.float32)
        pr = _proprio(chain, rng)
        lag = torch.as_tensor(rng.random((1, vox.numel())) < 0.2, dtype=torch.float32)
        if i % 3 == 2:  # no frame that old: the lagged features copy the current ones
            lag.fill_(NO_FRAME)
        with torch.no_grad():
            ref = m(vox, prev, pr, lag)
            z, occ, vb, vt = b1(vox, prev, pr, lag)
            fo = frozen(vox, prev, pr, lag)
            ft = frozen_torch(vox, prev, pr, lag)
            fj = frozen_jit(vox, prev, pr, lag)
        outs = [(z, occ, vb, vt)] + [
            (f.latent, f.occ_logits, f.v_body_logit, f.v_tool_logit) for f in (fo, ft, fj)
        ]
        for got in outs:
            torch.testing.assert_close(got[0], ref.latent, atol=atol, rtol=1e-5)
            torch.testing.assert_close(got[1], ref.occ_logits, atol=atol, rtol=1e-5)
            torch.testing.assert_close(got[2], ref.v_body_logit, atol=atol, rtol=1e-5)
            torch.testing.assert_close(got[3], ref.v_tool_logit, atol=atol, rtol=1e-5)
        torch.testing.assert_close(fo.v_body, ref.v_body, atol=atol, rtol=1e-5)
        if kin is not None:
            with torch.no_grad():
                db, dt = m.self_distance.parts(pr)
                gb, gt = b1.self_distance(pr[0])
                # warp's kinematics against the graph's torch ones (float32 both, other order; the
                # path's IK steps round more)
                kin_atol = 2e-6 if not b1.path_steps else 2e-5
                torch.testing.assert_close(kin(pr), b1.self_coefficients(pr[0]), atol=kin_atol, rtol=1e-5)
            # |p|^2 - 2 p.a + |a|^2 in float32 (both) rounds to ~1e-6 m (|p| ~ 1 m), more near the capsules; the matmul order differs
            torch.testing.assert_close(gb, db[0], atol=2e-5, rtol=0)
            torch.testing.assert_close(gt, dt[0], atol=2e-5, rtol=0)


_CHAINS: dict[int, object] = {}


def load_chain_cached(m: PerceptionModel):  # noqa: ANN201
    """The robot chain behind the model's self-distance (or the default robot)."""
    from toolaware_core.workcell.io import load_workcell
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    if 0 not in _CHAINS:
        _CHAINS[0] = load_chain(load_workcell(DEFAULT_WORKCELL_PATH))
    return _CHAINS[0]


@pytest.mark.parametrize(
    "config",
    [
        PerceptionConfig(),
        PerceptionConfig(critic_proximity=False),
        PerceptionConfig(self_distance=False, critic_proximity=False),
        PerceptionConfig(enc_channels=(4, 8, 8), dec_channels=4, proximity_radii_m=(0.1,)),
        PerceptionConfig(critic_motion=True),
        PerceptionConfig(visibility_input=True),
        PerceptionConfig(critic_path=True, path_steps=3),
        PerceptionConfig(critic_path=True, path_steps=1),
    ],
    ids=[
        "default",
        "no_proximity",
        "no_self_distance",
        "narrow",
        "motion",
        "visibility",
        "path",
        "path_one_pose",
    ],
)
@pytest.mark.parametrize("cell", ["tiny_workcell", "workcell"])
def test_batch1_graph_equals_eager_model(config: PerceptionConfig, cell: str, request) -> None:  # noqa: ANN001
    wc = request.getfixturevalue(cell)
    m = _randomize(PerceptionModel.from_workcell(wc, config), 3)
    assert supports(m)
    _check(m, seed=7)


@pytest.mark.skipif(not SHIPPED.exists(), reason="shipped bundle not present")
def test_batch1_graph_equals_shipped_model(workcell) -> None:  # noqa: ANN001
    from toolaware_core.perception.bundle import ModelBundle

    m = ModelBundle.load(SHIPPED, workcell).perception.eval()
    # the trained weights amplify float32 rounding of the self channel: warp's kinematics differ from
    # torch's by an ulp (1.2e-7), which moved one cell's distance by 5.5e-7 m and a logit by 2.7e-5
    _check(m, seed=11, atol=5e-5)


def test_other_batch_sizes_use_the_traced_forward(tiny_workcell) -> None:  # noqa: ANN001
    m = PerceptionModel.from_workcell(tiny_workcell).eval()
    assert FrozenPerception(m, batch=2).graph == "traced_forward"
    assert FrozenPerception(m, fast=False).graph == "traced_forward"
    assert FrozenPerception(m, batch=2).kinematics == "torch"


def test_warp_kinematics_of_a_moving_arm_and_a_resized_tool(workcell) -> None:  # noqa: ANN001
    """SelfKinematics against the graph's torch kinematics over many configurations and tool boxes, and
    the coefficients against their definition: rows [-2 a, |a|^2, 1], [w, -a.w, 0] from the chain's own
    capsule segments (numpy FK), the box frame's rows from the flange pose and the tool offset, the half
    size."""
    m = PerceptionModel.from_workcell(workcell).eval()
    b1 = Batch1Graph(m).eval()
    kin = SelfKinematics(b1)
    assert kin._forward is not None  # warp 1.19's launch record: the direct call is taken
    chain = load_chain_cached(m)
    rng = np.random.default_rng(4)
    nc = b1.n_caps
    for _ in range(20):
        pr = _proprio(chain, rng)
        with torch.no_grad():
            got = kin(pr).clone()
            torch.testing.assert_close(got, b1.self_coefficients(pr[0]), atol=2e-6, rtol=1e-5)
        kin.coef.zero_()
        kin._launch.launch()  # warp's own replay of the same record writes the same values
        assert torch.equal(kin.coef, got)
    import copy
    import pickle

    for dup in (copy.deepcopy, pickle.dumps):  # a copy would read the original's buffers: refused
        with pytest.raises(TypeError, match="cannot be copied"):
            dup(kin)
        q = pr[0, : chain.nq].double().numpy()
        rows = got[: 5 * (2 * nc + 3)].view(2 * nc + 3, 5).double().numpy()
        for c, (a, b) in enumerate(chain.capsule_segments(q)):
            w = (b - a) / np.linalg.norm(b - a)
            np.testing.assert_allclose(rows[c], [*(-2 * a), a @ a, 1.0], atol=2e-5)
            np.testing.assert_allclose(rows[nc + c], [*w, -(a @ w), 0.0], atol=2e-5)
        T = chain.link_pose(q, chain.ee_frame)
        off = pr[0, b1.offset_start : b1.offset_start + 3].double().numpy()
        want = np.concatenate([T[:3, :3].T, -(T[:3, :3].T @ T[:3, 3] + off)[:, None], np.zeros((3, 1))], 1)
        np.testing.assert_allclose(rows[2 * nc :], want, atol=2e-5)
        size = pr[0, b1.size_start : b1.size_start + 3].double().numpy()
        np.testing.assert_allclose(got[5 * (2 * nc + 3) :].double().numpy(), size / 2, atol=1e-7)


def _rotated_target(pr: torch.Tensor, nq: int, R: np.ndarray, dp: np.ndarray) -> torch.Tensor:
    """``pr`` with its target pose (build_proprio layout) set to the current flange pose times (R, dp)."""
    i = JOINT_HISTORY * nq
    p = pr[0, i : i + 3].double().numpy()
    c0, c1 = pr[0, i + 3 : i + 6].double().numpy(), pr[0, i + 6 : i + 9].double().numpy()
    Rf = np.stack([c0, c1, np.cross(c0, c1)], axis=1)
    Rt = Rf @ R
    out = pr.clone()
    out[0, i + 9 : i + 12] = torch.as_tensor(p + Rf @ dp)
    out[0, i + 12 : i + 18] = torch.as_tensor(np.concatenate([Rt[:, 0], Rt[:, 1]]))
    return out


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_warp_kinematics_of_the_nominal_path(workcell) -> None:  # noqa: ANN001
    """The path look-ahead's IK in the warp launch: its poses' rows against the graph's torch path
    (``NominalPath``, the world's nominal IK) and against their definition from the chain's numpy FK at
    the torch path's joints; random targets, targets half a turn away (log3's branch near pi) and a
    wrist roll that must unwind past the last joint's limit."""
    m = PerceptionModel.from_workcell(workcell, PerceptionConfig(critic_path=True)).eval()
    b1 = Batch1Graph(m).eval()
    kin = SelfKinematics(b1)
    chain = load_chain_cached(m)
    nq, nc, k_steps = chain.nq, b1.n_caps, b1.path_steps
    n_rows = 2 * nc + 3
    rng = np.random.default_rng(9)
    cases = [_proprio(chain, rng) for _ in range(12)]
    for _ in range(4):  # a target half a turn about a random axis (and a little away)
        pr = _proprio(chain, rng)
        cases.append(_rotated_target(pr, nq, _rot(rng.normal(size=3), np.pi - 1e-3), rng.normal(0, 0.05, 3)))
    pr = _proprio(chain, rng)  # the last joint near its upper limit, the target rolled past it
    pr[0, nq - 1] = float(chain.q_upper[-1]) - 0.1
    from toolaware_core.perception.features import build_proprio

    q = pr[0, :nq].double().numpy()
    T = torch.as_tensor(chain.link_pose(q, chain.ee_frame), dtype=torch.float32)[None]
    hist = torch.as_tensor(np.tile(q, (JOINT_HISTORY, 1)), dtype=torch.float32)[None]
    pr = build_proprio(hist, T, T, pr[:, -7:-4], pr[:, -4:-1], pr[:, -1])
    cases.append(_rotated_target(pr, nq, _rot(np.array([0.0, 0.0, 1.0]), 0.6), np.zeros(3)))
    moved = 0.0
    for pr in cases:
        with torch.no_grad():
            got = kin(pr).clone()
            want = b1.self_coefficients(pr[0])
            path_q = m.nominal_path(pr, m.self_distance)[0].double().numpy()  # (K, nq)
        torch.testing.assert_close(got, want, atol=2e-5, rtol=1e-5)
        moved = max(moved, float(np.abs(path_q[-1] - pr[0, :nq].double().numpy()).max()))
        off = pr[0, b1.offset_start : b1.offset_start + 3].double().numpy()
        for k in range(k_steps):
            o = 5 * n_rows + 3 + 5 * n_rows * k
            rows = got[o : o + 5 * n_rows].view(n_rows, 5).double().numpy()
            for c, (a, b) in enumerate(chain.capsule_segments(path_q[k])):
                w = (b - a) / np.linalg.norm(b - a)
                np.testing.assert_allclose(rows[c], [*(-2 * a), a @ a, 1.0], atol=5e-5)
                np.testing.assert_allclose(rows[nc + c], [*w, -(a @ w), 0.0], atol=5e-5)
            Tk = chain.link_pose(path_q[k], chain.ee_frame)
            box = np.concatenate(
                [Tk[:3, :3].T, -(Tk[:3, :3].T @ Tk[:3, 3] + off)[:, None], np.zeros((3, 1))], 1
            )
            np.testing.assert_allclose(rows[2 * nc :], box, atol=5e-5)
    assert moved > 0.05  # the paths go somewhere


@pytest.mark.parametrize("motion", [False, True], ids=["path", "path_and_motion"])
def test_a_path_that_moves_the_target_matches_the_eager_model_at_batch_1(workcell, motion: bool) -> None:  # noqa: ANN001
    """``path_target_motion``: the target velocity reaches the path in the warp launch (the batch-1
    graph) and in the traced forward (torch kinematics; with motion features too: lagged cells and
    velocity both), equal to the eager model; it changes the critic's path features, and a call
    without it is a fixed target."""
    cfg = PerceptionConfig(critic_path=True, path_target_motion=True, path_steps=3, critic_motion=motion)
    m = _randomize(PerceptionModel.from_workcell(workcell, cfg), 5)
    assert m.target_motion and supports(m) != motion
    frozen = FrozenPerception(m)
    frozen_torch = FrozenPerception(m, warp_kinematics=False)
    want = ("traced_forward", "torch") if motion else ("batch1", "warp")
    assert (frozen.graph, frozen.kinematics) == want
    assert (frozen_torch.graph, frozen_torch.kinematics) == ("traced_forward", "torch")
    b1 = None if motion else Batch1Graph(m).eval()
    kin = None if b1 is None else SelfKinematics(b1)
    chain = load_chain_cached(m)
    rng = np.random.default_rng(11)
    changed = 0.0
    for _ in range(5):
        vox = torch.as_tensor(rng.random((1, *m.grid_shape)) < 0.15, dtype=torch.float32)
        prev = torch.as_tensor(rng.random((1, *m.grid_shape)), dtype=torch.float32)
        pr = _proprio(chain, rng)
        tv = torch.as_tensor(rng.normal(0, 0.2, (1, 3)), dtype=torch.float32)
        lag = torch.as_tensor(rng.random((1, vox.numel())) < 0.2, dtype=torch.float32) if motion else None
        with torch.no_grad():
            ref = m(vox, prev, pr, lag, tv)
            still = m(vox, prev, pr, lag)
            outs = []
            if b1 is not None and kin is not None:
                torch.testing.assert_close(kin(pr, tv), b1.self_coefficients(pr[0], tv), atol=2e-5, rtol=1e-5)
                outs.append(b1(vox, prev, pr, lag, None, tv))
            fo, ft = frozen(vox, prev, pr, lag, tv), frozen_torch(vox, prev, pr, lag, tv)
            f0 = frozen(vox, prev, pr, lag)
        for got in outs + [(f.latent, f.occ_logits, f.v_body_logit, f.v_tool_logit) for f in (fo, ft)]:
            torch.testing.assert_close(got[0], ref.latent, atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(got[1], ref.occ_logits, atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(got[2], ref.v_body_logit, atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(got[3], ref.v_tool_logit, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(f0.v_body_logit, still.v_body_logit, atol=1e-5, rtol=1e-5)
        changed = max(changed, float((ref.critic_input - still.critic_input).abs().max()))
    assert changed > 1e-3  # the velocity moves the path


def test_frozen_call_records_no_graph_with_grad_on_and_matches_inference_mode(tiny_workcell) -> None:  # noqa: ANN001
    """The no_grad block is skipped where grad is already off: both paths give the same values, and
    with grad on no output takes part in autograd (inputs that require grad included)."""
    m = _randomize(PerceptionModel.from_workcell(tiny_workcell), 5)
    f = FrozenPerception(m)
    g = torch.Generator().manual_seed(2)
    vox = (torch.rand(1, *m.grid_shape, generator=g) < 0.2).float()
    prev = torch.rand(1, *m.grid_shape, generator=g)
    pr = _proprio(load_chain_cached(m), np.random.default_rng(3)).requires_grad_(True)
    on = f(vox, prev, pr)
    assert not any(t.requires_grad for t in (on.latent, on.occ_logits, on.v_body, on.v_tool_logit))
    with torch.inference_mode():
        off = f(vox, prev, pr.detach())
    for a, b in ((on.latent, off.latent), (on.occ_logits, off.occ_logits), (on.v_body, off.v_body)):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
