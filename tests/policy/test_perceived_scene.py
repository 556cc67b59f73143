"""The teacher's perceived scene: clearances against predicted cells, checked by brute force."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from toolaware_core.errors import ToolawareError
from toolaware_core.geometry.sdf_torch import prism_sdf, segment_point_distance
from toolaware_core.perception.features import MODE_ENGAGE, proprio_dim
from toolaware_core.perception.self_geometry import SelfDistance, voxel_centres_world
from toolaware_core.policy.config import P3OConfig
from toolaware_core.policy.evaluate import EvalConfig, evaluate
from toolaware_core.policy.observer import PerceptionMemory
from toolaware_core.policy.perceived_scene import FAR_M, PerceivedScene, PerceivedSceneConfig
from toolaware_core.policy.runner import make_policy, train_policy
from toolaware_core.policy.teacher import SamplingTeacher, TeacherConfig
from toolaware_core.workcell import Workcell
from toolaware_core.world import BatchedWorld, WorldConfig

from .reach_world import TinyPerception


def _setup(
    wc: Workcell, cfg: PerceivedSceneConfig | None = None
) -> tuple[BatchedWorld, torch.Tensor, PerceivedScene]:
    w = BatchedWorld(wc, 3, seed=1, config=WorldConfig(target_pool=64))
    obs = w.reset(seed=1)
    w.obst_on = torch.zeros_like(w.obst_on)  # nothing but the fixtures in the ground truth
    scene = PerceivedScene(w, SelfDistance.from_workcell(wc, w.chain), voxel_centres_world(wc), cfg)
    return w, obs.proprio, scene


def _candidates(w: BatchedWorld, m: int = 5) -> torch.Tensor:
    g = torch.Generator().manual_seed(3)
    return w.q[:, None] + 0.05 * torch.randn(w.num_envs, m, w.nq, generator=g)


def test_segment_point_distance_against_sampling() -> None:
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(4, 3, 3, generator=g), torch.randn(4, 3, 3, generator=g)
    b[0, 0] = a[0, 0]  # a degenerate segment: the distance to its point
    p = torch.randn(4, 5, 3, generator=g)
    t = torch.linspace(0, 1, 20001)
    seg = a[:, :, None] + t[:, None] * (b - a)[:, :, None]  # (4, 3, T, 3)
    ref = (seg[:, :, None] - p[:, None, :, None]).norm(dim=-1).amin(-1)  # (4, 3, 5)
    torch.testing.assert_close(segment_point_distance(a, b, p), ref, atol=2e-4, rtol=0)


def test_nothing_perceived_is_the_fixtures_alone(tiny_workcell: Workcell) -> None:
    """With no cell occupied the scene's clearances are the ground truth's of an obstacle-free world
    (fixtures only), the self-collision flag included."""
    w, proprio, scene = _setup(tiny_workcell)
    scene.update(torch.zeros(3, *tiny_workcell.grid_shape), proprio)
    q = _candidates(w)
    body, tool, hit = scene.clearances_at(q)
    ref_b, ref_t, ref_h = w.clearances_at(q)
    torch.testing.assert_close(body, ref_b.clamp(max=FAR_M))
    torch.testing.assert_close(tool, (ref_t + w.res / 2).clamp(max=FAR_M) - w.res / 2)
    assert torch.equal(hit, ref_h)


def test_one_cell_by_brute_force(tiny_workcell: Workcell) -> None:
    """One occupied cell: each capsule's clearance is its distance to the cell centre (sampled along the
    segment) less radius and margin, or the fixtures' if nearer; the tool box's from its corners."""
    w, proprio, scene = _setup(tiny_workcell, PerceivedSceneConfig(shell_m=0.0, cell_margin_m=0.02))
    centres = scene.centres
    a, b, _ = w.capsules_at(w.q)
    mid = (a[0, 3] + b[0, 3]) / 2
    free = scene.not_fixture.clone()
    cell = int(
        torch.where(
            free, (centres - mid).norm(dim=-1), torch.full_like(free, 1e3, dtype=torch.float32)
        ).argmin()
    )
    occ = torch.zeros(3, centres.shape[0])
    occ[:, cell] = 0.9
    scene.update(occ.reshape(3, *tiny_workcell.grid_shape), proprio)
    q = _candidates(w, 2)
    body, tool, _ = scene.clearances_at(q)
    fx_b, fx_t, _ = w.clearances_at(q)
    a, b, T_we = w.capsules_at(q.reshape(-1, w.nq))
    t = torch.linspace(0, 1, 4001)
    seg = a[:, :, None] + t[:, None] * (b - a)[:, :, None]
    d = (seg - centres[cell]).norm(dim=-1).amin(-1) - w.cap_r - 0.02
    ref_b = torch.minimum(d.view_as(body), fx_b)
    torch.testing.assert_close(body, ref_b, atol=2e-4, rtol=0)
    corners = w.tool.corners().repeat_interleave(2, 0)
    cw = (T_we[:, None, :3, :3] @ corners[..., None]).squeeze(-1) + T_we[:, None, :3, 3]
    d_t = (cw - centres[cell]).norm(dim=-1).amin(-1) - 0.02
    ref_t = torch.minimum(d_t.view_as(tool), fx_t + w.res / 2) - w.res / 2
    torch.testing.assert_close(tool, ref_t, atol=1e-5, rtol=0)


def test_kept_cells_are_the_nearest_outside_shell_and_fixtures(tiny_workcell: Workcell) -> None:
    cfg = PerceivedSceneConfig(max_points=7)
    w, proprio, scene = _setup(tiny_workcell, cfg)
    g = torch.Generator().manual_seed(1)
    occ = torch.rand(3, *tiny_workcell.grid_shape, generator=g)
    scene.update(occ, proprio)
    d_self = scene.self_distance(proprio).reshape(3, -1)
    d_fx = prism_sdf(scene.centres[:, None], w.fixtures[None]).amin(-1)
    for n in range(3):  # brute force: sort the qualifying cells by their distance to the body
        ok = (occ[n].reshape(-1) > 0.5) & (d_self[n] > cfg.shell_m) & (d_fx > cfg.fixture_margin_m)
        ref = d_self[n][ok].sort().values[:7]
        got = torch.stack(
            [d_self[n][(scene.centres == p).all(-1)][0] for p in scene.points[n][scene.valid[n]]]
        )
        torch.testing.assert_close(got.sort().values, ref)
    empty = torch.zeros_like(occ)
    scene.update(empty, proprio)
    assert not bool(scene.valid.any())


def test_teacher_on_an_empty_perceived_scene_takes_the_nominal_step(tiny_workcell: Workcell) -> None:
    w, proprio, scene = _setup(tiny_workcell)
    scene.update(torch.zeros(3, *tiny_workcell.grid_shape), proprio)
    bound = 0.95 * 0.8 * torch.as_tensor(w.chain.dq_max).float() * w.dt
    t = SamplingTeacher(scene, bound, TeacherConfig(candidates=16))
    w.mode = torch.full((3,), float(MODE_ENGAGE))
    d_ik = torch.maximum(torch.minimum(w.nominal_action() - w.q, bound), -bound)
    torch.testing.assert_close(t.act(w.q, w.mode), w.q + d_ik)


def test_config_is_checked() -> None:
    for kw in ({"threshold": 1.0}, {"shell_m": -0.1}, {"cell_margin_m": float("nan")}, {"max_points": 0}):
        with pytest.raises(ToolawareError, match="perceived scene"):
            PerceivedSceneConfig(**kw)  # type: ignore[arg-type]


def test_with_no_obstacles_the_perceived_teacher_is_the_privileged_one(tiny_workcell: Workcell) -> None:
    """No obstacles in the world and nothing predicted occupied: both teachers measure the fixtures
    alone with the same candidates, so the evaluation's outcomes are the same episode for episode."""
    wc = dataclasses.replace(
        tiny_workcell,
        obstacles=dataclasses.replace(tiny_workcell.obstacles, count_min=0, count_max=0),
        control=dataclasses.replace(tiny_workcell.control, episode_s=1.0),
    )

    def make(n: int, seed: int, mode: float | None) -> BatchedWorld:
        return BatchedWorld(wc, n, seed=seed, mode=mode, config=WorldConfig(target_pool=64, labels=False))

    model = TinyPerception(proprio_dim(6), workcell=wc)  # predicts nothing occupied
    cfg = EvalConfig(episodes=3, hold_s=0.3, teacher=TeacherConfig(candidates=8))
    res = evaluate(
        make, wc, cfg, make_perception=lambda n: PerceptionMemory(model, n, wc.grid_shape, "cpu"),
        controllers=("teacher", "perceived_teacher"), show_progress=False,
    )  # fmt: skip
    for mode in ("protective", "engage"):
        assert res["perceived_teacher"][mode] == pytest.approx(res[mode], nan_ok=True)


