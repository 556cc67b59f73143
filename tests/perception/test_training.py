"""Data collection and training on the tiny workcell with a 4-env world (built once per module)."""

import dataclasses
import json

import pytest
import torch

from toolaware_core.perception.bundle import ModelBundle
from toolaware_core.perception.config import PerceptionConfig, PerceptionConfigError, PerceptionTrainConfig
from toolaware_core.perception.critic import occupancy_pos_weight
from toolaware_core.perception.data import NominalRollouts
from toolaware_core.perception.model import PerceptionModel
from toolaware_core.perception.train import losses, train_perception
from toolaware_core.world import BatchedWorld, WorldConfig


@pytest.fixture(scope="module")
def tiny_world(tiny_workcell):
    return BatchedWorld(tiny_workcell, 4, "cpu", seed=5, config=WorldConfig(target_pool=16))


@pytest.fixture(scope="module")
def tiny_rollout(tiny_workcell, tiny_world):
    """An untrained model and 5 ticks it collected (its predictions are the memory: the closed loop)."""
    torch.manual_seed(0)
    model = PerceptionModel.from_workcell(tiny_workcell, PerceptionConfig(memory_hold=False))
    return model, NominalRollouts(tiny_world).collect(model, 5)


def _factory(world):
    return lambda wc, n, dev, seed: world


def test_rollout_memory_is_the_models_own_prediction(tiny_rollout):
    model, batch = tiny_rollout
    assert batch.voxels.shape == (6, 4, 6, 10, 6) and batch.occupancy.shape == (5, 4, 6, 10, 6)
    assert torch.all(batch.memory[0] == 0)  # fresh episodes start with empty memory
    with torch.no_grad():
        for t in range(5):
            pred = model(batch.voxels[t].float(), batch.memory[t].float(), batch.proprio[t]).occupancy()
            for n in range(4):
                if batch.done[t, n]:
                    assert torch.all(batch.memory[t + 1, n] == 0)
                else:
                    torch.testing.assert_close(batch.memory[t + 1, n].float(), pred[n], atol=1e-3, rtol=0)
    # the recorded state cost of tick t + 1 is the cost returned by the step from tick t
    ok = ~batch.done[:-1]
    assert torch.equal(batch.state_cost[1:][ok], batch.step_cost[:-1][ok])


def test_gradient_steps_decrease_the_loss(tiny_workcell, tiny_rollout):
    _, batch = tiny_rollout
    torch.manual_seed(1)
    model = PerceptionModel.from_workcell(tiny_workcell)
    target = PerceptionModel.from_workcell(tiny_workcell)
    target.load_state_dict(model.state_dict())
    cfg = PerceptionTrainConfig.smoke()
    pw = occupancy_pos_weight(batch.occupancy, cfg.occ_pos_weight_max)
    idx = torch.arange(5 * 4)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    for _ in range(60):
        terms = losses(model, target, batch, idx, cfg, pw)
        first = float(terms["loss"].detach()) if first is None else first
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
    last = float(losses(model, target, batch, idx, cfg, pw)["loss"].detach())
    assert last < 0.7 * first


def _weighted_loss(wc, batch, seed, **weights):  # noqa: ANN001, ANN003, ANN202
    """An untrained model, all 20 samples of the tiny rollout, the self radius, and the model's
    ``loss_occ`` with these ``PerceptionTrainConfig`` weights (positive weight 2)."""
    from toolaware_core.world.world import occupancy_radius

    torch.manual_seed(seed)
    model = PerceptionModel.from_workcell(wc).eval()
    idx = torch.arange(5 * 4)
    near = occupancy_radius(wc.workspace.resolution)
    cfg = dataclasses.replace(PerceptionTrainConfig.smoke(), **weights)
    return model, idx, near, losses(model, model, batch, idx, cfg, 2.0, near)["loss_occ"]


