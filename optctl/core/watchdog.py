"""Input-age checks the nodes share: how old is the newest *usable* message on a topic?

The age of a message is taken from the older of its arrival time (``Subscription.last_time``,
set by the bus from the executor clock) and its own ``stamp``, so a late-delivered scan is
as old as its measurement, not as its delivery. A message the ``valid`` test refuses (a NaN
pose, a scan of NaN) does not refresh the input. An input is watched only once something
has arrived with a clock (``last_time`` set): a sensor that is not part of this run, or a
test bus without a clock, never trips the watchdog; a source that stops after having
spoken does.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from optctl.core.bus import Subscription


@dataclass
class InputWatch:
    """One watched subscription and its timeout."""

    sub: Subscription
    timeout_s: float
    valid: Callable[[Any], bool] | None = None
    fresh_time: float | None = None  # clock time of the newest usable data
    _seen: int = 0  # deliveries looked at

    def age(self, now: float) -> float | None:
        """Seconds since the newest usable data; None while not watched (see module doc)."""
        sub = self.sub
        if sub.last_time is None:
            return None
        if sub.received != self._seen:
            self._seen = sub.received
            message = sub.last
            if self.valid is None or self.valid(message):
                t = sub.last_time
                stamp = getattr(message, "stamp", None)
                if isinstance(stamp, (int, float)) and math.isfinite(stamp):
                    t = min(t, float(stamp))
                self.fresh_time = t
        return math.inf if self.fresh_time is None else now - self.fresh_time

    def stale(self, now: float) -> bool:
        age = self.age(now)
        return age is not None and age > self.timeout_s


@dataclass
class Watchdog:
    """Named inputs; ``stale(now)`` gives the first stale one's name (declaration order)."""

    watches: dict[str, InputWatch] = field(default_factory=dict)
    trips: dict[str, int] = field(default_factory=dict)
    current: str | None = None

    def watch(self, name: str, sub: Subscription, timeout_s: float,
              valid: Callable[[Any], bool] | None = None) -> None:
        self.watches[name] = InputWatch(sub, timeout_s, valid)
        self.trips[name] = 0

    def stale(self, now: float) -> str | None:
        """The first stale input (every input's age is refreshed); counts new trips."""
        found = None
        for name, watch in self.watches.items():
            if watch.stale(now) and found is None:
                found = name
        if found is not None and found != self.current:
            self.trips[found] += 1
        self.current = found
        return found
