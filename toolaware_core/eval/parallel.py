"""Trials in worker processes: the unit of work, the worker set-up and a GPU-aware dispatcher.

A *unit* is one lock-step trial (a Table I method / condition / seed triple, or one tracking-grid
target of one controller): a small frozen, picklable dataclass with ``run(workcell) -> row`` and a
``gpu`` flag. Units are independent and deterministic (every trial builds its own controller and
scenario from its seed), so running them in processes gives the same rows as running them in order.

Workers are started with the ``spawn`` context (no forked torch / MuJoCo state), load nothing but
the workcell (pickled once per worker) and run with one torch thread each, as the serial path does
(:func:`one_thread`): with one thread the float reductions, hence the outcomes, do not depend on
the worker count.

GPU sharing: units with ``gpu=True`` (MPPI on CUDA) are kept at most ``gpu_workers`` in flight while
CPU units remain, so that the GPU is shared by a few processes and the other workers run the CPU
methods; once only GPU units are left every worker may take one. Any worker may run a GPU unit (the
CUDA context is created lazily by the first one it runs).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, Protocol, TypeVar

from toolaware_core.workcell.schema import Workcell

R_co = TypeVar("R_co", covariant=True)


class Unit(Protocol[R_co]):
    """One independent trial."""

    @property
    def gpu(self) -> bool:
        """True when the trial uses the GPU (it is then throttled to ``gpu_workers`` in flight)."""
        ...

    def run(self, workcell: Workcell) -> R_co:
        """Run the trial; the returned row must be picklable."""
        ...

    def label(self) -> str:
        """Short name for the progress bar."""
        ...


U = TypeVar("U", bound=Unit[Any])


def default_workers() -> int:
    """Worker processes by default: every core but one (at least 1; 1 on a 2-core machine)."""
    return max(1, (os.cpu_count() or 2) - 1)


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """Run the body with one torch thread (restored afterwards), as every worker does."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


_WORKCELL: Workcell | None = None


def _init_worker(workcell: Workcell) -> None:
    global _WORKCELL
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MUJOCO_GL", "disable")  # nothing renders through GL (the camera ray-casts)
    import torch

    torch.set_num_threads(1)
    torch.set_num_interop_threads(1)
    _WORKCELL = workcell


def _run_unit(unit: Unit[Any]) -> Any:
    assert _WORKCELL is not None, "worker not initialized"
    return unit.run(_WORKCELL)


def _bar(total: int, desc: str, quiet: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, file=sys.stderr, disable=quiet, dynamic_ncols=True, smoothing=0.05)


def run_units(
    workcell: Workcell,
    units: Sequence[U],
    workers: int = 1,
    gpu_workers: int = 1,
    *,
    desc: str = "trials",
    quiet: bool = False,
    on_result: Callable[[U, Any], str | None] | None = None,
    dispatch_key: Callable[[U], Any] | None = None,
    deadline: float | None = None,
) -> list[Any]:
    """Run every unit; rows in the order of ``units`` whatever the completion order.

    Args:
        workcell: the cell, sent once to every worker.
        units: the trials.
        workers: processes (1: in this process, one torch thread, in order).
        gpu_workers: GPU units in flight at most while CPU units remain.
        desc: progress-bar label (tqdm on stderr).
        quiet: no progress bar.
        on_result: called in this process for every finished unit; a returned string is shown
            as the bar's postfix.
        dispatch_key: start the units in this order (default: their order); e.g. seed-major, so
            that a run stopped by ``deadline`` has about as many trials of every method.
        deadline: ``time.monotonic()`` after which no unit is started; the rows of units never
            started are None (the running ones finish).
    """
    import time

    results: list[Any] = [None] * len(units)
    order = (
        sorted(range(len(units)), key=lambda i: dispatch_key(units[i])) if dispatch_key else range(len(units))
    )
    late = lambda: deadline is not None and time.monotonic() > deadline  # noqa: E731
    bar = _bar(len(units), desc, quiet)
    try:
        if workers <= 1 or len(units) <= 1:
            with one_thread():
                for i in order:
                    if late():
                        break
                    results[i] = units[i].run(workcell)
                    _done(bar, on_result, units[i], results[i])
            return results
        gpu_q = [i for i in order if units[i].gpu]
        cpu_q = [i for i in order if not units[i].gpu]
        n = min(workers, len(units))
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(n, mp_context=ctx, initializer=_init_worker, initargs=(workcell,)) as ex:
            running: dict[Future[Any], int] = {}

            def gpu_in_flight() -> int:
                return sum(units[i].gpu for i in running.values())

            while gpu_q or cpu_q or running:
                if late():
                    gpu_q, cpu_q = [], []
                    if not running:
                        break
                while len(running) < n and (gpu_q or cpu_q):
                    if gpu_q and (gpu_in_flight() < max(1, gpu_workers) or not cpu_q):
                        i = gpu_q.pop(0)
                    elif cpu_q:
                        i = cpu_q.pop(0)
                    else:
                        break  # only GPU units left and the GPU is at its share: wait
                    running[ex.submit(_run_unit, units[i])] = i
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for f in finished:
                    i = running.pop(f)
                    results[i] = f.result()
                    _done(bar, on_result, units[i], results[i])
        return results
    finally:
        bar.close()


def _done(bar: Any, on_result: Callable[[Any, Any], str | None] | None, unit: Any, row: Any) -> None:
    if on_result is not None:
        msg = on_result(unit, row)
        if msg:
            bar.set_postfix_str(msg, refresh=False)
    bar.update(1)


def resolve_device(device: str) -> str:
    """``auto`` -> ``cuda`` when torch sees a GPU, else ``cpu``; ``cuda`` without a GPU is an error."""
    from toolaware_core.errors import ToolawareError

    if device not in ("auto", "cpu", "cuda"):
        raise ToolawareError(f"device: got {device!r}; allowed: 'auto', 'cpu', 'cuda'")
    if device == "cpu":
        return "cpu"
    import torch

    if torch.cuda.is_available():
        return "cuda"
    if device == "cuda":
        raise ToolawareError("device: got 'cuda' but torch sees no CUDA GPU; allowed here: 'cpu', 'auto'")
    return "cpu"