def _hand_bce_terms(model, batch, idx):  # noqa: ANN001, ANN202
    """Per-cell BCE of the model on samples ``idx`` with positive weight 2 (by hand), the logits, the
    labels, and each cell's distance to body and tool box: the pieces of the weighted losses below."""
    N = batch.num_envs
    t, n = idx // N, idx % N
    with torch.no_grad():
        out = model(batch.voxels[t, n].float(), batch.memory[t, n].float(), batch.proprio[t, n])
        d = model.self_distance(batch.proprio[t, n]).reshape(out.occ_logits.shape)
    y = batch.occupancy[t, n].float()
    x = out.occ_logits
    per_cell = 2.0 * y * torch.nn.functional.softplus(-x) + (1 - y) * torch.nn.functional.softplus(x)
    return per_cell, x, y, d, (t, n)


def test_self_weight_scales_the_occupancy_loss_on_cells_near_the_robot(tiny_workcell, tiny_rollout):
    from toolaware_core.perception.critic import weighted_bce_with_logits

    _, batch = tiny_rollout
    model, idx, near, got = _weighted_loss(tiny_workcell, batch, 3, occ_self_weight=5.0)
    per_cell, x, y, d, _ = _hand_bce_terms(model, batch, idx)
    close = d < near
    assert close.any() and (~close).any()
    torch.testing.assert_close(got, (per_cell * torch.where(close, 5.0, 1.0)).mean())
    plain = losses(model, model, batch, idx, PerceptionTrainConfig.smoke(), 2.0, near)["loss_occ"]
    torch.testing.assert_close(plain, weighted_bce_with_logits(x, y, 2.0))


def test_rollout_occluded_seen_is_seen_before_in_the_episode_and_not_now(tiny_rollout):
    _, batch = tiny_rollout
    T, N = batch.num_ticks, batch.num_envs
    vis, done = batch.visible.bool(), batch.done.bool()
    for n in range(N):
        seen = torch.zeros_like(vis[0, n])
        for t in range(T):
            torch.testing.assert_close(batch.occluded_seen[t, n], seen & ~vis[t, n])
            seen = (seen | vis[t, n]) & ~done[t, n]
    assert bool(batch.occluded_seen[1:].any())  # the camera's view changes as the arm moves


def test_occluded_weight_scales_the_occupancy_loss_on_remembered_cells(tiny_workcell, tiny_rollout):
    _, batch = tiny_rollout
    model, idx, near, got = _weighted_loss(
        tiny_workcell, batch, 4, occ_occluded_weight=3.0, occ_self_weight=5.0
    )
    per_cell, _, _, d, (t, n) = _hand_bce_terms(model, batch, idx)
    occl = batch.occluded_seen[t, n]
    assert occl.any() and (~occl).any()
    ref = (per_cell * torch.where(d < near, 5.0, 1.0) * torch.where(occl, 3.0, 1.0)).mean()
    torch.testing.assert_close(got, ref)


def test_occluded_pos_weight_replaces_the_class_weight_on_remembered_occupied_cells(
    tiny_workcell, tiny_rollout
):
    _, batch = tiny_rollout
    model, idx, _, got = _weighted_loss(tiny_workcell, batch, 5, occ_occluded_pos_weight=7.0)
    _, x, y, _, (t, n) = _hand_bce_terms(model, batch, idx)
    occl = batch.occluded_seen[t, n]
    assert (occl & (y > 0.5)).any() and (~occl & (y > 0.5)).any()
    w = torch.where(occl, 7.0, 2.0)  # the batch's positive weight is 2 in _weighted_loss
    sp = torch.nn.functional.softplus
    torch.testing.assert_close(got, (w * y * sp(-x) + (1 - y) * sp(x)).mean())
    with pytest.raises(PerceptionConfigError, match="occ_occluded_pos_weight"):
        PerceptionTrainConfig(occ_occluded_pos_weight=float("nan"))


