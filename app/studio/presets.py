"""Tool presets offered in the studio (box in the flange frame, touching the flange)."""

from __future__ import annotations

from toolaware_core.workcell import ToolBox

TOOL_PRESETS: dict[str, ToolBox] = {
    "two-finger gripper": ToolBox(size=(0.08, 0.16, 0.14), offset=(0.0, 0.0, 0.07)),
    "vacuum cup": ToolBox(size=(0.06, 0.06, 0.10), offset=(0.0, 0.0, 0.05)),
    "long probe": ToolBox(size=(0.03, 0.03, 0.22), offset=(0.0, 0.0, 0.11)),
}
"""Name -> tool box (size [m] along flange x, y, z; centre offset in the flange frame [m])."""
