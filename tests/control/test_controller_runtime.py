"""The controller's fast runtime path (numpy proprio, frozen policy, batch-1 perception graph)
against the plain implementation it replaces."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from toolaware_core.control.controller import ControllerConfig, ToolAwareController, _frozen_policy
from toolaware_core.perception.features import MODE_ENGAGE, MODE_PROTECTIVE, build_proprio
from toolaware_core.robot import RobotModel
from toolaware_core.workcell import ToolBox, Workcell

# the P3O bundle whose critic reads no near points (perception and policy fuse into one graph)
SHIPPED = Path(__file__).resolve().parents[2] / "models" / "indy7_paper_fast.pt"


def test_numpy_proprio_equals_build_proprio(tiny_workcell: Workcell, robot: RobotModel) -> None:
    c = ToolAwareController(tiny_workcell, robot=robot)
    rng = np.random.default_rng(0)
    for k in range(5):
        q = robot.q_home + rng.uniform(-1, 1, 6)
        c._q_hist = q + rng.normal(0, 0.01, c._q_hist.shape)
        c.tool_box = ToolBox(size=tuple(rng.uniform(0.02, 0.2, 3)), offset=tuple(rng.uniform(-0.1, 0.1, 3)))
        c.mode = "protective" if k % 2 else "engage"
        T, T_t = robot.fk(q), robot.fk(q + 0.1)
        got = c._proprio(T, T_t)
        f = torch.float32
        want = build_proprio(
            torch.as_tensor(c._q_hist[None], dtype=f),
            torch.as_tensor(T[None], dtype=f),
            torch.as_tensor(T_t[None], dtype=f),
            torch.as_tensor([c.tool_box.size], dtype=f),
            torch.as_tensor([c.tool_box.offset], dtype=f),
            torch.tensor([MODE_PROTECTIVE if k % 2 else MODE_ENGAGE], dtype=f),
        )
        assert got.dtype == torch.float32
        torch.testing.assert_close(got, want, atol=0, rtol=0)


def test_frozen_policy_equals_act(tiny_workcell: Workcell) -> None:
    from toolaware_core.policy.actor_critic import Policy

    torch.manual_seed(0)
    pol = Policy(32, 43, torch.full((6,), 0.05)).eval()
    with torch.no_grad():
        for p in pol.parameters():
            p.add_(torch.randn_like(p) * 0.3)  # away from the near-zero initial last layer
    fn = _frozen_policy(pol, 32, 43)
    assert fn is not None and _frozen_policy(object(), 32, 43) is None
    # the same with the optional inputs (here 9 numbers)
    pol_in = Policy(32, 43, torch.full((6,), 0.05), inputs=("ik_step", "clearance"), inputs_dim=9).eval()
    with torch.no_grad():
        for p in pol_in.parameters():
            p.add_(torch.randn_like(p) * 0.3)
    fn_in = _frozen_policy(pol_in, 32, 43)
    g = torch.Generator().manual_seed(1)
    for _ in range(5):
        z, pr = torch.randn(1, 32, generator=g), torch.randn(1, 43, generator=g)
        pr[:, 18:36] = torch.eye(3).T[:2].reshape(-1).repeat(3)[:18]
        ex = torch.randn(1, 9, generator=g)
        with torch.no_grad():
            torch.testing.assert_close(
                fn(z, pr, pr[:, :0]), pol.act(z, pr, deterministic=True), atol=1e-7, rtol=1e-6
            )
            torch.testing.assert_close(
                fn_in(z, pr, ex), pol_in.act(z, pr, deterministic=True, extra=ex), atol=1e-7, rtol=1e-6
            )


def _drive(c: ToolAwareController, depth: np.ndarray, ticks: int) -> tuple[list, np.ndarray, np.ndarray]:
    """``ticks`` lock-step ticks from home toward a target 5 cm to the side: the commands, last q, target."""
    q = c.kin.chain.q_home.copy()
    c.reset(q)
    T = c.kin.fk(q)
    T[1, 3] += 0.05
    cmds = []
    for k in range(ticks):
        cmd = c.step(None, q, np.zeros(6), T, stamp=0.02 * k, now=0.02 * k, depth=depth)
        q = cmd.q_des
        cmds.append(cmd)
    return cmds, q, T


@pytest.mark.skipif(not SHIPPED.exists(), reason="shipped bundle not present")
def test_shipped_bundle_fast_path_gives_the_same_commands(workcell: Workcell) -> None:
    """freeze=True (batch-1 perception graph, frozen policy) against the eager modules, on the
    shipped bundle, over a few ticks with memory: commands, critics and occupancy agree."""
    from toolaware_core.control.bench import bench_frames
    from toolaware_core.perception.bundle import ModelBundle

    b = ModelBundle.load(SHIPPED, workcell)
    depth = bench_frames(workcell, 1)[0][0]
    runs = []
    for freeze in (False, True):
        cfg = ControllerConfig(freeze=freeze, critic_threshold=0.0)  # the RL branch: q + a
        c = ToolAwareController(workcell, b, config=cfg)
        assert (c._policy_fn is not None) == freeze and (c._fused is not None) == freeze
        cmds, _, _ = _drive(c, depth, 4)
        runs.append([(m.q_des.copy(), m.diag.v_body, m.diag.v_tool, m.diag.occupancy.copy()) for m in cmds])
    for a, f in zip(*runs):
        np.testing.assert_allclose(f[0], a[0], atol=1e-6)
        assert f[1] == pytest.approx(a[1], abs=1e-5) and f[2] == pytest.approx(a[2], abs=1e-5)
        np.testing.assert_allclose(f[3], a[3], atol=1e-5)


@pytest.mark.skipif(not SHIPPED.exists(), reason="shipped bundle not present")
@pytest.mark.parametrize("inputs", [("ik_step", "clearance"), ("ik_step", "clearance", "closing")])
def test_policy_with_inputs_runs_frozen_and_eager_alike(workcell: Workcell, inputs: tuple[str, ...]) -> None:
    """A policy that reads the nominal IK step and the perceived clearances (and closing speeds): the
    controller computes them between perception and policy (no fused graph); frozen and eager paths give
    the same commands, and the IK-step input is the training world's nominal step for the controller's
    state; reset clears the closing-speed estimate."""
    from toolaware_core.control.bench import bench_frames
    from toolaware_core.perception.bundle import ModelBundle
    from toolaware_core.perception.features import proprio_dim
    from toolaware_core.policy.bundle_io import policy_section
    from toolaware_core.policy.config import P3OConfig
    from toolaware_core.policy.inputs import NominalStep
    from toolaware_core.policy.runner import make_policy
    from toolaware_core.robot import load_chain

    b = ModelBundle.load(SHIPPED, workcell)
    chain = load_chain(workcell)
    cfg = P3OConfig(policy_inputs=inputs)
    torch.manual_seed(0)
    pol = make_policy(workcell, chain, b.perception.latent_dim, proprio_dim(chain.nq), cfg)
    with torch.no_grad():
        for p in pol.ac.actor.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    b2 = b.with_policy(policy_section(pol, cfg))
    depth = bench_frames(workcell, 1)[0][0]
    runs = []
    for freeze in (False, True):
        c = ToolAwareController(workcell, b2, config=ControllerConfig(freeze=freeze, critic_threshold=0.0))
        assert c._fused is None and (c._policy_fn is not None) == freeze
        cmds, q, T = _drive(c, depth, 3)
        runs.append([m.q_des.copy() for m in cmds])
        vox = torch.zeros(1, *workcell.grid_shape)
        extra = c._policy_extra(vox, c._prev_occ, c._proprio(c.kin.fk(q), T), q, T)
        q_ik = NominalStep(workcell, chain)(
            torch.as_tensor(q, dtype=torch.float32)[None], torch.as_tensor(T)[None]
        )
        want = ((q_ik - torch.as_tensor(q, dtype=torch.float32)) / pol.action_scale).clamp(-1, 1)
        torch.testing.assert_close(extra[:, : chain.nq], want)
        assert extra.shape == (1, pol.inputs_dim)
        if "closing" in inputs:
            assert c._closing is not None and c._closing.speed.shape == (1, len(chain.capsules) + 1)
            c.reset(q)
            assert float(c._closing.speed.abs().max()) == 0.0
        else:
            assert c._closing is None
    for a, f in zip(*runs):
        np.testing.assert_allclose(f, a, atol=1e-6)


@pytest.mark.skipif(not SHIPPED.exists(), reason="shipped bundle not present")
def test_switch_guard_hands_the_robot_to_the_policy(workcell: Workcell) -> None:
    """``switch_guard_cost``: with the critic saying "safe" on every tick (threshold 1), the branch is the
    policy's exactly on the ticks the guard fires, the IK's on the others; the guard sees this tick's
    occupancy, joints, target, tool box and mode; reset restarts its closing-speed estimate; without a
    self-distance channel the option is refused."""
    from toolaware_core.control.bench import bench_frames
    from toolaware_core.errors import ToolawareError
    from toolaware_core.perception.bundle import ModelBundle

    b = ModelBundle.load(SHIPPED, workcell)
    depth = bench_frames(workcell, 1)[0][0]
    c = ToolAwareController(workcell, b, config=ControllerConfig(critic_threshold=1.0, switch_guard_cost=0.0))
    assert c._guard is not None and c.name == "ours-guard"
    real = c._guard.unsafe
    seen: list[tuple[tuple[int, ...], str]] = []
    answers = iter([True, False, True, False])

    def scripted(occ: torch.Tensor, proprio: torch.Tensor, q: np.ndarray, T: np.ndarray, box: ToolBox,
                 mode: str, points: np.ndarray | None = None, q_points: np.ndarray | None = None) -> bool:  # fmt: skip
        real(
            occ, proprio, q, T, box, mode, points, q_points
        )  # the real check runs on the controller's inputs
        seen.append((tuple(occ.shape), mode))
        return next(answers)

    c._guard.unsafe = scripted  # type: ignore[method-assign]
    cmds, _, _ = _drive(c, depth, 4)
    assert [m.diag.branch for m in cmds] == ["rl", "ik", "rl", "ik"]
    assert [m.diag.guard for m in cmds] == [True, False, True, False]
    assert all("guard_ms" in m.diag.timings for m in cmds)
    assert seen == [((1, *workcell.grid_shape), c.mode)] * 4
    c.reset()
    assert c._guard._fresh
    with pytest.raises(ToolawareError, match="switch_guard_cost"):
        ToolAwareController(workcell, perception=object(), config=ControllerConfig(switch_guard_cost=0.0))


@pytest.mark.skipif(not SHIPPED.exists(), reason="shipped bundle not present")
def test_switch_guard_near_points_take_the_cloud_at_its_capture_joints(workcell: Workcell) -> None:
    """``switch_guard_near_points``: the guard gets the tick's cloud and the joints of the history tick
    nearest to the cloud's stamp (now, one tick back, or the oldest entry when older); a patch of three
    returns 3 cm from the forearm's surface makes it fire where an empty cloud, a lone return (speckle)
    or the same patch without the option do not."""
    from toolaware_core.perception.bundle import ModelBundle

    b = ModelBundle.load(SHIPPED, workcell)
    cfg = ControllerConfig(critic_threshold=1.0, switch_guard_cost=0.0, switch_guard_near_points=True)
    c = ToolAwareController(workcell, b, config=cfg)
    assert c._guard is not None and c._guard.near_points is not None
    dt = workcell.dt
    c._q_hist = np.arange(c._q_hist.size, dtype=float).reshape(c._q_hist.shape)
    np.testing.assert_array_equal(c._q_at(1.0, 1.0), c._q_hist[0])
    np.testing.assert_array_equal(c._q_at(1.0 - 1.2 * dt, 1.0), c._q_hist[1])
    np.testing.assert_array_equal(c._q_at(0.0, 1.0), c._q_hist[-1])
    np.testing.assert_array_equal(c._q_at(None, 1.0), c._q_hist[0])
    q = c.kin.chain.q_home.copy()
    c.reset(q)
    T = c.kin.fk(q)
    T[0, 3] += 0.1  # the nominal step moves the arm
    a, b_, _ = c._guard.world.capsules_at(torch.as_tensor(q, dtype=torch.float32)[None])
    r = float(c._guard.world.cap_r[3])
    mid = ((a[0, 3] + b_[0, 3]) / 2).numpy()
    answers = []
    lone = np.array([mid + [0.0, 0.0, r + 0.03]], np.float32)
    patch = lone + np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.01, 0.0]], np.float32)
    for cloud in (np.zeros((0, 3), np.float32), lone, patch):
        c.reset(q)
        cmd = c.step(cloud, q, np.zeros(6), T, stamp=0.0, now=0.0)
        answers.append(cmd.diag.guard)
    cells_only = ToolAwareController(
        workcell, b, config=dataclasses.replace(cfg, switch_guard_near_points=False)
    )
    cells_only.reset(q)
    answers.append(cells_only.step(cloud, q, np.zeros(6), T, stamp=0.0, now=0.0).diag.guard)
    # a lone return is speckle; a patch fires the guard; the cells alone do not see it (inside the shell)
    assert answers == [False, False, True, False]


@pytest.mark.skipif(not SHIPPED.exists(), reason="shipped bundle not present")
def test_critic_motion_features_run_frozen_and_eager_alike(workcell: Workcell) -> None:
    """A perception model with the critic's motion features: the controller keeps its cell history (no
    fused graph), frozen and eager paths give the same critics past the lag, and reset clears it."""
    from toolaware_core.control.bench import bench_frames
    from toolaware_core.perception.bundle import ModelBundle
    from toolaware_core.perception.config import PerceptionConfig
    from toolaware_core.perception.model import PerceptionModel
    from toolaware_core.perception.motion import MOTION_FEATURES
    from toolaware_core.perception.train import warm_start

    b = ModelBundle.load(SHIPPED, workcell)
    m = PerceptionModel.from_workcell(workcell, PerceptionConfig(critic_motion=True, motion_lag_ticks=3))
    warm_start(m, b.perception)
    with torch.no_grad():
        m.critic[0].weight[:, -MOTION_FEATURES:].normal_(0, 1.0)  # the motion inputs count
    b2 = dataclasses.replace(b, perception=m.eval())
    depth = bench_frames(workcell, 1)[0][0]
    runs = []
    for freeze in (False, True):
        c = ToolAwareController(workcell, b2, config=ControllerConfig(freeze=freeze, critic_threshold=0.0))
        assert c._fused is None and c._history is not None
        cmds, _, _ = _drive(c, depth, 6)
        assert int(c._history.age[0]) == 6
        runs.append([(k.diag.v_body, k.diag.v_tool) for k in cmds])
        c.reset()
        assert int(c._history.age[0]) == 0
    np.testing.assert_allclose(np.array(runs[1]), np.array(runs[0]), atol=1e-5)


@pytest.mark.skipif(not SHIPPED.exists(), reason="shipped bundle not present")
def test_critic_path_look_ahead_runs_frozen_and_eager_alike(workcell: Workcell) -> None:
    """A perception model with the critic's path look-ahead: frozen, the batch-1 graph with the path's
    IK in the warp launch, fused with the policy; frozen and eager paths give the same critics and
    commands."""
    from toolaware_core.control.bench import bench_frames
    from toolaware_core.perception.bundle import ModelBundle
    from toolaware_core.perception.model import PerceptionModel
    from toolaware_core.perception.train import warm_start

    b = ModelBundle.load(SHIPPED, workcell)
    cfg = dataclasses.replace(b.perception.config, critic_path=True)
    m = PerceptionModel.from_workcell(workcell, cfg)
    warm_start(m, b.perception)
    with torch.no_grad():
        m.critic[0].weight[:, -4 * cfg.path_steps :].normal_(0, 1.0)  # the path inputs count
    b2 = dataclasses.replace(b, perception=m.eval())
    depth = bench_frames(workcell, 1)[0][0]
    runs = []
    for freeze in (False, True):
        c = ToolAwareController(workcell, b2, config=ControllerConfig(freeze=freeze, critic_threshold=0.0))
        assert (c._fused is not None) == freeze
        cmds, _, _ = _drive(c, depth, 4)
        runs.append([(k.diag.v_body, k.diag.v_tool, *k.q_des) for k in cmds])
    np.testing.assert_allclose(np.array(runs[1]), np.array(runs[0]), atol=1e-5)


@pytest.mark.skipif(not SHIPPED.exists(), reason="shipped bundle not present")
def test_a_path_that_moves_the_target_reads_the_targets_velocity(workcell: Workcell) -> None:
    """``path_target_motion``: the controller hands the model its target's velocity (the difference of
    consecutive targets over the control period, 0 after a reset and after a jump), frozen (fused with
    the policy, the velocity in the warp launch) and eager alike; under a sweeping target the critics
    differ from those of the same weights with a fixed-target path, from the second tick on."""
    from toolaware_core.control.bench import bench_frames
    from toolaware_core.perception.bundle import ModelBundle
    from toolaware_core.perception.model import PerceptionModel
    from toolaware_core.perception.train import warm_start

    b = ModelBundle.load(SHIPPED, workcell)
    depth = bench_frames(workcell, 1)[0][0]
    dt = workcell.dt
    runs = {}
    for moves in (False, True):
        cfg = dataclasses.replace(b.perception.config, critic_path=True, path_target_motion=moves)
        m = PerceptionModel.from_workcell(workcell, cfg)
        warm_start(m, b.perception)
        with torch.no_grad():
            g = torch.Generator().manual_seed(0)
            m.critic[0].weight[:, -4 * cfg.path_steps :].normal_(0, 1.0, generator=g)  # the path inputs count
        b2 = dataclasses.replace(b, perception=m.eval())
        for freeze in (False, True):
            c = ToolAwareController(
                workcell, b2, config=ControllerConfig(freeze=freeze, critic_threshold=0.0)
            )
            assert (c._fused is not None) == freeze
            q = c.kin.chain.q_home.copy()
            c.reset(q)
            T = c.kin.fk(q)
            out = []
            for k in range(4):
                T[1, 3] += 0.3 * dt  # the target sweeps at 0.3 m/s
                cmd = c.step(None, q, np.zeros(6), T, stamp=dt * k, now=dt * k, depth=depth)
                q = cmd.q_des
                out.append((cmd.diag.v_body, cmd.diag.v_tool, *cmd.q_des))
            runs[moves, freeze] = np.array(out)
            if moves:
                c.reset()
                T = c.kin.fk(c.kin.chain.q_home)
                assert float(c._target_velocity(T).abs().max()) == 0.0  # the first tick after a reset
                T[1, 3] += 0.1 * dt
                np.testing.assert_allclose(c._target_velocity(T).numpy(), [[0.0, 0.1, 0.0]], atol=1e-4)
                T[1, 3] += 0.1  # a jump to a new waypoint, not a motion
                assert float(c._target_velocity(T).abs().max()) == 0.0
    for moves in (False, True):
        np.testing.assert_allclose(runs[moves, True], runs[moves, False], atol=1e-5)
    np.testing.assert_allclose(runs[True, False][0], runs[False, False][0], atol=1e-6)  # tick 0: v = 0
    assert np.abs(runs[True, False][1:, :2] - runs[False, False][1:, :2]).max() > 1e-4


@pytest.mark.skipif(not SHIPPED.exists(), reason="shipped bundle not present")
def test_a_near_point_critic_reads_the_clouds_near_points(workcell: Workcell, monkeypatch) -> None:  # noqa: ANN001
    """``critic_near_points``: the controller hands the model the near points of each cloud (those of
    ``CloudNearPoints`` at the capture joints), frozen (perception and policy in one batch-1 graph where
    warp runs the kinematics) and eager alike; from a depth image alone, those of its unprojected pixels."""
    from toolaware_core.control.bench import bench_frames
    from toolaware_core.perception.bundle import ModelBundle
    from toolaware_core.perception.cloud_near_points import CloudNearPoints
    from toolaware_core.perception.model import PerceptionModel
    from toolaware_core.perception.train import warm_start

    b = ModelBundle.load(SHIPPED, workcell)
    cfg = dataclasses.replace(b.perception.config, critic_path=True, critic_near_points=True)
    m = PerceptionModel.from_workcell(workcell, cfg)
    warm_start(m, b.perception)
    k = 2 * (1 + cfg.path_steps)
    with torch.no_grad():
        m.critic[0].weight[:, -k:].normal_(0, 2.0, generator=torch.Generator().manual_seed(1))
    m.eval()
    b2 = dataclasses.replace(b, perception=m)
    depth, points = bench_frames(workcell, 1)[0]
    runs = []
    for freeze in (False, True):
        c = ToolAwareController(workcell, b2, config=ControllerConfig(freeze=freeze, critic_threshold=0.0))
        if freeze:
            from toolaware_core.perception import self_kinematics

            assert (c._fused is not None) == self_kinematics.available()  # the fused graph takes the points
        q = c.kin.chain.q_home.copy()
        c.reset(q)
        T = c.kin.fk(q)
        cmd = c.step(points, q, np.zeros(6), T, stamp=0.0, now=0.0)
        assert not cmd.hold
        runs.append((cmd.diag.v_body, cmd.diag.v_tool))
    np.testing.assert_allclose(runs[1], runs[0], atol=1e-5)
    # what the eager controller hands the model: the near points of CloudNearPoints
    import toolaware_core.control.controller as controller_module

    seen: dict = {}
    real = controller_module.perceive

    def spy(*args, **kw):  # noqa: ANN002, ANN003, ANN202
        seen.update(args=args, kw=kw)
        return real(*args, **kw)

    monkeypatch.setattr(controller_module, "perceive", spy)
    c = ToolAwareController(workcell, b2, config=ControllerConfig(freeze=False, critic_threshold=0.0))
    q = c.kin.chain.q_home.copy()
    c.reset(q)
    c.step(points, q, np.zeros(6), c.kin.fk(q), stamp=0.0, now=0.0)
    near = CloudNearPoints(workcell)(points, q, c.tool_box)
    assert int(torch.isfinite(near).all(-1).sum()) > 0  # the cloud has returns next to the arm
    torch.testing.assert_close(seen["kw"]["near_points"], near)
    # a depth image alone: the near points of its pixels (4 i, 4 j), unprojected (<= 20,000 of 640 x 480)
    from toolaware_core.perception.voxelizer import depth_to_points

    c.reset(q)
    c.step(None, q, np.zeros(6), c.kin.fk(q), stamp=0.0, now=0.0, depth=depth)
    pix = depth_to_points(depth, workcell.cameras[0], 4)
    assert len(pix) <= 20_000
    torch.testing.assert_close(seen["kw"]["near_points"], CloudNearPoints(workcell)(pix, q, c.tool_box))
    # with the near-point memory: the model reads the memory, which holds this cloud's points; reset clears it
    cfg_m = dataclasses.replace(cfg, near_points_memory=True)
    mm = PerceptionModel.from_workcell(workcell, cfg_m)
    mm.load_state_dict(m.state_dict())
    c = ToolAwareController(
        workcell,
        dataclasses.replace(b, perception=mm.eval()),
        config=ControllerConfig(freeze=False, critic_threshold=0.0),  # eager: perceive (the spy) runs
    )
    assert c._near_memory is not None and mm.visibility
    c.reset(q)
    seen.clear()
    frames: list = []
    real_update = c._near_memory.update
    c._near_memory.update = lambda near, saw, pr: (frames.append(saw), real_update(near, saw, pr))[1]
    c.step(points, q, np.zeros(6), c.kin.fk(q), stamp=0.0, now=0.0)
    # the voxels the memory is told this frame saw: the observation grid >= 0, as in training
    from toolaware_core.perception.visibility import PointsVisibility, observation_grid
    from toolaware_core.perception.voxelizer import VoxelGridSpec, Voxelizer

    spec = VoxelGridSpec.from_workcell(workcell)
    pts32 = np.asarray(points, np.float32)
    obs = observation_grid(
        Voxelizer(spec, "numpy")(pts32), PointsVisibility(spec, list(workcell.cameras))(pts32)
    )
    np.testing.assert_array_equal(frames[0].reshape(-1).numpy(), (obs >= 0).reshape(-1))
    assert 0 < int(frames[0].sum()) < frames[0].numel()
    got = seen["kw"]["near_points"]
    assert got.shape[1] == cfg_m.near_memory_count
    torch.testing.assert_close(got, c._near_memory.points)
    fresh = near[torch.isfinite(near).all(-1)]
    kept = got[torch.isfinite(got).all(-1)]
    assert kept.shape == fresh.shape  # the first frame: its own points, the nearest first
    c.reset(q)
    assert not torch.isfinite(c._near_memory.points).any()


@pytest.mark.skipif(not SHIPPED.exists(), reason="shipped bundle not present")
def test_visibility_model_reads_the_observation_grid(workcell: Workcell) -> None:
    """A model with ``visibility_input``: the controller hands it the observation grid (the depth
    image's cells, UNSEEN where the camera saw no centre), from a depth image and from its cloud alike,
    and the frozen graph gives the eager model's occupancy."""
    from toolaware_core.control.bench import bench_frames
    from toolaware_core.perception.bundle import ModelBundle
    from toolaware_core.perception.config import PerceptionConfig
    from toolaware_core.perception.model import PerceptionModel
    from toolaware_core.perception.train import warm_start
    from toolaware_core.perception.visibility import DepthVisibility, observation_grid
    from toolaware_core.perception.voxelizer import UNSEEN, DepthVoxelizer, VoxelGridSpec, auto_pixel_stride

    b = ModelBundle.load(SHIPPED, workcell)
    m = PerceptionModel.from_workcell(workcell, PerceptionConfig(visibility_input=True))
    warm_start(m, b.perception)
    with torch.no_grad():
        m.cell1.weight[:, -1].normal_(0, 1.0)  # the "seen" input counts
    b2 = dataclasses.replace(b, perception=m.eval())
    depth, points = bench_frames(workcell, 1)[0]
    spec = VoxelGridSpec.from_workcell(workcell)
    cam = workcell.cameras[0]
    occ = DepthVoxelizer(spec, cam, "torch", pixel_stride=auto_pixel_stride(spec, cam))(depth).numpy()
    want = observation_grid(occ, DepthVisibility(spec, cam)(depth))
    assert (want == UNSEEN).sum() > 100
    seen_inputs: list[torch.Tensor] = []
    hook = m.register_forward_pre_hook(lambda _mod, args: seen_inputs.append(args[0].clone()))
    c = ToolAwareController(workcell, b2, config=ControllerConfig(freeze=False, critic_threshold=0.0))
    assert c._visibility
    _drive(c, depth, 1)
    eager = c._occ_np.copy()
    q = c.kin.chain.q_home.copy()
    c.reset(q)
    c.step(points, q, np.zeros(6), c.kin.fk(q), stamp=0.0, now=0.0)
    hook.remove()
    np.testing.assert_array_equal(seen_inputs[0][0].numpy(), want)
    from_points = seen_inputs[1][0].numpy()
    assert (from_points == UNSEEN).sum() > 100
    # the cloud's z-buffer and the depth image agree on most cells (they differ at surface edges)
    assert np.mean((from_points == UNSEEN) == (want == UNSEEN)) > 0.93
    frozen = ToolAwareController(workcell, b2, config=ControllerConfig(freeze=True, critic_threshold=0.0))
    assert frozen._fused is not None
    _drive(frozen, depth, 1)
    np.testing.assert_allclose(frozen._occ_np, eager, atol=1e-5)


DEFAULT = Path(__file__).resolve().parents[2] / "models" / "indy7_paper.pt"


@pytest.mark.skipif(not DEFAULT.exists(), reason="default bundle not present")
def test_default_bundle_runs_frozen_and_eager_alike_on_a_cloud(workcell: Workcell) -> None:
    """The default bundle (a critic that reads the cloud's near points, a policy with inputs): the frozen
    path (batch-1 graph, frozen policy) and the eager modules give the same commands, critics and
    occupancy over a few ticks on a point cloud; a depth image alone runs as well."""
    from toolaware_core.control.bench import bench_frames
    from toolaware_core.perception.bundle import ModelBundle

    b = ModelBundle.load(DEFAULT, workcell)
    assert b.perception.near and b.policy is not None
    depth, points = bench_frames(workcell, 1)[0]
    runs = []
    for freeze in (False, True):
        c = ToolAwareController(workcell, b, config=ControllerConfig(freeze=freeze, critic_threshold=0.0))
        q = c.kin.chain.q_home.copy()
        c.reset(q)
        T = c.kin.fk(q)
        T[1, 3] += 0.05
        cmds = []
        for k in range(4):
            cmd = c.step(points, q, np.zeros(6), T, stamp=0.02 * k, now=0.02 * k)
            assert not cmd.hold
            q = cmd.q_des
            cmds.append((cmd.q_des.copy(), cmd.diag.v_body, cmd.diag.v_tool, cmd.diag.occupancy.copy()))
        runs.append(cmds)
        c.reset(c.kin.chain.q_home.copy())  # a depth image alone runs too (its pixels give the near points)
        cmd = c.step(None, c.kin.chain.q_home, np.zeros(6), T, stamp=0.1, now=0.1, depth=depth)
        assert not cmd.hold and np.isfinite(cmd.q_des).all()
    for a, f in zip(*runs):
        np.testing.assert_allclose(f[0], a[0], atol=1e-6)
        assert f[1] == pytest.approx(a[1], abs=1e-5) and f[2] == pytest.approx(a[2], abs=1e-5)
        np.testing.assert_allclose(f[3], a[3], atol=1e-5)
