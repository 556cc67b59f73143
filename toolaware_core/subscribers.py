"""Subscribers of a loop's ticks: the one callback list that live loops share (thread-safe).

A loop thread calls :meth:`Subscribers.publish` after each tick; any thread may :meth:`~Subscribers.add`
a callback and call the function it returns to remove it again.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")


class Subscribers(Generic[T]):
    """Callbacks ``fn(value)`` called on the publishing thread.

    Args:
        isolate: a callback that raises is skipped (the others still run, the loop goes on); without
            it the exception reaches the publisher.
    """

    def __init__(self, *, isolate: bool = False) -> None:
        self._lock = threading.Lock()
        self._fns: list[Callable[[T], None]] = []
        self.isolate = isolate

    def add(self, fn: Callable[[T], None]) -> Callable[[], None]:
        """Subscribe ``fn``; returns the function that unsubscribes it (idempotent)."""
        with self._lock:
            self._fns.append(fn)

        def remove() -> None:
            with self._lock:
                if fn in self._fns:
                    self._fns.remove(fn)

        return remove

    def publish(self, value: T) -> None:
        """Call every subscriber with ``value`` (a copy of the list: callbacks may unsubscribe)."""
        with self._lock:
            fns = list(self._fns)
        for fn in fns:
            if not self.isolate:
                fn(value)
                continue
            try:
                fn(value)
            except Exception:  # a broken subscriber never stops the loop
                pass
