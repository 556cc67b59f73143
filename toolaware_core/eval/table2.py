"""Table II of the paper (scene representations for RL) from the shipped bundle, batched world.

The protocol is the policy part's (:mod:`toolaware_core.policy.evaluate`: both modes, free-space
targets, 10 s episodes); this module runs it on the workcell's bundle and lays the result out as
the paper's rows. Representations that need their own trained policy (end-to-end, autoencoder,
mapping + autoencoder) are listed with ``trained: false`` unless a bundle for them is given.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from toolaware_core.workcell.schema import Workcell

PAPER_TABLE2: dict[str, dict[str, float]] = {
    "end_to_end": {"protective_success": 10.0, "protective_collision": 2.51, "protective_tool": 5.03,
                   "engage_success": 11.0, "engage_collision": 6.48},
    "autoencoder": {"protective_success": 47.7, "protective_collision": 0.86, "protective_tool": 1.27,
                    "engage_success": 59.3, "engage_collision": 1.68},
    "mapping_ae": {"protective_success": 54.1, "protective_collision": 1.06, "protective_tool": 2.26,
                   "engage_success": 72.8, "engage_collision": 2.44},
    "ours": {"protective_success": 67.3, "protective_collision": 0.42, "protective_tool": 1.31,
             "engage_success": 82.5, "engage_collision": 0.82},
}  # fmt: skip
"""The paper's Table II [%]."""


def _row(per_mode: dict[str, Any]) -> dict[str, float]:
    p, e = per_mode.get("protective", {}), per_mode.get("engage", {})
    return {
        "protective_success": p.get("success"),
        "protective_collision": p.get("collision"),
        "protective_tool": p.get("tool_violation"),
        "engage_success": e.get("success"),
        "engage_collision": e.get("collision"),
    }


def run_table2(
    workcell: Workcell,
    bundle_path: Path,
    episodes: int,
    device: str = "cpu",
    max_envs: int = 4096,
    teacher: bool = False,
) -> dict[str, Any]:
    """Rows keyed like PAPER_TABLE2 (plus ``rl_only``, ``ik_only``, and with ``teacher`` the privileged
    teacher of policy training: a ground-truth reference, marked ``privileged``, not a method);
    ``available: false`` without a bundle."""
    if not bundle_path.is_file():
        return {
            "available": False,
            "reason": f"no bundle {str(bundle_path)!r}: train one with 'toolaware train' first",
            "paper": PAPER_TABLE2,
        }
    from toolaware_core.jobs.train_pipeline import evaluate_bundle
    from toolaware_core.perception.bundle import ModelBundle

    bundle = ModelBundle.load(bundle_path, workcell, device)
    from toolaware_core.policy.evaluate import CONTROLLERS

    ctrls = CONTROLLERS + (("teacher",) if teacher else ())
    res = evaluate_bundle(workcell, bundle, episodes, device, max_envs=max_envs, controllers=ctrls)
    rows: dict[str, Any] = {"ours": {**_row(res), "trained": True}}
    for k in ("rl_only", "ik_only"):
        if k in res:
            rows[k] = {**_row(res[k]), "trained": True}
    if "teacher" in res:
        rows["teacher"] = {**_row(res["teacher"]), "trained": True, "privileged": True}
    for k in ("end_to_end", "autoencoder", "mapping_ae"):
        rows[k] = {"trained": False, "reason": "needs its own P3O policy; not trained in this run"}
    return {
        "available": True,
        "episodes": episodes,
        "bundle": str(bundle_path),
        "rows": rows,
        "paper": PAPER_TABLE2,
    }
