"""Trajectory recording of the live loop to a compressed ``.npz`` file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

BRANCH_CODES = {"ik": 0, "rl": 1, "hold": 2}
"""Integer code of each branch in the recorded ``branch`` array."""

TIMING_KEYS = ("voxelize_ms", "inference_ms", "ik_ms", "limits_ms", "total_ms", "camera_ms", "physics_ms")
"""Timings recorded per tick (NaN when a stage did not run)."""


class TrajectoryRecorder:
    """Collects one row per control tick and writes them as arrays.

    Arrays in the file: ``t`` (T,), ``q``, ``dq``, ``q_des`` (T, nq), ``p_world_ee`` (T, 3),
    ``T_base_target`` (T, 4, 4), ``v_body``, ``v_tool``, ``v`` (T,), ``branch`` (T,) int (see
    ``BRANCH_CODES``), ``hold``, ``collision``, ``tool_contact`` (T,) bool, ``clearance`` (T,) [m],
    ``mode`` (T,) int (0 engage, 1 protective), ``timings_<key>`` (T,) [ms], and ``meta`` (a JSON string).
    """

    def __init__(self, path: str | Path, meta: dict[str, Any] | None = None) -> None:
        self.path = Path(path)
        self.meta = dict(meta or {})
        self.rows: list[dict[str, Any]] = []

    def add(self, **row: Any) -> None:
        """Append one tick (keyword arrays as listed in the class docstring)."""
        self.rows.append(row)

    def close(self) -> Path:
        """Write the file (parent folders created) and return its path."""
        import json

        self.path.parent.mkdir(parents=True, exist_ok=True)
        out: dict[str, Any] = {}
        if self.rows:
            keys = [k for k in self.rows[0] if k != "timings"]
            for k in keys:
                out[k] = np.asarray([r[k] for r in self.rows])
            for k in TIMING_KEYS:
                out[f"timings_{k}"] = np.asarray(
                    [r.get("timings", {}).get(k, np.nan) for r in self.rows], float
                )
        out["meta"] = np.asarray(json.dumps(self.meta))
        np.savez_compressed(self.path, **out)
        return self.path
