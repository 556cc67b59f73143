"""Control: nominal IK, the tool-aware controller, limits, the controller registry.

Names are imported lazily so that modules which must run without pinocchio (the GPU box) can be
imported from this package.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "ToolAwareController": "toolaware_core.control.controller",
    "ControllerConfig": "toolaware_core.control.controller",
    "ControlCommand": "toolaware_core.control.inputs",
    "ControlInput": "toolaware_core.control.inputs",
    "Controller": "toolaware_core.control.inputs",
    "Diagnostics": "toolaware_core.control.inputs",
    "ObstacleState": "toolaware_core.control.inputs",
    "StepLimiter": "toolaware_core.control.limits",
    "register_controller": "toolaware_core.control.registry",
    "make_controller": "toolaware_core.control.registry",
    "controller_names": "toolaware_core.control.registry",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'toolaware_core.control' has no attribute {name!r}")
