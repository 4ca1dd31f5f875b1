"""In-process topics: publish by reference, keep-last queues, latched last values.

A publish appends the message to every subscription's bounded deque (the oldest is dropped
when full) and wakes the subscribing node's executor. Latched topics keep their last message
and hand it to subscribers that join later, as ROS 2 "transient local" durability does for
maps. ``deque.append`` and ``popleft`` are atomic in CPython, so the same bus serves the
single-threaded simulated executor and the thread-per-node real-time executor.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any


class Subscription:
    """A node's inbox for one topic."""

    __slots__ = ("topic", "queue", "last", "received", "dropped", "_wake", "last_time")

    def __init__(self, topic: str, depth: int = 1):
        if depth < 1:
            raise ValueError(f"subscription depth must be >= 1, got {depth}")
        self.topic = topic
        self.queue: deque = deque(maxlen=depth)
        self.last: Any = None  # the newest message ever received, kept after take()
        self.last_time: float | None = None  # clock time the newest message arrived
        self.received = 0
        self.dropped = 0
        self._wake: Callable[[], None] | None = None

    def deliver(self, message: Any, now: float | None = None) -> None:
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
        self.counts: dict[str, int] = {}
        self.clock = clock

    def declare_latched(self, topic: str) -> None:
        self._latched_topics.add(topic)

    def subscribe(self, topic: str, depth: int = 1) -> Subscription:
        return self.attach(Subscription(topic, depth))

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
        """Call ``callback(topic, message)`` on every publish to any topic (a recorder)."""
        self._taps.append(callback)

    def publish(self, topic: str, message: Any) -> None:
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
