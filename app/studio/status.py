"""One status line above the tabs (always visible): workcell, revision, live stream counters.

It doubles as the browser-side probe of ``toolaware bench studio``: the revision changes after the scene
of an edit was sent, the frame counter with every live frame (robot, cloud, occupancy, critic plot).
"""

from __future__ import annotations

import threading
from typing import Any


class StatusBar:
    """A markdown line assembled from named parts (thread-safe)."""

    ORDER = ("workcell", "rev", "robot", "live")

    def __init__(self, gui: Any) -> None:
        self._md = gui.add_markdown("")
        self._parts: dict[str, str] = {}
        self._lock = threading.Lock()

    def set(self, **parts: str) -> None:
        """Replace some parts (``workcell=..., rev=..., robot=..., live=...``) and redraw the line."""
        with self._lock:
            self._parts.update(parts)
            text = " · ".join(self._parts[k] for k in self.ORDER if self._parts.get(k))
            self._md.content = text

    @property
    def content(self) -> str:
        """The current text."""
        return str(self._md.content)
