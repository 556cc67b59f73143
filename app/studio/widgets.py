"""Small helpers binding viser GUI inputs to workcell fields through the :class:`WorkcellEditor`."""

from __future__ import annotations

import collections
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import viser

from app.studio.editor import EditResult, WorkcellEditor
from toolaware_core.workcell import Workcell


@dataclass
class Binding:
    """One GUI input bound to one or more workcell fields."""

    handle: Any
    """The viser input handle."""
    read: Callable[[Workcell], Any]
    """Value the input shows for a workcell."""
    write: Callable[[Any], dict[str, Any]]
    """Changes (dotted path -> value) that the input's value asks for."""
    error: viser.GuiMarkdownHandle
    """Markdown next to the field where a refusal is shown."""


class Binder:
    """Keeps GUI inputs and the editor's workcell in sync.

    A user edit calls the editor; a refusal is shown in the field's error markdown and the input is
    reset to the last valid value. After every accepted change, :meth:`sync` writes the current
    workcell back into every input (without re-firing the edit).
    """

    def __init__(self, editor: WorkcellEditor) -> None:
        self.editor = editor
        self.bindings: list[Binding] = []
        self._syncing = False
        self.errors: list[viser.GuiMarkdownHandle] = []
        self.folder = ""
        """Name of the folder being built; fields are registered as ``folder/label``."""
        self.after_edit: Callable[[], None] | None = None
        """Called after each handled field edit (the studio flushes the server's outgoing messages)."""
        self.handle_ms: collections.deque[float] = collections.deque(maxlen=1000)
        """Server time of each field edit [ms]: validation, scene redraw, field sync (the bench reads it)."""
        self.handle_wall: collections.deque[tuple[float, float]] = collections.deque(maxlen=1000)
        """(start, end) of each field edit, Unix time [s] (the bench lines them up with the browser's clock)."""
        self.fields: dict[str, Any] = {}
        """Every bound input by ``folder/label`` (e.g. ``workspace/Resolution [m]``)."""

    def error_box(self, gui: Any) -> viser.GuiMarkdownHandle:
        """A markdown (initially empty) for validation messages of the fields above it."""
        md = gui.add_markdown("")
        self.errors.append(md)
        return md

    def bind(
        self,
        handle: Any,
        read: Callable[[Workcell], Any],
        write: Callable[[Any], dict[str, Any]],
        error: viser.GuiMarkdownHandle,
    ) -> Any:
        """Bind ``handle``; returns it."""
        b = Binding(handle, read, write, error)
        self.bindings.append(b)
        self.fields[f"{self.folder}/{handle.label}"] = handle

        @handle.on_update
        def _(_: Any) -> None:
            if self._syncing:
                return
            t0, wall0 = time.perf_counter(), time.time()
            self.report(self.editor.set_many(b.write(handle.value)), error)
            self.sync(self.editor.workcell)
            self.handle_ms.append((time.perf_counter() - t0) * 1e3)
            self.handle_wall.append((wall0, time.time()))
            if self.after_edit is not None:
                self.after_edit()

        return handle

    def report(self, res: EditResult, error: viser.GuiMarkdownHandle) -> None:
        """Show a refusal in ``error``, or clear every error box after an accepted edit."""
        if res.ok:
            for md in self.errors:
                md.content = ""
        else:
            error.content = f"**Refused** — {res.message}"

    def sync(self, wc: Workcell) -> None:
        """Write ``wc`` into every bound input without firing their edits."""
        self._syncing = True
        try:
            for b in self.bindings:
                v = b.read(wc)
                if b.handle.value != v:
                    b.handle.value = v
        finally:
            self._syncing = False