def test_near_pos_weight_raises_the_class_weight_of_occupied_cells_next_to_the_arm(
    tiny_workcell, tiny_rollout
):
    _, batch = tiny_rollout
    band = 0.3  # the tiny rollout has remembered occupied cells both inside and outside it
    model, idx, _, got = _weighted_loss(
        tiny_workcell, batch, 6, occ_near_pos_weight=5.0, occ_near_m=band, occ_occluded_pos_weight=7.0
    )
    _, x, y, d, (t, n) = _hand_bce_terms(model, batch, idx)
    close, occl = d < band, batch.occluded_seen[t, n]
    occ = y > 0.5
    assert (close & occ).any() and (~close & occ).any()
    assert (close & occl & occ).any() and (~close & occl & occ).any()
    # the batch's weight is 2; remembered cells 7; within the band at least 5 (so max(7, 5) = 7 there)
    w = torch.where(occl, 7.0, 2.0)
    w = torch.where(close, torch.clamp(w, min=5.0), w)
    sp = torch.nn.functional.softplus
    torch.testing.assert_close(got, (w * y * sp(-x) + (1 - y) * sp(x)).mean())
    with pytest.raises(PerceptionConfigError, match="occ_near_pos_weight"):
        PerceptionTrainConfig(occ_near_pos_weight=0.0)
    with pytest.raises(PerceptionConfigError, match="occ_near_m"):
        PerceptionTrainConfig(occ_near_m=-0.1)


def test_smoke_training_writes_bundle_and_resumes(tiny_workcell, tiny_world, tmp_path):
    cfg = PerceptionTrainConfig.smoke(
        num_envs=4,
        rollout_steps=3,
        updates_per_iter=2,
        max_updates_per_iter=2,
        minibatch=8,
        max_iters=2,
        eval_envs=4,
        eval_steps=4,
    )
    s1 = train_perception(
        tiny_workcell, tmp_path, cfg, device="cpu", world_factory=_factory(tiny_world), progress=False
    )
    assert s1["iterations"] == 2 and (tmp_path / "checkpoint.pt").is_file()
    s2 = train_perception(
        tiny_workcell,
        tmp_path,
        cfg,
        device="cpu",
        resume=True,
        world_factory=_factory(tiny_world),
        progress=False,
    )
    assert s2["iterations"] == 4 and s2["runs"] == 2
    b = ModelBundle.load(tmp_path / "bundle.pt", tiny_workcell)
    assert b.trained and b.extra["iterations"] == 4
    for key in ("iou_visible", "iou_occluded_seen", "robot_tool_false_positive_rate", "critic_auroc_body"):
        assert key in b.metrics
    assert json.loads((tmp_path / "train_summary.json").read_text())["iterations"] == 4
    assert any((tmp_path / "tb").iterdir())


@pytest.mark.parametrize(
    ("mode", "trained"),
    [("critic_only", ("critic.",)), ("heads_only", ("dec.", "cell1.", "cell2.", "critic."))],
)
def test_frozen_latent_training_keeps_the_latent_and_the_policy(
    tiny_workcell, tiny_world, tmp_path, mode, trained
):
    cfg = PerceptionTrainConfig.smoke(
        num_envs=4, rollout_steps=3, updates_per_iter=2, max_updates_per_iter=2, minibatch=8, max_iters=2
    )
    torch.manual_seed(2)
    src = ModelBundle(
        workcell_hash=ModelBundle.untrained(tiny_workcell).workcell_hash,
        perception=PerceptionModel.from_workcell(tiny_workcell),
        workcell_name=tiny_workcell.name,
        policy={"marker": [1, 2, 3]},
    )
    src_path = src.save(tmp_path / "src.pt")
    out = tmp_path / "run"
    train_perception(
        tiny_workcell,
        out,
        dataclasses.replace(cfg, gamma=0.99, **{mode: True}),
        device="cpu",
        world_factory=_factory(tiny_world),
        progress=False,
        evaluate_at_end=False,
        init_from=src_path,
    )
    b = ModelBundle.load(out / "bundle.pt", tiny_workcell)
    assert b.policy == {"marker": [1, 2, 3]}
    train_perception(  # a resumed chunk keeps carrying the policy
        tiny_workcell,
        out,
        dataclasses.replace(cfg, gamma=0.99, **{mode: True}),
        device="cpu",
        resume=True,
        world_factory=_factory(tiny_world),
        progress=False,
        evaluate_at_end=False,
    )
    assert ModelBundle.load(out / "bundle.pt", tiny_workcell).policy == {"marker": [1, 2, 3]}
    before, after = src.perception.state_dict(), b.perception.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed and all(k.startswith(trained) for k in changed)
    assert {k.split(".")[0] + "." for k in changed} == set(trained)  # every trained part moved
    g = tiny_workcell.workspace.grid_shape
    x = (torch.rand(2, *g) > 0.8).float()
    pro = torch.randn(2, src.perception.proprio_dim)
    with torch.no_grad():
        z0 = src.perception.eval()(x, torch.zeros_like(x), pro).latent
        z1 = b.perception.eval()(x, torch.zeros_like(x), pro).latent
    torch.testing.assert_close(z1, z0, rtol=0, atol=0)