def test_distillation_from_the_perceived_teacher_runs(tiny_workcell: Workcell, tmp_path: Path) -> None:
    """``teacher.scene = "perceived"`` in training: the scene is fed each tick's predicted occupancy and
    the run finishes with a finite imitation loss."""
    world = BatchedWorld(tiny_workcell, 8, seed=2, config=WorldConfig(target_pool=64, labels=False))
    perc = PerceptionMemory(
        TinyPerception(proprio_dim(6), workcell=tiny_workcell), 8, tiny_workcell.grid_shape, "cpu"
    )
    cfg = P3OConfig(
        num_envs=8, num_steps=4, num_minibatches=1, num_epochs=1, actor_hidden=(16,), critic_hidden=(16,),
        save_interval=100, imitation_target="teacher", rl_loss_weight=0.0, desired_kl=0.0,
        teacher=TeacherConfig(candidates=4, horizons_s=(0.1,), scene="perceived"),
    )  # fmt: skip
    seen: list[float] = []
    train_policy(world, perc, tiny_workcell, cfg, tmp_path, max_iterations=2, show_progress=False,
                 on_iteration=lambda it, s: seen.append(s["train/imitation"]))  # fmt: skip
    assert len(seen) == 2 and all(math.isfinite(v) for v in seen)
    with pytest.raises(ToolawareError, match="teacher scene"):
        TeacherConfig(scene="oracle")


