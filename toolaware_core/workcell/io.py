"""YAML load and save of :class:`Workcell`, with field-by-field validation.

The converter walks the dataclass type hints, so the YAML has exactly the fields of the schema:
an unknown or missing field, a wrong type, or a value out of range is a
:class:`~toolaware_core.errors.WorkcellError` whose ``field`` is the dotted path in the file.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import types
import typing
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

import yaml

from toolaware_core.errors import WorkcellError
from toolaware_core.workcell import schema
from toolaware_core.workcell.checks import check_workcell
from toolaware_core.workcell.schema import Workcell

_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = get_type_hints(cls, vars(schema))
    return _HINTS[cls]


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return " or ".join(repr(a) for a in get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_type_name(args[0])}"
        return f"a list of {len(args)} values ({', '.join(_type_name(a) for a in args)})"
    if tp is type(None):
        return "null"
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return f"a mapping ({tp.__name__})"
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, path: str) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        last: WorkcellError | None = None
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(value, a, path)
            except WorkcellError as e:
                last = e
        assert last is not None
        raise last
    if origin is Literal:
        if value not in get_args(tp):
            raise WorkcellError(path, value, _type_name(tp))
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise WorkcellError(path, value, _type_name(tp))
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise WorkcellError(path, value, _type_name(tp))
        return tuple(_convert(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return _build(tp, value, path)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise WorkcellError(path, value, "a number")
        if not math.isfinite(value):
            raise WorkcellError(path, value, "a finite number (no NaN or infinity)")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise WorkcellError(path, value, "an integer")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise WorkcellError(path, value, "a string")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise WorkcellError(path, value, "true or false")
        return value
    raise TypeError(f"unsupported schema type {tp!r} at {path}")  # a schema bug, not user input


def _build(cls: type, data: Any, path: str) -> Any:
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init and f.name != "source_dir"}
    if not isinstance(data, dict):
        raise WorkcellError(path or cls.__name__, data, f"a mapping with fields {sorted(fields)}")
    prefix = f"{path}." if path else ""
    unknown = sorted(set(data) - set(fields))
    if unknown:
        import difflib

        hint = difflib.get_close_matches(str(unknown[0]), list(fields), n=1)
        allowed = f"one of {sorted(fields)}" + (f" (did you mean {hint[0]!r}?)" if hint else "")
        raise WorkcellError(f"{prefix}{unknown[0]}", data[unknown[0]], f"a known field: {allowed}")
    kwargs = {}
    for name, f in fields.items():
        if name not in data:
            required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            if required:
                raise WorkcellError(f"{prefix}{name}", "<missing>", f"a value ({_type_name(hints[name])})")
            continue
        kwargs[name] = _convert(data[name], hints[name], f"{prefix}{name}")
    try:
        return cls(**kwargs)
    except WorkcellError as e:
        raise WorkcellError(f"{prefix}{e.field}", e.value, e.allowed) from None


def workcell_from_dict(data: dict[str, Any], source_dir: str | Path = "") -> Workcell:
    """Build and validate a :class:`Workcell` from plain data (as parsed from YAML)."""
    wc = _build(Workcell, data, "")
    wc = dataclasses.replace(wc, source_dir=str(source_dir))
    check_workcell(wc)
    return wc


def _plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {
            f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.name != "source_dir"
        }
    if isinstance(obj, tuple):
        return [_plain(v) for v in obj]
    return obj


def workcell_to_dict(wc: Workcell) -> dict[str, Any]:
    """Plain data (dicts, lists, numbers, strings) of a workcell; inverse of :func:`workcell_from_dict`."""
    return _plain(wc)


def load_workcell(path: str | Path) -> Workcell:
    """Load and validate a workcell YAML file.

    Raises:
        WorkcellError: the file is missing, is not YAML, or a field is invalid.
    """
    p = Path(path)
    if not p.is_file():
        raise WorkcellError("file", str(path), "an existing workcell YAML file")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise WorkcellError("file", str(path), f"valid YAML ({e})") from None
    return workcell_from_dict(data, source_dir=p.resolve().parent)


def dump_workcell(wc: Workcell) -> str:
    """YAML text of a workcell (every field written, so the file documents itself)."""
    return yaml.safe_dump(workcell_to_dict(wc), sort_keys=False, default_flow_style=None, width=100)


def save_workcell(wc: Workcell, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write a workcell to YAML atomically; refuses to replace an existing file unless ``overwrite``."""
    p = Path(path)
    if p.exists() and not overwrite:
        raise WorkcellError("file", str(p), "a path that does not exist yet (or pass overwrite=True)")
    text = dump_workcell(wc)
    workcell_from_dict(yaml.safe_load(text), source_dir=wc.source_dir)  # never write what cannot load
    tmp = p.with_suffix(p.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(p)
    return p


def workcell_hash(wc: Workcell) -> str:
    """Stable 16-hex-digit hash of everything that changes what a model must learn."""
    data = workcell_to_dict(wc)
    data.pop("name", None)
    data["control"].pop("mode", None)
    data["tool"].pop("default", None)
    data.pop("scene_obstacles", None)  # live-scene only: a model does not learn them
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]
