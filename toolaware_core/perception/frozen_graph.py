"""Trace, freeze and run a module for low-latency CPU inference, in torch's Static Runtime where it loads.

At batch 1 on one CPU thread the perception graph's cost is per-op overhead: the TorchScript
interpreter allocates every intermediate tensor and dispatches every op through the full dispatcher.
torch's Static Runtime (``torch._C._jit_to_static_module``, the runtime torch ships for server-side
CPU inference) runs the same frozen graph with out-variant kernels into memory it plans once and
reuses, and with cheaper dispatch; on the default bundle's batch-1 graph it takes about 14 % less time
than the interpreter (``toolaware bench perception --jit-runtime`` times both), with the same outputs.

:func:`freeze` returns a :class:`FrozenGraph`: the Static Runtime module when it builds and reproduces
the interpreter's outputs on the example inputs (to float32 rounding), else the frozen TorchScript
function; ``runtime`` says which. The entry point is private to torch (``torch._C``; present in the
pinned torch 2.13): where a torch lacks it, or it fails, the interpreter serves. The static module is
not reentrant (its planned buffers are shared between calls), so :class:`FrozenGraph` holds a lock
around every call; a returned tensor is the caller's (the next call does not overwrite it; tested).
"""

from __future__ import annotations

import threading
import warnings
from typing import Any

import torch
from torch import nn

RUNTIMES = ("static", "jit")


class FrozenGraph:
    """A traced and frozen module: ``graph(*tensors) -> tensor or tuple of tensors``; ``runtime`` is
    ``static`` (torch's Static Runtime) or ``jit`` (the TorchScript interpreter). Calls are serialized."""

    def __init__(self, fn: Any, runtime: str) -> None:
        self._fn = fn
        self.runtime = runtime
        """``static`` or ``jit``: which runtime runs the frozen graph."""
        self._lock = threading.Lock()

    def __call__(self, *tensors: torch.Tensor) -> Any:
        with self._lock:
            return self._fn(*tensors)

    def __deepcopy__(self, memo: dict[int, Any]) -> Any:
        raise TypeError("a FrozenGraph cannot be copied: freeze the module again")

    def __reduce__(self) -> Any:
        raise TypeError("a FrozenGraph cannot be pickled: freeze the module again")


def freeze(module: nn.Module, example: tuple[torch.Tensor, ...], static: bool | None = None) -> FrozenGraph:
    """Trace ``module`` (in eval mode) on ``example``, freeze it and wrap it for inference.

    ``static``: None runs it in the Static Runtime where that builds and agrees with the interpreter on
    ``example`` (else the interpreter); True requires the Static Runtime (an error if it fails); False
    keeps the interpreter.
    """
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        jit_fn = torch.jit.freeze(torch.jit.trace(module.eval(), example, check_trace=False))
        if static is False:
            return FrozenGraph(jit_fn, "jit")
        try:
            static_fn = torch._C._jit_to_static_module(jit_fn._c)
            mismatch = _mismatch(jit_fn(*example), static_fn(*example))
        except Exception as e:  # noqa: BLE001 - an op the Static Runtime lacks: the interpreter serves
            if static:
                raise RuntimeError(f"the Static Runtime could not run this graph: {e}") from e
            return FrozenGraph(jit_fn, "jit")
    if mismatch is not None:
        if static:
            raise RuntimeError(f"the Static Runtime's outputs differ from the interpreter's: {mismatch}")
        return FrozenGraph(jit_fn, "jit")
    return FrozenGraph(static_fn, "static")


def _mismatch(a: Any, b: Any) -> str | None:
    """None where the two results agree to float32 rounding, else what differs."""
    ta = a if isinstance(a, tuple) else (a,)
    tb = b if isinstance(b, tuple) else (b,)
    if len(ta) != len(tb):
        return f"{len(tb)} outputs instead of {len(ta)}"
    for i, (x, y) in enumerate(zip(ta, tb, strict=True)):
        if x.shape != y.shape or x.dtype != y.dtype:
            return f"output {i}: {tuple(y.shape)} {y.dtype} instead of {tuple(x.shape)} {x.dtype}"
        if not torch.allclose(x, y, rtol=1e-5, atol=1e-6, equal_nan=True):
            return f"output {i}: largest difference {float((x - y).abs().max()):.3g}"
    return None