def test_closing_speed_by_hand(tiny_workcell: Workcell) -> None:
    """Two updates with the one occupied cell one cell nearer: the estimate is alpha * change / dt per
    capsule (alpha = dt / tau, the change clipped to one cell), clearances ahead shrink by speed * ahead_s,
    and a reset restarts the estimate."""
    cfg = PerceivedSceneConfig(shell_m=0.0, closing_tau_s=0.5, clip_m=5.0)
    w, proprio, scene = _setup(tiny_workcell, cfg)
    centres = scene.centres
    a, b, _ = w.capsules_at(w.q)
    mid = (a[0, 3] + b[0, 3]) / 2
    ok = scene.not_fixture
    order = torch.where(
        ok, (centres - mid).norm(dim=-1), torch.full_like(ok, 1e3, dtype=torch.float32)
    ).argsort()
    near, far = int(order[0]), int(order[40])
    grid = tiny_workcell.grid_shape

    def one(cell: int) -> torch.Tensor:
        occ = torch.zeros(3, centres.shape[0])
        occ[:, cell] = 0.9
        return occ.reshape(3, *grid)

    scene.update(one(far), proprio)
    assert torch.equal(scene.closing, torch.zeros_like(scene.closing))  # no previous tick yet
    c_far = scene._clear_now(w.q, scene.points, scene.valid, scene.margin)
    scene.update(one(near), proprio)
    c_near = scene._clear_now(w.q, scene.points, scene.valid, scene.margin)
    change = (c_far - c_near).clamp(-w.res, w.res) / w.dt
    torch.testing.assert_close(scene.closing, (w.dt / 0.5) * change)
    assert bool((scene.closing[:, 3] > 0).all())  # the forearm's cell came nearer
    q = _candidates(w, 2)
    body1, tool1, _ = scene.clearances_at(q, ahead_s=0.3)
    cells_b, cells_t, _ = scene._point_clearances(q, scene.points, scene.valid, scene.margin)
    v = scene.closing.clamp(min=0).repeat_interleave(2, 0) * 0.3  # (N M, C + 1)
    fx_b, fx_t, _ = w.clearances_at(q)  # no obstacles in the world: the fixtures alone, which do not move
    ref_b = torch.minimum((cells_b - v[:, :-1]).view_as(body1), fx_b)
    ref_t = torch.minimum((cells_t - v[:, -1]).view_as(tool1), fx_t + w.res / 2) - w.res / 2
    torch.testing.assert_close(body1, ref_b)
    torch.testing.assert_close(tool1, ref_t)
    # one time per candidate: the same as one query per time
    times = torch.tensor([0.0, 0.3])
    body_t, tool_t, hit_t = scene.clearances_at(q, ahead_s=times)
    for m, h in enumerate(times.tolist()):
        b_m, t_m, s_m = scene.clearances_at(q[:, m : m + 1], ahead_s=h)
        torch.testing.assert_close(body_t[:, m : m + 1], b_m)
        torch.testing.assert_close(tool_t[:, m : m + 1], t_m)
        assert torch.equal(hit_t[:, m : m + 1], s_m)
    scene.update(one(near), proprio, reset=torch.tensor([True, False, False]))
    assert bool((scene.closing[0] == 0).all()) and bool((scene.closing[1:] != 0).any())


