"""``toolaware bundle compose --policy A --perception B --out C``."""

from __future__ import annotations

import argparse

COMMAND = ("bundle", "compose")
HELP = (
    "write a bundle with the policy of one bundle and the perception (decoder, critics) of another "
    "trained from it with --heads-only or --critic-only (same encoder, so the policy reads the same latent)"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workcell", default=None, help="workcell YAML (default: the default workcell)")
    p.add_argument("--policy", required=True, help="bundle whose policy section is kept")
    p.add_argument("--perception", required=True, help="bundle whose perception (and its metrics) is taken")
    p.add_argument("--out", required=True, help="bundle file to write (refused if it exists, unless --force)")
    p.add_argument("--force", action="store_true", help="overwrite --out")


def run(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

    from toolaware_core.errors import ToolawareError
    from toolaware_core.perception.bundle import ModelBundle
    from toolaware_core.workcell import load_workcell
    from toolaware_core.workcell.summary import DEFAULT_WORKCELL_PATH

    wc = load_workcell(args.workcell or DEFAULT_WORKCELL_PATH)
    out = Path(args.out)
    if out.exists() and not args.force:
        raise ToolawareError(f"--out: {out} exists; allowed: a new path, or --force to overwrite it")
    policy = ModelBundle.load(Path(args.policy), wc)
    if policy.policy is None:
        raise ToolawareError(f"--policy: {args.policy} has no trained policy; allowed: a bundle with one")
    composed = policy.with_perception_of(ModelBundle.load(Path(args.perception), wc))
    composed = dataclasses.replace(
        composed,
        command=f"toolaware bundle compose --policy {args.policy} --perception {args.perception} --out {args.out}"
        f" (the policy's bundle: {policy.command}; the perception's: {composed.extra.get('perception_from', '')})",
    )
    composed.save(out)
    print(f"bundle {out}: policy of {args.policy}, perception of {args.perception}")
    return 0
