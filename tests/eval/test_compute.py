"""The compute benchmark's peak memory is each child's own, not its parent's."""

from __future__ import annotations

import json
import subprocess
import sys

from toolaware_core.eval.compute import peak_rss_kb

_CHILD = """
import json, resource, sys
from toolaware_core.eval.compute import peak_rss_kb
buf = bytearray(int(sys.argv[1]) * 2**20)  # touched: zero-filled pages are written
for i in range(0, len(buf), 4096):
    buf[i] = 1
print(json.dumps({"hwm": peak_rss_kb(), "maxrss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def _child(mb: int) -> dict[str, float]:
    out = subprocess.run([sys.executable, "-c", _CHILD, str(mb)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def test_peak_memory_is_the_childs_own_even_under_a_larger_parent() -> None:
    """A parent holding 600 MB spawns two children, one allocating 200 MB more than the other: their
    ``peak_rss_kb`` differ by about 200 MB and both stay under the parent's peak (``ru_maxrss`` may
    report the parent's peak for both: Python spawns through vfork)."""
    hold = bytearray(600 * 2**20)
    for i in range(0, len(hold), 4096):
        hold[i] = 1
    parent = peak_rss_kb()
    small, large = _child(10), _child(210)
    assert parent > 600 * 1024
    diff_mb = (large["hwm"] - small["hwm"]) / 1024
    assert 180 < diff_mb < 230
    assert small["hwm"] < parent - 400 * 1024
    del hold