@pytest.mark.parametrize("critic_bias", [20.0, -20.0])
def test_guarded_switch_only_takes_ik_ticks_away(tiny_workcell: Workcell, critic_bias: float) -> None:
    """``guarded`` is ours with a veto: where the critic already hands the robot to the policy (V ~ 1) the
    outcomes are ours' episode for episode; where the critic says "safe" everywhere (V ~ 0) the guard can
    only take IK ticks away (the IK branch's share is at most ours'), and with the measured cells as the
    prediction (the random scenes' obstacles) it does take some away."""
    wc = dataclasses.replace(tiny_workcell, control=dataclasses.replace(tiny_workcell.control, episode_s=0.6))

    def make(n: int, seed: int, mode: float | None) -> BatchedWorld:
        return BatchedWorld(wc, n, seed=seed, mode=mode, config=WorldConfig(target_pool=64, labels=False))

    class Seeing(TinyPerception):  # predicts the measured cells occupied
        def forward(
            self, voxels: torch.Tensor, prev_occ: torch.Tensor, proprio: torch.Tensor
        ) -> SimpleNamespace:
            out = super().forward(voxels, prev_occ, proprio)
            out.occ_logits = 8.0 * (voxels > 0.5).float() - 4.0
            return out

    torch.manual_seed(0)
    model = Seeing(proprio_dim(6), workcell=wc)
    with torch.no_grad():
        model.net.bias[-2:] = critic_bias
    pcfg = P3OConfig(num_envs=4, num_steps=2, num_minibatches=1, actor_hidden=(16,), critic_hidden=(16,))
    world = make(1, 0, None)
    policy = make_policy(wc, world.chain, model.latent_dim, proprio_dim(6), pcfg)
    cfg = EvalConfig(episodes=3, hold_s=0.2, teacher=TeacherConfig(candidates=4))
    res = evaluate(
        make, wc, cfg, policy=policy, make_perception=lambda n: PerceptionMemory(model, n, wc.grid_shape, "cpu"),
        controllers=("ours", "guarded"), show_progress=False,
    )  # fmt: skip
    for mode in ("protective", "engage"):
        if critic_bias > 0:
            assert res["guarded"][mode] == pytest.approx(res[mode], nan_ok=True)
            assert res["guarded"][mode]["ik_branch"] == 0.0
        else:
            assert res[mode]["ik_branch"] > 50.0
            assert res["guarded"][mode]["ik_branch"] <= res[mode]["ik_branch"] + 1e-6
    if critic_bias < 0:
        assert any(
            res["guarded"][m]["ik_branch"] < res[m]["ik_branch"] - 1.0 for m in ("protective", "engage")
        )


