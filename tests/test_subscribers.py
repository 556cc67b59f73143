"""Subscribers: add / remove, publish order, and the isolate option."""

from __future__ import annotations

import pytest

from toolaware_core.subscribers import Subscribers


def test_publish_reaches_subscribers_until_they_unsubscribe() -> None:
    subs: Subscribers[int] = Subscribers()
    got: list[tuple[str, int]] = []
    off_a = subs.add(lambda v: got.append(("a", v)))
    subs.add(lambda v: got.append(("b", v)))
    subs.publish(1)
    off_a()
    off_a()  # idempotent
    subs.publish(2)
    assert got == [("a", 1), ("b", 1), ("b", 2)]


def test_a_raising_subscriber_reaches_the_publisher_unless_isolated() -> None:
    def boom(_: int) -> None:
        raise RuntimeError("broken subscriber")

    plain: Subscribers[int] = Subscribers()
    plain.add(boom)
    with pytest.raises(RuntimeError, match="broken"):
        plain.publish(0)

    isolated: Subscribers[int] = Subscribers(isolate=True)
    got: list[int] = []
    isolated.add(boom)
    isolated.add(got.append)
    isolated.publish(3)
    assert got == [3]


def test_a_subscriber_may_unsubscribe_while_being_called() -> None:
    subs: Subscribers[int] = Subscribers()
    got: list[int] = []
    off: list = []

    def once(v: int) -> None:
        got.append(v)
        off[0]()

    off.append(subs.add(once))
    subs.publish(1)
    subs.publish(2)
    assert got == [1]
