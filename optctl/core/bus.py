"""In-process topics: publish by reference, keep-last queues, latched last values.

A publish appends the message to every subscription's bounded deque (the oldest is dropped
when full) and wakes the subscribing node's executor. Latched topics keep their last message
and hand it to subscribers that join later, as ROS 2 "transient local" durability does for
maps. ``deque.append`` and ``popleft`` are atomic in CPython, so the same bus serves the
single-threaded simulated executor and the thread-per-node real-time executor.

Ports are typed: a subscription declares the message class it takes, and a message of any
other class is refused at delivery and counted in :attr:`Subscription.rejected` (never
queued, never latched for it). Taps (:meth:`Bus.add_tap`) are the one documented way to
come between a publisher and the subscribers of a topic (fault injection): a tap sees each
message first and returns it, an altered copy, or None to drop it (a delay is a drop now and
``publish(..., taps=False)`` later).
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable
from typing import Any

log = logging.getLogger("optctl.bus")

#: what a port's declared message type may be: a class or a tuple of classes (``object``:
#: any message, for generic nodes such as bridges, recorders and bag players)
MessageType = type | tuple[type, ...]


def type_name(kind: MessageType) -> str:
    if isinstance(kind, tuple):
        return " | ".join(k.__name__ for k in kind)
    return kind.__name__


class Subscription:
    """A node's inbox for one topic, taking messages of one declared type."""

    __slots__ = ("topic", "type", "queue", "last", "received", "dropped", "rejected",
                 "_wake", "last_time")

    def __init__(self, topic: str, kind: MessageType = object, depth: int = 1):
        if depth < 1:
            raise ValueError(f"subscription depth must be >= 1, got {depth}")
        if not (isinstance(kind, type) or (isinstance(kind, tuple) and kind and all(
                isinstance(k, type) for k in kind))):
            raise TypeError(f"subscription to {topic!r}: message type must be a class or a "
                            f"tuple of classes, got {kind!r}")
        self.topic = topic
        self.type = kind
        self.queue: deque = deque(maxlen=depth)
        self.last: Any = None  # the newest message ever received, kept after take()
        self.last_time: float | None = None  # clock time the newest message arrived
        self.received = 0
        self.dropped = 0
        self.rejected = 0  # messages refused for being of another type than declared
        self._wake: Callable[[], None] | None = None

    def set_wake(self, callback: Callable[[], None] | None) -> None:
        """Call ``callback()`` after every delivery (an executor waking the node)."""
        self._wake = callback

    def deliver(self, message: Any, now: float | None = None) -> None:
        if not isinstance(message, self.type):
            self.rejected += 1
            if self.rejected == 1:
                log.warning("topic %s: refused a %s (the subscription takes %s)", self.topic,
                            type(message).__name__, type_name(self.type))
            return
        if len(self.queue) == self.queue.maxlen:
            self.dropped += 1
        self.queue.append(message)
        self.last = message
        self.last_time = now
        self.received += 1
        if self._wake is not None:
            self._wake()

    def take(self) -> list:
        """All pending messages, oldest first; the queue is left empty."""
        out = []
        queue = self.queue
        while queue:
            out.append(queue.popleft())
        return out

    def latest(self) -> Any:
        """The newest message received (None before the first), pending or not."""
        return self.last

    def __len__(self) -> int:
        return len(self.queue)


class Bus:
    """Topic name -> subscriptions. One bus per run (or per test)."""

    def __init__(self, clock: Callable[[], float] | None = None):
        self._subscriptions: dict[str, list[Subscription]] = {}
        self._callbacks: dict[str, list[Callable[[Any], None]]] = {}
        self._latched: dict[str, Any] = {}
        self._latched_topics: set[str] = set()
        self._taps: list[Callable[[str, Any], None]] = []
        self._topic_taps: dict[str, list[Callable[[Any], Any]]] = {}
        self.counts: dict[str, int] = {}
        self.clock = clock

    def declare_latched(self, topic: str) -> None:
        self._latched_topics.add(topic)

    def subscribe(self, topic: str, kind: MessageType = object, depth: int = 1
                  ) -> Subscription:
        return self.attach(Subscription(topic, kind, depth))

    def attach(self, sub: Subscription) -> Subscription:
        """Connect a subscription a node declared before it knew its bus."""
        self._subscriptions.setdefault(sub.topic, []).append(sub)
        if sub.topic in self._latched:
            sub.deliver(self._latched[sub.topic], self.clock() if self.clock else None)
        return sub

    def on(self, topic: str, callback: Callable[[Any], None]) -> None:
        """Call ``callback(message)`` synchronously on every publish (recorders, views)."""
        self._callbacks.setdefault(topic, []).append(callback)
        if topic in self._latched:
            callback(self._latched[topic])

    def tap(self, callback: Callable[[str, Any], None]) -> None:
        """Call ``callback(topic, message)`` on every publish to any topic (a recorder).

        An observer only; to change what subscribers get, see :meth:`add_tap`."""
        self._taps.append(callback)

    def add_tap(self, topic: str, tap: Callable[[Any], Any]) -> Callable[[], None]:
        """Put ``tap`` between the publishers of ``topic`` and everything downstream.

        On each publish ``tap(message)`` runs first and returns the message to pass on (the
        same one or an altered copy) or None to drop it: a dropped message is not counted,
        latched, delivered, nor seen by observers. Taps on one topic run in the order they
        were added. To delay a message, drop it and later ``publish(topic, message,
        taps=False)``. Returns a function that removes the tap.
        """
        taps = self._topic_taps.setdefault(topic, [])
        taps.append(tap)

        def remove() -> None:
            if tap in taps:
                taps.remove(tap)

        return remove

    def publish(self, topic: str, message: Any, *, taps: bool = True) -> None:
        """Hand ``message`` to the subscribers and observers of ``topic``, after its taps
        (``taps=False``: past them, for a message a tap held back)."""
        if taps and topic in self._topic_taps:
            for tap in self._topic_taps[topic]:
                message = tap(message)
                if message is None:
                    return
        if topic in self._latched_topics:
            self._latched[topic] = message
        self.counts[topic] = self.counts.get(topic, 0) + 1
        now = self.clock() if self.clock else None
        for sub in self._subscriptions.get(topic, ()):
            sub.deliver(message, now)
        for callback in self._callbacks.get(topic, ()):
            callback(message)
        for tap in self._taps:
            tap(topic, message)

    def topics(self) -> list[str]:
        return sorted(set(self._subscriptions) | set(self.counts))
