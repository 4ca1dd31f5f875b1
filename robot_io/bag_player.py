"""Playing a recorded bag back onto the bus, in simulated or real time.

A :class:`BagPlayer` is a driver node: at each step it publishes every recorded message
whose stamp is due, on the topic it was recorded on. Nodes downstream cannot tell a
replay from the run that was recorded: a map recorded as keyframes and tiles is played as
the run published it, the full grid at every keyframe and the mapper's tiles between
(:func:`robot_io.recording.live_messages`).
"""

from __future__ import annotations

from collections.abc import Iterable

from optctl.core.node import Node
from robot_io.recording import UPDATES_SUFFIX, live_messages


class BagPlayer(Node):
    def __init__(self, bag: str, topics: Iterable[str], *, rate_hz: float = 1000.0,
                 name: str = "bag_player"):
        super().__init__(name, rate_hz=rate_hz)
        self.topics = tuple(sorted(t.lstrip("/") for t in topics))
        self._outputs = {t: self.advertise(t, object, latched=t.startswith("cspace/")
                                           and not t.endswith(UPDATES_SUFFIX))
                         for t in self.topics}
        self._messages = live_messages(bag, self.topics) if self.topics else iter(())
        self._pending = next(self._messages, None)
        self.played: dict[str, int] = {}
        self.done = self._pending is None

    def step(self, now: float) -> None:
        while self._pending is not None and self._pending[1] <= now + 1e-9:
            topic, _, message = self._pending
            self._outputs[topic].publish(message)
            self.played[topic] = self.played.get(topic, 0) + 1
            self._pending = next(self._messages, None)
        self.done = self._pending is None