@pytest.mark.parametrize("mode", ["critic_only", "heads_only"])
def test_frozen_latent_without_a_trained_start_is_refused(tiny_workcell, tiny_world, tmp_path, mode):
    from toolaware_core.perception.config import PerceptionConfigError

    cfg = PerceptionTrainConfig.smoke(num_envs=4, max_iters=1, **{mode: True})
    with pytest.raises(PerceptionConfigError, match=mode):
        train_perception(tiny_workcell, tmp_path, cfg, device="cpu", world_factory=_factory(tiny_world))


def test_near_pos_weight_without_self_distances_is_refused(tiny_workcell, tiny_world, tmp_path):
    from toolaware_core.perception.config import PerceptionConfig, PerceptionConfigError

    cfg = PerceptionTrainConfig.smoke(num_envs=4, max_iters=1, occ_near_pos_weight=2.0)
    with pytest.raises(PerceptionConfigError, match="occ_near_pos_weight.*self_distance"):
        train_perception(
            tiny_workcell,
            tmp_path,
            cfg,
            PerceptionConfig(self_distance=False),
            device="cpu",
            world_factory=_factory(tiny_world),
        )
    assert not (tmp_path / "checkpoint.pt").exists()


def test_last_seen_reference_iou_matches_a_brute_force_replay(tiny_workcell):
    """iou_occluded_seen_last_seen: replay the same world (same seed, same nominal controller) and keep,
    per env and cell, the label of the last frame that saw it; IoU with the current label over the
    cells seen before in the episode but not now."""
    from toolaware_core.perception.evaluate import evaluate_model

    def make(wc, n, dev, seed):  # noqa: ANN001, ANN202
        return BatchedWorld(wc, n, dev, seed=seed, config=WorldConfig(target_pool=16))

    torch.manual_seed(6)
    model = PerceptionModel.from_workcell(tiny_workcell)
    T = 12
    got = evaluate_model(model, tiny_workcell, 3, T, seed=77, world_factory=make, measure_speed=False)
    w = make(tiny_workcell, 3, "cpu", 77)
    w.reset()
    labels = [w.labels]
    dones = []
    for _ in range(T):
        out = w.step(w.nominal_action())
        labels.append(out.labels)
        dones.append(out.dones)
    inter = union = 0
    for n in range(3):
        seen: dict[int, bool] = {}  # cell -> its label when last seen (this episode)
        for t in range(T):
            y = labels[t].occupancy[n].reshape(-1).tolist()
            vis = labels[t].visible[n].reshape(-1).tolist()
            for j, (yj, vj) in enumerate(zip(y, vis)):
                if not vj and j in seen:
                    inter += int(seen[j] and yj)
                    union += int(seen[j] or yj)
            for j, vj in enumerate(vis):
                if vj:
                    seen[j] = bool(y[j])
            if bool(dones[t][n]):
                seen = {}
    assert union > 0
    assert got.metrics["iou_occluded_seen_last_seen"] == pytest.approx(inter / union)


def test_critic_only_losses_from_stored_critic_inputs_equal_the_full_forward(tiny_workcell, tiny_world):
    """Critic-only training reads the critic-head inputs the rollout kept instead of running the frozen
    encoder again: the same losses (a model with motion features, a target critic apart from it)."""
    import copy

    from toolaware_core.perception.config import PerceptionConfig

    torch.manual_seed(3)
    model = PerceptionModel.from_workcell(
        tiny_workcell, PerceptionConfig(critic_motion=True, motion_lag_ticks=2)
    )
    with torch.no_grad():
        for p in model.critic.parameters():
            p.add_(torch.randn_like(p) * 0.3)
    target = copy.deepcopy(model)
    with torch.no_grad():
        for p in target.critic.parameters():
            p.add_(torch.randn_like(p) * 0.3)
    batch = NominalRollouts(tiny_world).collect(model, 4, critic_inputs=True)
    assert batch.critic_input is not None and batch.critic_input.shape[:2] == (5, 4)
    cfg = PerceptionTrainConfig.smoke(critic_only=True)
    idx = torch.arange(4 * 4)
    fast = losses(model, target, batch, idx, cfg, 1.0)
    slow = losses(model, target, dataclasses.replace(batch, critic_input=None), idx, cfg, 1.0)
    for key in ("loss_body", "loss_tool", "v_body_mean", "v_tool_mean"):
        # the full forward reads the memory as stored (float16); the rollout had it in float32
        torch.testing.assert_close(fast[key], slow[key], atol=2e-3, rtol=0)
    torch.testing.assert_close(fast["loss"], cfg.critic_weight * (fast["loss_body"] + fast["loss_tool"]))
    assert "loss_occ" not in fast and "iou_visible_batch" not in fast  # nothing trains the decoder


