"""A bounded undo/redo history of immutable values."""

from __future__ import annotations

from typing import Generic, TypeVar

T = TypeVar("T")


class History(Generic[T]):
    """Linear undo/redo over immutable states.

    ``push`` records a new present (and drops the redo branch); ``undo``/``redo`` move through the
    recorded states. At most ``limit`` past states are kept (the oldest are dropped first).
    """

    def __init__(self, initial: T, limit: int = 200) -> None:
        if limit < 1:
            raise ValueError(f"limit: got {limit}; allowed: >= 1")
        self._past: list[T] = []
        self._future: list[T] = []
        self._present = initial
        self._limit = limit

    @property
    def present(self) -> T:
        """The current state."""
        return self._present

    @property
    def can_undo(self) -> bool:
        """Whether there is a state to go back to."""
        return bool(self._past)

    @property
    def can_redo(self) -> bool:
        """Whether an undone state can be restored."""
        return bool(self._future)

    def push(self, state: T) -> None:
        """Make ``state`` the present; the previous present becomes undoable."""
        self._past.append(self._present)
        if len(self._past) > self._limit:
            del self._past[0]
        self._present = state
        self._future.clear()

    def undo(self) -> bool:
        """Step back; False (and no change) when there is nothing to undo."""
        if not self._past:
            return False
        self._future.append(self._present)
        self._present = self._past.pop()
        return True

    def redo(self) -> bool:
        """Step forward again; False when nothing was undone."""
        if not self._future:
            return False
        self._past.append(self._present)
        self._present = self._future.pop()
        return True
