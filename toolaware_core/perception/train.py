"""Joint training of the occupancy encoder-decoder and the two safety critics (paper, Training).

One iteration:
    1. collect ``rollout_steps`` ticks of ``num_envs`` nominal-controller environments, the model's own
       prediction fed back as memory (:class:`~toolaware_core.perception.data.NominalRollouts`);
    2. ``updates_per_iter`` Adam steps on random minibatches of that rollout, each minimizing
           L = BCE_w(occ_logits, occupancy label)                               (weighted, see critic.py)
             + critic_weight * [BCE(logit V_body, y_body) + BCE(logit V_tool, y_tool)]
       with the fitted-value-iteration targets y of :func:`~toolaware_core.perception.critic.fvi_targets`
       evaluated with a Polyak-averaged target network on the next tick's observation.

Checkpoints (``checkpoint.pt``: weights, target network, optimizer, counters, elapsed time) are written
every ``checkpoint_every_s`` and at the end; ``resume=True`` continues from one, so a long run can be
split into bounded commands. At the end the model is evaluated on held-out seeds and written as a
:class:`~toolaware_core.perception.bundle.ModelBundle` (``bundle.pt``) with its metrics.
Logs: a tqdm bar on stderr, TensorBoard scalars under ``tb/``, job-protocol ``PROGRESS`` lines.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

from toolaware_core.errors import BundleError
from toolaware_core.perception.bundle import ModelBundle
from toolaware_core.perception.config import PerceptionConfig, PerceptionConfigError, PerceptionTrainConfig
from toolaware_core.perception.critic import (
    fvi_targets,
    occupancy_pos_weight,
    polyak_update,
    weighted_bce_with_logits,
)
from toolaware_core.perception.data import BODY, TOOL, NominalRollouts, RolloutBatch
from toolaware_core.perception.model import PerceptionModel
from toolaware_core.workcell import Workcell, workcell_hash
from toolaware_core.world.world import occupancy_radius

CHECKPOINT_NAME = "checkpoint.pt"
BUNDLE_NAME = "bundle.pt"

WorldFactory = Callable[[Workcell, int, str, int], Any]
"""(workcell, num_envs, device, seed) -> BatchedWorld."""


HEAD_PREFIXES = ("dec.", "cell1.", "cell2.", "critic.")
"""Parameters that ``heads_only`` trains: the occupancy decoder and the critic (the latent's encoder stays)."""


def default_world_factory(
    wc: Workcell, num_envs: int, device: str, seed: int, near_points: bool = False
) -> Any:
    """The batched world with random scenes (held-out evaluation); ``near_points``: it also keeps the
    obstacle returns next to the robot (``WorldConfig.near_points``, for a model that reads them)."""
    from toolaware_core.perception.near_points import NearPointsConfig
    from toolaware_core.world import BatchedWorld, WorldConfig

    cfg = WorldConfig(near_points=NearPointsConfig() if near_points else None)
    return BatchedWorld(wc, num_envs=num_envs, device=device, seed=seed, config=cfg)


def training_world_factory(
    wc: Workcell, num_envs: int, device: str, seed: int, near_points: bool = False
) -> Any:
    """The batched world perception trains in: random scenes plus static obstacles across the EE
    path (:func:`toolaware_core.world.training_world_config`); ``near_points`` as
    :func:`default_world_factory`."""
    from toolaware_core.perception.near_points import NearPointsConfig
    from toolaware_core.world import BatchedWorld, training_world_config

    cfg = training_world_config(near_points=NearPointsConfig() if near_points else None)
    return BatchedWorld(wc, num_envs=num_envs, device=device, seed=seed, config=cfg)


def world_factory_for(model: Any, factory: Any) -> Any:
    """``factory`` as given, or for a default factory and a model that reads the near points
    (``PerceptionModel.near``) the same factory with the near points on."""
    import functools

    from toolaware_core.perception.near_points import reads_near_points

    if reads_near_points(model) and factory in (default_world_factory, training_world_factory):
        return functools.partial(factory, near_points=True)
    return factory


def resolve_device(device: str) -> str:
    """``auto`` -> ``cuda`` when available, else ``cpu``."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return device


@dataclass
class TrainState:
    """Counters kept in the checkpoint."""

    iteration: int = 0
    """Iterations done (over all resumed runs)."""
    samples: int = 0
    """Ticks x envs trained on."""
    elapsed_s: float = 0.0
    """Training wall-clock time over all runs [s]."""
    runs: int = 0
    """Number of (resumed) runs so far."""
    warm_start: str = ""
    """Bundle whose weights started the run ("" = fresh weights)."""
    warm_start_keys: int = 0
    """Tensors copied from that bundle."""


def losses(
    model: PerceptionModel,
    target: PerceptionModel,
    batch: RolloutBatch,
    idx: torch.Tensor,
    cfg: PerceptionTrainConfig,
    pos_weight: float,
    self_near_m: float = 0.0,
) -> dict[str, torch.Tensor]:
    """The three loss terms on flat sample indices ``idx`` (into T x N) of ``batch``.

    ``self_near_m``: cells closer than this to the body or tool box get ``cfg.occ_self_weight``
    (half the cell diagonal, :func:`~toolaware_core.world.world.occupancy_radius`; 0 = none); cells
    seen earlier in the episode but not now get ``cfg.occ_occluded_weight`` (the weights multiply), and
    their occupied ones the class weight ``cfg.occ_occluded_pos_weight`` instead of ``pos_weight``; the
    occupied cells within ``cfg.occ_near_m`` of the body or tool box take at least
    ``cfg.occ_near_pos_weight``."""
    N = batch.num_envs
    t, n = idx // N, idx % N
    if cfg.critic_only and batch.critic_input is not None:
        return _critic_losses(model, target, batch, t, n, cfg)
    vox = batch.voxels[t, n].float()
    mem = batch.memory[t, n].float()
    pro = batch.proprio[t, n]
    out = model(
        vox, mem, pro, batch.lagged_at(t, n), batch.target_velocity_at(t, n), batch.near_points_at(t, n)
    )
    lab_occ = batch.occupancy[t, n]
    cell_weight = None
    self_near = cfg.occ_self_weight != 1.0 and self_near_m > 0
    d_self = None  # each cell's distance to the body or tool box, once for both weights below
    if model.self_distance is not None and (self_near or cfg.occ_near_pos_weight is not None):
        with torch.no_grad():
            d_self = model.self_distance(pro).reshape(lab_occ.shape)
    if self_near and d_self is not None:
        # cells the robot's / tool's own points can fall into (within half a cell diagonal of them):
        # there robot and obstacle points mix, and the decoder must keep the one and clear the other
        cell_weight = 1.0 + (cfg.occ_self_weight - 1.0) * (d_self < self_near_m).float()
    if cfg.occ_occluded_weight != 1.0:
        occl = 1.0 + (cfg.occ_occluded_weight - 1.0) * batch.occluded_seen[t, n].float()
        cell_weight = occl if cell_weight is None else cell_weight * occl
    pw: float | torch.Tensor = pos_weight
    if cfg.occ_occluded_pos_weight is not None:
        pw = torch.where(batch.occluded_seen[t, n], cfg.occ_occluded_pos_weight, pos_weight)
    if cfg.occ_near_pos_weight is not None and d_self is not None:  # no self distances: refused at the start
        floor = torch.as_tensor(pw, device=lab_occ.device).clamp_min(cfg.occ_near_pos_weight)
        pw = torch.where(d_self < cfg.occ_near_m, floor, pw)
    l_occ = weighted_bce_with_logits(out.occ_logits, lab_occ, pw, cell_weight=cell_weight)
    with torch.no_grad():
        nxt = target(
            batch.voxels[t + 1, n].float(),
            batch.memory[t + 1, n].float(),
            batch.proprio[t + 1, n],
            batch.lagged_at(t + 1, n),
            batch.target_velocity_at(t + 1, n),
            batch.near_points_at(t + 1, n),
        )
    l_body, l_tool = _critic_bce(out.v_body_logit, out.v_tool_logit, nxt.v_body, nxt.v_tool, batch, t, n, cfg)
    with torch.no_grad():
        pred = out.occ_logits > 0
        lab = batch.occupancy[t, n]
        vis = batch.visible[t, n]
        inter = (pred & lab & vis).sum().float()
        union = ((pred | lab) & vis).sum().float().clamp_min(1.0)
    return {
        "loss": l_occ + cfg.critic_weight * (l_body + l_tool),
        "loss_occ": l_occ,
        "loss_body": l_body,
        "loss_tool": l_tool,
        "iou_visible_batch": inter / union,
        "v_body_mean": out.v_body.mean(),
        "v_tool_mean": out.v_tool.mean(),
    }


def _critic_losses(
    model: PerceptionModel,
    target: PerceptionModel,
    batch: RolloutBatch,
    t: torch.Tensor,
    n: torch.Tensor,
    cfg: PerceptionTrainConfig,
) -> dict[str, torch.Tensor]:
    """:func:`losses` of critic-only training from the stored critic-head inputs: the encoder, decoder
    and features do not change, so the critic and its target read what the rollout computed (the same
    terms as the full forward, without it). The occupancy terms are left out (nothing trains them)."""
    assert batch.critic_input is not None
    v = model.critic(batch.critic_input[t, n])
    with torch.no_grad():
        nv = torch.sigmoid(target.critic(batch.critic_input[t + 1, n]))
    l_body, l_tool = _critic_bce(v[:, 0], v[:, 1], nv[:, 0], nv[:, 1], batch, t, n, cfg)
    return {
        "loss": cfg.critic_weight * (l_body + l_tool),
        "loss_body": l_body,
        "loss_tool": l_tool,
        "v_body_mean": torch.sigmoid(v[:, 0]).mean(),
        "v_tool_mean": torch.sigmoid(v[:, 1]).mean(),
    }


def _critic_bce(
    vb_logit: torch.Tensor,
    vt_logit: torch.Tensor,
    next_vb: torch.Tensor,
    next_vt: torch.Tensor,
    batch: RolloutBatch,
    t: torch.Tensor,
    n: torch.Tensor,
    cfg: PerceptionTrainConfig,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Body and tool BCE of the critic logits against the fitted-value-iteration targets built from the
    target network's next values (no gradient through them)."""
    k, c, d = batch.state_cost[t, n], batch.step_cost[t, n], batch.done[t, n]
    y_body = fvi_targets(k[:, BODY], c[:, BODY], d, next_vb.detach(), cfg.gamma)
    y_tool = fvi_targets(k[:, TOOL], c[:, TOOL], d, next_vt.detach(), cfg.gamma)
    return (
        F.binary_cross_entropy_with_logits(vb_logit, y_body),
        F.binary_cross_entropy_with_logits(vt_logit, y_tool),
    )


def _grew_inputs(d: torch.Tensor, v: torch.Tensor) -> bool:
    """Whether weight ``d`` is ``v`` with more inputs (dim 1), the rest of its shape the same."""
    return (
        d.dim() >= 2
        and d.dim() == v.dim()
        and d.shape[0] == v.shape[0]
        and d.shape[2:] == v.shape[2:]
        and d.shape[1] > v.shape[1]
    )


@torch.no_grad()
def warm_start(model: PerceptionModel, source: PerceptionModel) -> int:
    """Copy ``source``'s weights into ``model`` where they fit; returns how many tensors were copied.

    Tensors of the same name and shape are copied (normalizers included). A weight that grew along its
    input dimension (dim 1: the critic's first layer when ``critic_proximity`` or ``critic_motion`` add
    inputs after the latent, the per-cell head's first layer when ``visibility_input`` adds its "seen"
    channel) gets the source's columns first and zeros for the new inputs, so the warm-started model
    computes what the source did until training uses the new inputs.
    """
    dst = model.state_dict()
    n = 0
    for k, v in source.state_dict().items():
        if k not in dst:
            continue
        d = dst[k]
        if d.shape == v.shape:
            d.copy_(v)
            n += 1
        elif _grew_inputs(d, v):
            d.zero_()
            d[:, : v.shape[1]].copy_(v)
            n += 1
    return n


def unfilled_weights(model: PerceptionModel, source: PerceptionModel) -> list[str]:
    """The names of ``model``'s tensors that :func:`warm_start` cannot fill from ``source``: absent there,
    or of a shape it does not extend (fewer inputs than the source's, another output size)."""
    src = source.state_dict()
    out = []
    for k, d in model.state_dict().items():
        v = src.get(k)
        if v is None or not (d.shape == v.shape or _grew_inputs(d, v)):
            out.append(k)
    return out


def _require_frozen_weights(model: PerceptionModel, source: PerceptionModel, name: str) -> None:
    """A critic-only or heads-only run trains on top of frozen weights: every one must come from the
    source, or the run would train a head on an untrained (random) encoder or occupancy head."""
    frozen = {k for k, p in model.named_parameters() if not p.requires_grad}
    missing = [k for k in unfilled_weights(model, source) if k in frozen]
    if missing:
        raise PerceptionConfigError(
            "init_from",
            name,
            f"a bundle whose frozen weights fit the model being trained; {', '.join(missing)} do not (the "
            "model's inputs differ from the bundle's: drop the architecture flag that removes one)",
        )


def _save_checkpoint(
    path: Path, model: PerceptionModel, target: PerceptionModel, opt: Any, **rest: Any
) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(
        {"model": model.state_dict(), "target": target.state_dict(), "optim": opt.state_dict(), **rest}, tmp
    )
    tmp.replace(path)


def train_perception(
    workcell: Workcell,
    out_dir: str | Path,
    config: PerceptionTrainConfig | None = None,
    model_config: PerceptionConfig | None = None,
    device: str = "auto",
    resume: bool = False,
    command: str = "",
    world_factory: WorldFactory | None = None,
    evaluate_at_end: bool = True,
    progress: bool = True,
    init_from: str | Path | None = None,
) -> dict[str, Any]:
    """Train (or resume training) for ``workcell``; write checkpoint.pt and bundle.pt into ``out_dir``.

    ``init_from``: a bundle of the same workcell whose perception weights start a new run (see
    :func:`warm_start`); ignored when resuming from a checkpoint. ``model_config``: the architecture
    (None: ``init_from``'s, else the defaults; a resumed checkpoint keeps its own).

    Returns a summary dict (iterations, samples, elapsed_s, losses, metrics, paths).
    """
    from tqdm import tqdm

    from toolaware_core.jobs.progress import emit_artifact, emit_progress

    cfg = config if config is not None else PerceptionTrainConfig()
    dev = resolve_device(device)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / CHECKPOINT_NAME
    make_world = world_factory or training_world_factory
    if dev == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
        torch.backends.cudnn.benchmark = True

    frozen_latent = cfg.critic_only or cfg.heads_only
    if frozen_latent and init_from is None and not (resume and ckpt_path.is_file()):
        field = "critic_only" if cfg.critic_only else "heads_only"
        raise PerceptionConfigError(
            field,
            True,
            "with init_from (a trained bundle) or resume (a checkpoint): the frozen "
            "encoder must be a trained one",
        )
    state = TrainState()
    ck: dict[str, Any] | None = None
    keep_policy: dict[str, Any] | None = None
    if resume and ckpt_path.is_file():
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        if ck.get("workcell_hash") != workcell_hash(workcell):
            raise BundleError(
                f"{ckpt_path}: checkpoint was made for workcell hash {ck.get('workcell_hash')}, "
                f"not {workcell_hash(workcell)} ({workcell.name!r}); use another --out or drop --resume"
            )
        model_config = PerceptionConfig.from_dict(ck["model_config"])
        saved_cfg = PerceptionTrainConfig.from_dict(ck["train_config"])
        # the run's schedule-independent settings may change between chunks; the seed stays
        cfg = dataclasses.replace(cfg, seed=saved_cfg.seed)
        state = TrainState(**ck["state"])
    src_bundle: ModelBundle | None = None
    if ck is None and init_from is not None:
        src_bundle = ModelBundle.load(init_from, workcell)
        if model_config is None:  # the source's architecture (its inputs, its memory rule)
            model_config = src_bundle.perception.config
    torch.manual_seed(cfg.seed + 7919 * state.runs)
    model = PerceptionModel.from_workcell(workcell, model_config).to(dev)
    if cfg.occ_near_pos_weight is not None and model.self_distance is None:
        raise PerceptionConfigError(
            "occ_near_pos_weight",
            cfg.occ_near_pos_weight,
            "none for a model without the distances to its own body (PerceptionConfig.self_distance)",
        )
    world = world_factory_for(model, make_world)(workcell, cfg.num_envs, dev, cfg.seed + 1009 * state.runs)
    rollouts = NominalRollouts(
        world, cfg.memory_dropout, seed=cfg.seed + state.runs, stagger=cfg.stagger_episodes
    )
    target = copy.deepcopy(model)
    if frozen_latent:
        heads = ("critic.",) if cfg.critic_only else HEAD_PREFIXES
        for name, prm in model.named_parameters():
            prm.requires_grad_(name.startswith(heads))
    trainable = [prm for prm in model.parameters() if prm.requires_grad]
    opt = torch.optim.Adam(trainable, lr=cfg.lr, weight_decay=cfg.weight_decay)
    if ck is not None:
        model.load_state_dict(ck["model"])
        target.load_state_dict(ck["target"])
        opt.load_state_dict(ck["optim"])
        if frozen_latent:  # a frozen-latent run carries its source's policy across chunks
            keep_policy = ck.get("policy")
    elif src_bundle is not None:
        src = src_bundle.perception
        if frozen_latent:  # the latent stays: the source's policy stays valid and is carried over
            keep_policy = src_bundle.policy
        state.warm_start = str(init_from)
        state.warm_start_keys = warm_start(model, src)
        if frozen_latent:
            _require_frozen_weights(model, src, str(init_from))
        target.load_state_dict(model.state_dict())
    else:
        batch0 = rollouts.collect(model, max(2, cfg.rollout_steps // 2))
        p = batch0.proprio.reshape(-1, batch0.proprio.shape[-1])
        model.set_proprio_normalizer(p.mean(0), p.std(0))
        target.load_state_dict(model.state_dict())
    for prm in target.parameters():
        prm.requires_grad_(False)
    target.eval()
    model.train()

    writer = None
    try:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out / "tb"))
    except Exception:  # noqa: BLE001 - TensorBoard is optional
        writer = None

    self_near = occupancy_radius(workcell.workspace.resolution)
    budget_s = cfg.budget_minutes * 60.0
    t0 = time.monotonic()
    last_ck = t0
    state.runs += 1
    extra = {
        "workcell_hash": workcell_hash(workcell),
        "model_config": model.config.to_dict(),
        "train_config": cfg.to_dict(),
    }
    if keep_policy is not None:
        extra["policy"] = keep_policy
    bar = tqdm(
        total=int(budget_s), unit="s", desc="perception", file=sys.stderr, disable=not progress, leave=False
    )
    logs: dict[str, float] = {}
    it_run = 0
    gen = torch.Generator(device="cpu").manual_seed(cfg.seed + 31 * state.runs)
    while it_run < cfg.max_iters and time.monotonic() - t0 < budget_s:
        tc = time.monotonic()
        batch = rollouts.collect(model, cfg.rollout_steps, critic_inputs=cfg.critic_only)
        t_collect = time.monotonic() - tc
        pw = occupancy_pos_weight(batch.occupancy, cfg.occ_pos_weight_max)
        total = batch.num_ticks * batch.num_envs
        mb = min(cfg.minibatch, total)
        acc: dict[str, float] = {}
        tu = time.monotonic()
        n_up = 0
        while n_up < cfg.updates_per_iter or (
            n_up < cfg.max_updates_per_iter and time.monotonic() - tu < cfg.update_time_ratio * t_collect
        ):
            idx = torch.randint(0, total, (mb,), generator=gen).to(dev)
            terms = losses(model, target, batch, idx, cfg, pw, self_near)
            opt.zero_grad(set_to_none=True)
            terms["loss"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            polyak_update(target, model, cfg.target_tau)
            for key, v in terms.items():
                acc[key] = acc.get(key, 0.0) + float(v.detach())
            n_up += 1
        acc = {key: v / n_up for key, v in acc.items()}
        acc["updates"] = float(n_up)
        acc["collect_s"] = t_collect
        acc["update_s"] = time.monotonic() - tu
        state.iteration += 1
        it_run += 1
        state.samples += n_up * mb
        now = time.monotonic()
        bar.n = min(int(now - t0), int(budget_s))
        post = {"it": state.iteration, "loss": f"{acc['loss']:.3f}"}
        if "iou_visible_batch" in acc:  # not in critic-only training
            post["iou"] = f"{acc['iou_visible_batch']:.2f}"
        bar.set_postfix(post)
        acc["pos_weight"] = pw
        acc["cost_rate_body"] = float(batch.step_cost[..., BODY].mean())
        acc["cost_rate_tool"] = float(batch.step_cost[..., TOOL].mean())
        logs = acc
        if state.iteration % cfg.log_every == 0:
            if writer is not None:
                for key, val in acc.items():
                    writer.add_scalar(f"perception/{key}", val, state.iteration)
                writer.add_scalar("perception/samples", state.samples, state.iteration)
            frac = min(1.0, (now - t0) / budget_s)
            emit_progress(
                frac,
                eta_s=max(0.0, budget_s - (now - t0)),
                metrics={
                    k: acc[k]
                    for k in ("loss", "loss_occ", "loss_body", "loss_tool", "iou_visible_batch")
                    if k in acc
                },
                message="perception",
            )
        if now - last_ck >= cfg.checkpoint_every_s:
            st = dataclasses.replace(state, elapsed_s=state.elapsed_s + now - t0)
            _save_checkpoint(ckpt_path, model, target, opt, state=dataclasses.asdict(st), **extra)
            last_ck = now
    bar.close()
    run_s = time.monotonic() - t0
    state.elapsed_s += run_s
    _save_checkpoint(ckpt_path, model, target, opt, state=dataclasses.asdict(state), **extra)

    model.eval()
    metrics: dict[str, float] = {}
    if evaluate_at_end:
        from toolaware_core.perception.evaluate import evaluate_model

        res = evaluate_model(
            model,
            workcell,
            num_envs=cfg.eval_envs,
            steps=cfg.eval_steps,
            seed=cfg.seed + 100_003,
            device=dev,
            world_factory=world_factory_for(model, world_factory or default_world_factory),
            measure_speed=False,
        )
        metrics = res.metrics
    bundle = ModelBundle(
        workcell_hash=workcell_hash(workcell),
        perception=copy.deepcopy(model).cpu(),
        workcell_name=workcell.name,
        metrics=metrics,
        command=command,
        extra={
            "train_config": cfg.to_dict(),
            "iterations": state.iteration,
            "samples": state.samples,
            "train_elapsed_s": state.elapsed_s,
            "device": dev,
            "final_losses": logs,
        },
    )
    if keep_policy is not None:
        bundle = bundle.with_policy(keep_policy)
    bpath = bundle.save(out / BUNDLE_NAME)
    emit_artifact(bpath, kind="bundle")
    summary = {
        "iterations": state.iteration,
        "samples": state.samples,
        "elapsed_s": round(state.elapsed_s, 1),
        "run_s": round(run_s, 1),
        "runs": state.runs,
        "losses": {k: round(v, 5) for k, v in logs.items() if math.isfinite(v)},
        "metrics": metrics,
        "bundle": str(bpath),
        "checkpoint": str(ckpt_path),
        "device": dev,
    }
    (out / "train_summary.json").write_text(json.dumps(summary, indent=2))
    if writer is not None:
        writer.close()
    return summary