def test_rollouts_keep_the_target_velocity_for_a_path_that_moves_the_target(tiny_workcell):
    """A model with ``path_target_motion`` in a world of sweeping targets: the rollout keeps each tick's
    ``WorldObs.target_velocity``, and the full forward of the losses hands it to the path (the stored
    critic inputs give the same losses)."""
    import copy

    torch.manual_seed(4)
    cfg_m = PerceptionConfig(critic_path=True, path_target_motion=True, path_steps=2)
    model = PerceptionModel.from_workcell(tiny_workcell, cfg_m)
    with torch.no_grad():
        for p in model.critic.parameters():
            p.add_(torch.randn_like(p) * 0.3)
    target = copy.deepcopy(model)
    world = BatchedWorld(
        tiny_workcell, 4, "cpu", seed=6, config=WorldConfig(target_pool=16, sweep_fraction=1.0)
    )
    rollouts = NominalRollouts(world)
    first = rollouts.obs.target_velocity.clone()
    batch = rollouts.collect(model, 4, critic_inputs=True)
    assert batch.target_velocity is not None and batch.target_velocity.shape == (5, 4, 3)
    torch.testing.assert_close(batch.target_velocity[0], first)
    torch.testing.assert_close(batch.target_velocity[4], rollouts.obs.target_velocity)
    assert float(batch.target_velocity[1:].norm(dim=-1).min()) > 0.05  # every target sweeps
    cfg = PerceptionTrainConfig.smoke(critic_only=True)
    idx = torch.arange(4 * 4)
    fast = losses(model, target, batch, idx, cfg, 1.0)
    slow = losses(model, target, dataclasses.replace(batch, critic_input=None), idx, cfg, 1.0)
    torch.testing.assert_close(fast["loss_body"], slow["loss_body"], atol=2e-3, rtol=0)
    torch.testing.assert_close(fast["loss_tool"], slow["loss_tool"], atol=2e-3, rtol=0)
    seen = []  # the path's velocity input in the full forward (the model's and the target network's)
    for m in (model, target):
        forward = m.nominal_path.forward
        m.nominal_path.forward = lambda pr, sd, tv=None, f=forward: (seen.append(tv), f(pr, sd, tv))[1]
    losses(model, target, dataclasses.replace(batch, critic_input=None), idx, cfg, 1.0)
    t, n = idx // 4, idx % 4
    assert len(seen) == 2
    torch.testing.assert_close(seen[0], batch.target_velocity[t, n])
    torch.testing.assert_close(seen[1], batch.target_velocity[t + 1, n])
    plain = NominalRollouts(world).collect(PerceptionModel.from_workcell(tiny_workcell), 2)
    assert plain.target_velocity is None  # other models keep none


