"""Names and paths that requests may use: they never leave the workcells or runs roots."""

from __future__ import annotations

import re
from pathlib import Path

from toolaware_core.jobs.errors import JobParamError

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
"""A workcell name: the YAML file's stem (letters, digits, ``_ . -``; 1 to 64 characters)."""
NAME_ALLOWED = "1 to 64 letters, digits, '_', '.' or '-', starting with a letter or digit, no '..'"
JOB_ID_RE = re.compile(r"^[0-9]{8}-[0-9]{6}-[0-9a-f]{6}$")
"""A job id: ``YYYYmmdd-HHMMSS-xxxxxx`` (UTC time of submission, 6 random hex digits)."""


def check_name(name: str, field: str = "name") -> str:
    """Return ``name`` if it is a valid workcell name, else raise :class:`JobParamError`."""
    if not isinstance(name, str) or not NAME_RE.match(name) or ".." in name or name.endswith(".yaml"):
        raise JobParamError(field, name, NAME_ALLOWED + " (without the .yaml suffix)")
    return name


def workcell_file(root: Path, name: str, field: str = "workcell") -> Path:
    """The YAML file of workcell ``name`` in ``root`` (which need not exist yet)."""
    check_name(name, field)
    root = root.resolve()
    p = (root / f"{name}.yaml").resolve()
    if p.parent != root:  # cannot happen with a valid name; kept as a guard
        raise JobParamError(field, name, NAME_ALLOWED)
    return p


def inside(root: Path, rel: str, field: str = "path") -> Path:
    """Resolve ``rel`` under ``root`` and refuse anything that leaves it (``..``, absolute, links)."""
    if not isinstance(rel, str) or not rel or "\x00" in rel or len(rel) > 512:
        raise JobParamError(field, rel, f"a relative path of 1 to 512 characters inside {root.name}/")
    base = root.resolve()
    p = (base / rel).resolve()
    if not p.is_relative_to(base) or p == base:
        raise JobParamError(field, rel, f"a relative path that stays inside {root.name}/")
    return p
