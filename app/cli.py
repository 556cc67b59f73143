"""The ``toolaware`` command.

Each module in :mod:`app.commands` declares one command: ``COMMAND`` (its words, e.g.
``("bench", "kinematics")``), ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``.
Groups (``bench``, ``train``, ...) are made on demand; a module may also own a group word itself
(``COMMAND = ("train",)``) and then runs when no subcommand is given.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from types import ModuleType

import app.commands

GROUP_HELP = {
    "bench": "speed and accuracy benchmarks (print JSON)",
    "bundle": "compose model bundles",
    "eval": "evaluate trained models",
    "train": "train models for a workcell",
    "workcell": "validate and inspect workcell files",
    "jobs": "job-manager utilities",
    "world": "inspect the batched training world",
}


def _command_modules() -> list[ModuleType]:
    mods = []
    for info in pkgutil.iter_modules(app.commands.__path__):
        mod = importlib.import_module(f"app.commands.{info.name}")
        if hasattr(mod, "COMMAND"):
            mods.append(mod)
    return sorted(mods, key=lambda m: m.COMMAND)


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser (every subcommand has ``--help``)."""
    parser = argparse.ArgumentParser(
        prog="toolaware", description="Tool-aware collision avoidance for collaborative robot arms."
    )
    parser.set_defaults(_parser=parser)
    subs: dict[tuple[str, ...], argparse._SubParsersAction] = {}
    parsers: dict[tuple[str, ...], argparse.ArgumentParser] = {(): parser}

    def get(words: tuple[str, ...], help_text: str | None) -> argparse.ArgumentParser:
        if words in parsers:
            return parsers[words]
        parent = get(words[:-1], GROUP_HELP.get(words[-2]) if len(words) > 1 else None)
        if words[:-1] not in subs:
            subs[words[:-1]] = parent.add_subparsers(title="commands", metavar="COMMAND")
        p = subs[words[:-1]].add_parser(
            words[-1], help=help_text or GROUP_HELP.get(words[-1], ""), description=help_text
        )
        p.set_defaults(_parser=p)
        parsers[words] = p
        return p

    for mod in _command_modules():
        p = get(tuple(mod.COMMAND), mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``toolaware`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    run = getattr(args, "_run", None)
    if run is None:
        args._parser.print_help()
        return 2
    from toolaware_core.errors import ToolawareError

    try:
        return int(run(args) or 0)
    except ToolawareError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