def test_per_candidate_times_on_a_static_scene(tiny_workcell: Workcell) -> None:
    """Without closing speeds the scene is static: per-candidate times give the same clearances as none;
    a times tensor of another length is refused."""
    w, proprio, scene = _setup(tiny_workcell)
    occ = torch.zeros(3, *tiny_workcell.grid_shape)
    occ.view(3, -1)[:, ::37] = 0.9
    scene.update(occ, proprio)
    q = _candidates(w, 2)
    got = scene.clearances_at(q, ahead_s=torch.tensor([0.0, 0.5]))
    for a, b in zip(got, scene.clearances_at(q), strict=True):
        torch.testing.assert_close(a, b)
    with pytest.raises(ToolawareError, match="ahead_s"):
        scene.clearances_at(q, ahead_s=torch.tensor([0.5]))


def test_a_measured_point_inside_the_shell_by_brute_force(tiny_workcell: Workcell) -> None:
    """A measured obstacle point 3 cm from a capsule's surface (inside the 5.5 cm shell, where no cell
    counts): each capsule's clearance is its distance to the point less radius and ``point_margin_m``,
    or the fixtures' if nearer; the tool box's from its corners; a row of inf is no point."""
    cfg = PerceivedSceneConfig(point_margin_m=0.01)
    w, proprio, scene = _setup(tiny_workcell, cfg)
    a, b, _ = w.capsules_at(w.q)
    mid = (a[:, 3] + b[:, 3]) / 2
    away = torch.cross(b[:, 3] - a[:, 3], torch.tensor([[0.0, 0.0, 1.0]]).expand(3, 3), dim=-1)
    away = away / away.norm(dim=-1, keepdim=True)
    point = mid + (w.cap_r[3] + 0.03) * away  # (3, 3)
    near = torch.full((3, 4, 3), float("inf"))
    near[:, 1] = point
    near[2] = float("inf")  # env 2: no point
    occ = torch.zeros(3, *tiny_workcell.grid_shape)
    occ.view(3, -1)[:, scene.not_fixture] = (
        0.9  # every cell occupied: the shell still hides them near the arm
    )
    scene.update(occ, proprio, near_points=near)
    q = w.q[:, None]  # the pose now: the shell is measured from it
    body, tool, _ = scene.clearances_at(q)
    only_cells = PerceivedScene(w, scene.self_distance, voxel_centres_world(tiny_workcell), cfg)
    only_cells.update(occ, proprio)
    cb, ct, _ = only_cells.clearances_at(q)
    a2, b2, T_we = w.capsules_at(w.q)
    t = torch.linspace(0, 1, 4001)
    seg = a2[:, :, None] + t[:, None] * (b2 - a2)[:, :, None]
    d = (seg - point[:, None, None]).norm(dim=-1).amin(-1) - w.cap_r - 0.01
    ref_b = torch.minimum(d, cb[:, 0])
    torch.testing.assert_close(body[:2, 0], ref_b[:2], atol=2e-4, rtol=0)
    torch.testing.assert_close(body[2], cb[2])  # no point: the cells alone
    assert body[0, 0, 3] == pytest.approx(0.02, abs=1e-4)  # 3 cm from the surface, less the 1 cm margin
    assert (cb[:2, 0, 3] > 0.02).all()  # the cells alone do not see it
    corners = w.tool.corners()
    cw = (T_we[:, None, :3, :3] @ corners[..., None]).squeeze(-1) + T_we[:, None, :3, 3]
    d_t = (cw - point[:, None]).norm(dim=-1).amin(-1) - 0.01 - w.res / 2
    torch.testing.assert_close(tool[:2, 0], torch.minimum(d_t, ct[:, 0])[:2], atol=1e-5, rtol=0)
