"""Playing a recorded bag back onto the bus, in simulated or real time.

A :class:`BagPlayer` is a driver node that publishes each recorded message on the topic it
was recorded on, at its stamp. Nodes downstream cannot tell a replay from the run that was
recorded: a map recorded as keyframes and tiles is played as the run published it, the full
grid at every keyframe and the mapper's tiles between
(:func:`robot_io.recording.live_messages`); under the simulated-time executor every message
arrives at the very instant it was published and, as live, one publisher's messages at a
time (a scan and a pose of one instant are two deliveries, so a message-driven node is
stepped, and may publish, between them).
"""

from __future__ import annotations

import math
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

    def next_step_s(self) -> float:
        """The next message's stamp (inf after the last): the simulated-time executor steps
        the player at each recorded instant, not on its rate's grid, which would deliver
        late and so step the nodes fed at other times than the recorded run did."""
        return math.inf if self._pending is None else self._pending[1]

    def step(self, now: float) -> None:
        """Publish the next delivery that is due: the recorded run of messages on one topic
        at one stamp, as one node's step published them (the bag does not name publishers)."""
        if self._pending is not None and self._pending[1] <= now + 1e-9:
            topic, stamp, _ = self._pending
            while (self._pending is not None and self._pending[0] == topic
                   and self._pending[1] == stamp):
                self._outputs[topic].publish(self._pending[2])
                self.played[topic] = self.played.get(topic, 0) + 1
                self._pending = next(self._messages, None)
        self.done = self._pending is None
