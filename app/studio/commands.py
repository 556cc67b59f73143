"""A worker thread that runs commands for the GUI, so GUI callbacks never wait on the runtime.

GUI callbacks ``put(key, fn)``; the worker runs pending commands in order. A newer command with the
same key replaces an older one that has not run yet (dragging a gizmo sends only the latest pose).
"""

from __future__ import annotations

import threading
import traceback
from collections import OrderedDict
from collections.abc import Callable


class CommandWorker:
    """Runs ``fn()`` calls off the GUI thread; ``on_error(message)`` reports a failed command."""

    def __init__(self, on_error: Callable[[str], None] | None = None, name: str = "studio-commands") -> None:
        self._pending: OrderedDict[str, Callable[[], None]] = OrderedDict()
        self._cv = threading.Condition()
        self._stop = False
        self._busy = False
        self._on_error = on_error
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def put(self, key: str, fn: Callable[[], None]) -> None:
        """Queue ``fn`` (returns at once); replaces a pending command with the same ``key``."""
        with self._cv:
            self._pending.pop(key, None)
            self._pending[key] = fn
            self._cv.notify()

    def idle(self, timeout: float = 10.0) -> bool:
        """Wait until no command is pending or running (tests); False on timeout."""
        with self._cv:
            return self._cv.wait_for(lambda: not self._pending and not self._busy, timeout)

    def _run(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._pending or self._stop)
                if self._stop:
                    return
                _, fn = self._pending.popitem(last=False)
                self._busy = True
            try:
                fn()
            except Exception as e:  # a failed command must not kill the worker; it is reported
                if self._on_error is not None:
                    self._on_error(f"{type(e).__name__}: {e}")
                else:
                    traceback.print_exc()
            finally:
                with self._cv:
                    self._busy = False
                    self._cv.notify_all()

    def close(self, timeout: float = 5.0) -> None:
        """Stop the worker (pending commands are dropped)."""
        with self._cv:
            self._stop = True
            self._pending.clear()
            self._cv.notify_all()
        self._thread.join(timeout)
