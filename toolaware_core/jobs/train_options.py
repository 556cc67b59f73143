"""The options of ``toolaware train`` (no torch import: building the CLI parser stays cheap)."""

from __future__ import annotations

import argparse

__all__ = ["add_pipeline_arguments"]


def add_pipeline_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``toolaware train`` (shared with the module entry point)."""
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    p.add_argument("--workcell", default=str(DEFAULT_WORKCELL_PATH), help="workcell YAML file")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"), help="training device")
    p.add_argument(
        "--budget-minutes", type=float, default=None, help="wall-clock budget [min] (default 20; smoke 7.5)"
    )
    p.add_argument("--smoke", action="store_true", help="small CPU configuration (finishes in minutes)")
    p.add_argument(
        "--episodes", type=int, default=1000, help="evaluation episodes per mode (smoke: at most 16)"
    )
    p.add_argument(
        "--run-dir", default=None, help="run directory (default runs/<time>-<workcell>; resumes if it exists)"
    )
    p.add_argument("--runs-dir", default="runs", help="parent of new run directories")
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--policy-envs", type=int, default=None, help="override the policy's number of envs")
    p.add_argument(
        "--perception-bundle", default=None, help="reuse this bundle's trained perception (skip phase 1)"
    )
    p.add_argument("--out", default=None, help="also write the final bundle here (e.g. models/<workcell>.pt)")
    p.add_argument(
        "--max-iterations", type=int, default=None, help="bound on P3O iterations (default: the budget)"
    )
    p.add_argument(
        "--eval-minutes", type=float, default=None, help="time reserved for evaluation [min] (1.5; smoke 2.5)"
    )
