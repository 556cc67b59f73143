"""WorkcellEditor: the one place where the studio changes the workcell.

Every GUI edit (a field, a gizmo, a preset, undo, load) goes through :class:`WorkcellEditor`. An edit
builds a candidate workcell and validates it fully (per-class checks and the cross-field checks of
:func:`toolaware_core.workcell.workcell_from_dict`); an invalid edit is refused with the
:class:`~toolaware_core.errors.WorkcellError` message and the last valid workcell stays. The editor
knows nothing about viser: listeners are told about every accepted change.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.studio.history import History
from toolaware_core.errors import WorkcellError
from toolaware_core.workcell import (
    Workcell,
    load_workcell,
    save_workcell,
    workcell_from_dict,
    workcell_to_dict,
)

_TOKEN = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


@dataclass(frozen=True)
class EditResult:
    """Outcome of one edit."""

    ok: bool
    """True when the edit was accepted (the workcell changed or was already equal)."""
    field: str = ""
    """Dotted path of the offending field when refused (e.g. ``workspace.resolution``)."""
    message: str = ""
    """Human-readable reason when refused (names the value and what is allowed)."""


def _split(path: str) -> list[str | int]:
    """``'cameras[0].pose.xyz'`` -> ``['cameras', 0, 'pose', 'xyz']``."""
    keys: list[str | int] = []
    for part in path.split("."):
        m = _TOKEN.match(part)
        if m is None:
            raise WorkcellError(path, part, "a dotted field path such as 'cameras[0].pose.xyz'")
        keys.append(m.group(1))
        keys.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return keys


def set_path(data: Any, path: str, value: Any) -> None:
    """Set ``value`` at dotted ``path`` inside plain nested dicts/lists (in place)."""
    keys = _split(path)
    node = data
    for i, k in enumerate(keys[:-1]):
        try:
            node = node[k]
        except (KeyError, IndexError, TypeError):
            where = ".".join(str(x) for x in keys[: i + 1])
            raise WorkcellError(path, value, f"an existing field ({where} does not exist)") from None
    last = keys[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            raise WorkcellError(path, value, "an index of an existing list item")
    elif not isinstance(node, dict) or last not in node:
        raise WorkcellError(path, value, "an existing field of the workcell")
    node[last] = value


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


class WorkcellEditor:
    """Holds the current valid :class:`Workcell` with undo/redo; thread-safe.

    Args:
        workcell: the starting workcell (already valid).
        path: the YAML file it came from, if any (the default target of :meth:`save`).
        history_limit: how many past states undo can reach.
    """

    def __init__(self, workcell: Workcell, path: str | Path | None = None, history_limit: int = 200) -> None:
        self._history: History[Workcell] = History(workcell, limit=history_limit)
        self._lock = threading.RLock()
        self._listeners: list[Callable[[Workcell, Workcell], None]] = []
        self.path: Path | None = Path(path) if path is not None else None
        """The YAML file last loaded or saved."""
        self.revision = 0
        """Counts accepted changes (edits, undo, redo, load)."""
        self.last_error: EditResult | None = None
        """The most recent refused edit, if any."""

    @property
    def workcell(self) -> Workcell:
        """The current valid workcell."""
        return self._history.present

    @property
    def can_undo(self) -> bool:
        """Whether :meth:`undo` would change something."""
        return self._history.can_undo

    @property
    def can_redo(self) -> bool:
        """Whether :meth:`redo` would change something."""
        return self._history.can_redo

    def on_change(self, fn: Callable[[Workcell, Workcell], None]) -> Callable[[Workcell, Workcell], None]:
        """Register ``fn(old, new)``, called after every accepted change (also usable as decorator)."""
        self._listeners.append(fn)
        return fn

    def _notify(self, old: Workcell, new: Workcell) -> None:
        self.revision += 1
        for fn in list(self._listeners):
            fn(old, new)

    def set(self, path: str, value: Any) -> EditResult:
        """Set one field by dotted path (``'workspace.resolution'``, ``'cameras[0].pose.xyz'``)."""
        return self.set_many({path: value})

    def set_many(self, changes: dict[str, Any]) -> EditResult:
        """Set several fields at once (one undo step); all or nothing."""
        with self._lock:
            old = self.workcell
            data = workcell_to_dict(old)
            try:
                for path, value in changes.items():
                    set_path(data, path, _plain(value))
                new = workcell_from_dict(data, source_dir=old.source_dir)
            except WorkcellError as e:
                return self._refuse(e)
            return self._accept(old, new)

    def apply(self, change: Callable[[Workcell], Workcell]) -> EditResult:
        """Apply ``change(workcell) -> workcell`` (e.g. a :func:`dataclasses.replace`), validated."""
        with self._lock:
            old = self.workcell
            try:
                candidate = change(old)
                new = workcell_from_dict(workcell_to_dict(candidate), source_dir=old.source_dir)
            except WorkcellError as e:
                return self._refuse(e)
            return self._accept(old, new)

    def _refuse(self, e: WorkcellError) -> EditResult:
        res = EditResult(False, e.field, str(e))
        self.last_error = res
        return res

    def _accept(self, old: Workcell, new: Workcell) -> EditResult:
        self.last_error = None
        if new == old:
            return EditResult(True)
        self._history.push(new)
        self._notify(old, new)
        return EditResult(True)

    def undo(self) -> bool:
        """Go back one accepted change; False when there is none."""
        with self._lock:
            old = self.workcell
            if not self._history.undo():
                return False
            self._notify(old, self.workcell)
            return True

    def redo(self) -> bool:
        """Restore the last undone change; False when there is none."""
        with self._lock:
            old = self.workcell
            if not self._history.redo():
                return False
            self._notify(old, self.workcell)
            return True

    def load(self, path: str | Path) -> EditResult:
        """Replace the workcell by a YAML file (undoable); a bad file is refused and nothing changes."""
        with self._lock:
            try:
                new = load_workcell(path)
            except WorkcellError as e:
                return self._refuse(e)
            self.path = Path(path)
            return self._accept(self.workcell, new)

    def save(self, path: str | Path, *, overwrite: bool = False) -> Path:
        """Write the current workcell to YAML; refuses to replace a file unless ``overwrite``.

        Raises:
            WorkcellError: the file exists and ``overwrite`` is False.
        """
        with self._lock:
            p = save_workcell(self.workcell, path, overwrite=overwrite)
            self.path = p
            return p
