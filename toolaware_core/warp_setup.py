"""warp, imported and initialized once for the core's CPU kernels (voxelizer, camera, self kinematics).

warp prints a greeting and a line per compiled module on stdout unless its log level is lowered before
``wp.init()``; every kernel module builds through :func:`load_warp`, so the quiet set-up is written once.
Importing this module does not import warp: callers import it lazily, where a kernel is first needed,
and fall back to torch or numpy where it raises (no warp, or it cannot initialize).
"""

from __future__ import annotations

import threading
from typing import Any

_LOCK = threading.Lock()
_WARP: Any = None


def load_warp() -> Any:
    """The ``warp`` module, imported and initialized once (log level: warnings only); raises ImportError
    where warp is missing and warp's own error where it cannot initialize."""
    global _WARP
    with _LOCK:
        if _WARP is None:
            import warp as wp

            wp.config.log_level = wp.LOG_WARNING  # no greeting or module-load lines on stdout
            wp.init()
            _WARP = wp
        return _WARP