def test_rollouts_stagger_the_first_episodes(tiny_workcell):
    """PerceptionTrainConfig.stagger_episodes: the first episodes get random lengths from the rollouts'
    generator and end there as time-outs; without it every env keeps the full limit."""
    torch.manual_seed(0)
    model = PerceptionModel.from_workcell(tiny_workcell, PerceptionConfig(memory_hold=False))
    world = BatchedWorld(tiny_workcell, 16, "cpu", seed=5, config=WorldConfig(target_pool=16))
    rollouts = NominalRollouts(world, seed=3, stagger=True)
    lim = world.time_limit.clone()
    want = torch.randint(1, world.episode_steps + 1, (16,), generator=torch.Generator().manual_seed(3))
    assert torch.equal(lim, want) and lim.unique().numel() > 1
    k = int(lim.min())
    batch = rollouts.collect(model, k)
    assert bool(batch.done[:, lim == k].any(0).all())  # ended by tick k (a collision may come first)
    # a cut episode is a time-out and the next one runs the full limit
    assert int(world.time_limit[lim == k][0]) == world.episode_steps
    plain = BatchedWorld(tiny_workcell, 4, "cpu", seed=5, config=WorldConfig(target_pool=16))
    NominalRollouts(plain, seed=3)
    assert bool((plain.time_limit == plain.episode_steps).all())
    assert PerceptionTrainConfig().stagger_episodes


def _visibility_bundle(tiny_workcell, tmp_path):
    torch.manual_seed(4)
    src = ModelBundle(
        workcell_hash=ModelBundle.untrained(tiny_workcell).workcell_hash,
        perception=PerceptionModel.from_workcell(tiny_workcell, PerceptionConfig(visibility_input=True)),
        workcell_name=tiny_workcell.name,
    )
    return src, src.save(tmp_path / "src_vis.pt")


def test_init_from_keeps_the_sources_architecture(tiny_workcell, tiny_world, tmp_path):
    """Without a model config, a run started from a bundle builds the bundle's architecture (here its
    "seen" input), so a critic-only run trains on the source's own occupancy head, not a random one."""
    src, path = _visibility_bundle(tiny_workcell, tmp_path)
    cfg = PerceptionTrainConfig.smoke(
        num_envs=4, rollout_steps=3, updates_per_iter=2, max_updates_per_iter=2, minibatch=8, max_iters=1,
        critic_only=True,
    )  # fmt: skip
    train_perception(tiny_workcell, tmp_path / "run", cfg, device="cpu", world_factory=_factory(tiny_world),
                     progress=False, evaluate_at_end=False, init_from=path)  # fmt: skip
    b = ModelBundle.load(tmp_path / "run" / "bundle.pt", tiny_workcell)
    assert b.perception.config.visibility_input
    torch.testing.assert_close(b.perception.cell1.weight, src.perception.cell1.weight, rtol=0, atol=0)


def test_frozen_weights_that_do_not_fit_are_refused(tiny_workcell, tiny_world, tmp_path):
    """A critic-only run whose model lacks the source's "seen" input cannot copy the frozen occupancy
    head: an error names it, before any training."""
    from toolaware_core.perception.train import unfilled_weights

    src, path = _visibility_bundle(tiny_workcell, tmp_path)
    plain = PerceptionModel.from_workcell(tiny_workcell, PerceptionConfig(visibility_input=False))
    assert unfilled_weights(plain, src.perception) == ["cell1.weight"]
    assert unfilled_weights(src.perception, plain) == []  # more inputs: the new column starts at zero
    cfg = PerceptionTrainConfig.smoke(num_envs=4, max_iters=1, critic_only=True)
    with pytest.raises(PerceptionConfigError, match="init_from.*cell1.weight"):
        train_perception(tiny_workcell, tmp_path / "run", cfg, PerceptionConfig(visibility_input=False),
                         device="cpu", world_factory=_factory(tiny_world), init_from=path)  # fmt: skip
    assert not (tmp_path / "run" / "bundle.pt").exists()


def test_cli_architecture_flags_apply_on_top_of_the_init_bundle(tiny_workcell, tmp_path):
    import argparse

    from app.commands import train_perception as cmd

    _, path = _visibility_bundle(tiny_workcell, tmp_path)
    p = argparse.ArgumentParser()
    cmd.add_arguments(p)
    args = p.parse_args(["--init-from", str(path), "--critic-motion", "--critic-only"])
    cfg = cmd._model_config(args, tiny_workcell)
    assert cfg is not None and cfg.critic_motion and cfg.visibility_input
    assert cmd._model_config(p.parse_args(["--init-from", str(path)]), tiny_workcell) is None
    off = cmd._model_config(p.parse_args(["--init-from", str(path), "--no-visibility-input"]), tiny_workcell)
    assert off is not None and not off.visibility_input
