"""The node: a small declared thing that an executor runs (after Drake's systems).

A node's constructor declares its inputs (``self.subscribe(topic, MessageType)``), its
outputs (``self.advertise(topic, MessageType)``) and its rate (``rate_hz``; None means "step
on every message"). Ports are typed: an input refuses (and counts, see
:attr:`Node.rejected_inputs`) a message of another type, so a node's logic never checks
types; an output raises :class:`TypeError` when its own node publishes the wrong type.
``object`` declares a port of any type (bridges, bag players).
``step(now)`` holds the logic. The executor, not the node, owns threads and clocks, so a
unit test builds a node, binds it to a :class:`~optctl.bus.Bus`, publishes inputs and calls
``step`` directly.
"""

from __future__ import annotations

from typing import Any

from optctl.core.bus import Bus, MessageType, Subscription, type_name


class Output:
    """A declared publication of one message type; ``publish`` goes to the bus the node is
    bound to."""

    __slots__ = ("topic", "type", "latched", "_bus", "count")

    def __init__(self, topic: str, kind: MessageType, latched: bool = False):
        self.topic = topic
        self.type = kind
        self.latched = latched
        self._bus: Bus | None = None
        self.count = 0

    def bind(self, bus: Bus) -> None:
        self._bus = bus

    def publish(self, message: Any) -> None:
        if self._bus is None:
            raise RuntimeError(f"output {self.topic!r} published before its node was bound")
        if not isinstance(message, self.type):
            raise TypeError(f"output {self.topic!r} takes {type_name(self.type)}, not "
                            f"{type(message).__name__}")
        self.count += 1
        self._bus.publish(self.topic, message)


class Node:
    """Base class of every node in the graph."""

    #: a node whose ``step`` blocks on a device (a driver); the real-time executor gives it
    #: a thread that calls ``step`` back to back instead of on a timer.
    blocking: bool = False

    def __init__(self, name: str, rate_hz: float | None = None):
        if rate_hz is not None and not rate_hz > 0:
            raise ValueError(f"node {name!r}: rate must be > 0 Hz, got {rate_hz}")
        self.name = name
        self.rate_hz = rate_hz
        self.inputs: dict[str, Subscription] = {}
        self.outputs: dict[str, Output] = {}
        self.bus: Bus | None = None

    # -- declarations (constructor only) --------------------------------------------------
    def subscribe(self, topic: str, kind: MessageType, depth: int = 1) -> Subscription:
        """An input taking messages of class ``kind`` (a tuple: any of them)."""
        sub = Subscription(topic, kind, depth)
        self.inputs[topic] = sub
        return sub

    def advertise(self, topic: str, kind: MessageType, latched: bool = False) -> Output:
        """An output of messages of class ``kind``; ``latched`` keeps the last for late
        subscribers."""
        if not isinstance(kind, (type, tuple)):
            raise TypeError(f"output {topic!r}: message type must be a class, got {kind!r}")
        out = Output(topic, kind, latched)
        self.outputs[topic] = out
        return out

    @property
    def rejected_inputs(self) -> dict[str, int]:
        """Messages refused per input topic for being of another type (only nonzero)."""
        return {t: s.rejected for t, s in self.inputs.items() if s.rejected}

    # -- wiring ---------------------------------------------------------------------------
    def bind(self, bus: Bus) -> Node:
        self.bus = bus
        for out in self.outputs.values():
            if out.latched:
                bus.declare_latched(out.topic)
            out.bind(bus)
        for sub in self.inputs.values():
            bus.attach(sub)
        return self

    # -- behaviour ------------------------------------------------------------------------
    def step(self, now: float) -> None:
        """One activation at clock time ``now`` (seconds)."""
        raise NotImplementedError

    def next_step_s(self) -> float | None:
        """When the simulated-time executor steps this node next: None (the default) at
        ``rate_hz``; a node whose steps follow recorded stamps (a bag player) names the
        next one, which may be the current instant (inf: no further step). The real-time
        executor always steps at the rate."""
        return None

    def restart(self) -> None:
        """Called by the real-time executor after ``step`` raised; reset transient state."""

    def close(self) -> None:
        """Release devices and files; called once when the run ends."""

    def input_age(self, topic: str, now: float) -> float:
        """Seconds since a message last arrived on ``topic`` (inf before the first)."""
        sub = self.inputs[topic]
        return float("inf") if sub.last_time is None else now - sub.last_time

    def __repr__(self) -> str:
        rate = "on message" if self.rate_hz is None else f"{self.rate_hz:g} Hz"
        return f"<{type(self).__name__} {self.name!r} {rate}>"
