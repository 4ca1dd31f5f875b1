"""The desired-path crawler (``path_list`` + ``speed_nominal`` -> ``crawler_des_state``).

Newman's crawler: lsegDes grows by speedNominal·dt; past a segment's end the leftover goes
on into the next segment; the desired pose comes straight from the distance along the
segment (:func:`planning.segments.pose_at`), so there is no integration drift; at the path's
end it holds the final pose. A path that replaces the current one mid-segment is entered at
its point nearest the current desired pose, so the desired state never jumps; one the
planner made from the robot's pose (``PathList.from_robot``: the robot was held back out of
the desired pose's reach) is entered at its start, where the robot is.

Leftover distance is carried between lines and arcs (both metres); into or out of a spin
(radians) it is dropped, since the speed profile comes to rest there and any leftover is
only the last step's integration slop. A segment whose end is within ``snap_tolerance`` is
left when the speed is zero, so a profile that stops a hair short never stalls the crawler.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from optctl.core.config import param
from optctl.core.messages import CrawlerState, PathList, PathSegment, SegType, SpeedNominal
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from planning import segments as geometry


@dataclass(frozen=True)
class CrawlerParams:
    rate_hz: float = param(50.0, lo=10.0, hi=1000.0)
    snap_tolerance: float = param(1e-4, lo=0.0, hi=0.1,
                                  doc="m (rad on spins): at rest this close to a segment's "
                                      "end, go on to the next")
    max_step_s: float = param(0.2, lo=0.001, hi=10.0, open_lo=True,
                              doc="longest time step integrated at once (a stalled clock "
                                  "must not fling the desired pose ahead)")


class Crawler:
    """The crawler's state machine, without the bus."""

    def __init__(self, snap_tolerance: float = 1e-4):
        self.snap_tolerance = snap_tolerance
        self.segments: tuple[PathSegment, ...] = ()
        self.path_id = -1
        self.seg_index = 0
        self.lseg = 0.0
        self.done = True

    def set_path(self, segments: Sequence[PathSegment], path_id: int,
                 from_start: bool = False) -> None:
        """Follow ``segments`` from the point nearest the current desired pose, or from
        their start (the first path, or ``from_start``: one planned from the robot)."""
        segments = tuple(segments)
        if not segments:
            raise ValueError("an empty path cannot be followed")
        if self.segments and not from_start:
            x, y, psi = self.pose()
            self.seg_index, self.lseg = geometry.nearest_location(segments, x, y, psi)
        else:
            self.seg_index, self.lseg = 0, 0.0
        self.segments = segments
        self.path_id = path_id
        self.done = False
        self._settle(0.0)

    def advance(self, distance: float, speed: float) -> None:
        """Move ``distance`` along the path (metres, radians on spins)."""
        if not self.segments or self.done:
            return
        self.lseg += max(distance, 0.0)
        self._settle(speed)

    def _settle(self, speed: float) -> None:
        segs = self.segments
        while True:
            seg = segs[self.seg_index]
            last = self.seg_index == len(segs) - 1
            over = self.lseg - seg.length
            at_end = over >= 0 or (speed == 0 and -over <= self.snap_tolerance)
            if not at_end:
                return
            if last:
                self.lseg = seg.length
                self.done = True
                return
            nxt = segs[self.seg_index + 1]
            rest = geometry.motion_kind(seg) != geometry.motion_kind(nxt)  # spin, reverse
            self.seg_index += 1
            self.lseg = 0.0 if rest else max(over, 0.0)

    def pose(self) -> tuple[float, float, float]:
        seg = self.segments[self.seg_index]
        return tuple(float(v) for v in geometry.pose_at(seg, self.lseg))

    def remaining_m(self) -> float:
        segs = self.segments
        here = geometry.travel_m(segs[self.seg_index])
        ahead = here - (self.lseg if segs[self.seg_index].seg_type != SegType.SPIN_IN_PLACE
                        else 0.0)
        return max(ahead, 0.0) + geometry.path_length_m(segs[self.seg_index + 1:])

    def state(self, stamp: float, speed: float) -> CrawlerState:
        seg = self.segments[self.seg_index]
        x, y, psi = self.pose()
        return CrawlerState(stamp, self.path_id, self.seg_index, self.lseg, x, y, psi,
                            float(geometry.curvature_at(seg, self.lseg)), seg.seg_type,
                            0.0 if self.done else speed, self.done, self.remaining_m())


class PathCrawler(Node):
    """The crawler node at ``rate_hz`` (50 Hz default)."""

    def __init__(self, params: CrawlerParams, profile: RobotProfile, *,
                 path_topic: str = "path_list", speed_topic: str = "speed_nominal",
                 state_topic: str = "crawler_des_state", name: str = "crawler"):
        super().__init__(name, params.rate_hz)
        self.params = params
        self.profile = profile
        self.path_in = self.subscribe(path_topic, PathList, depth=4)
        self.speed_in = self.subscribe(speed_topic, SpeedNominal)
        self.state_out = self.advertise(state_topic, CrawlerState)
        self.core = Crawler(params.snap_tolerance)
        self.rejected = {"path": 0, "empty_path": 0, "speed": 0, "time": 0}
        self.last_error = ""
        self._last_now: float | None = None

    def step(self, now: float) -> None:
        for message in self.path_in.take():
            self._new_path(message)
        if self._last_now is not None and now < self._last_now:
            self.rejected["time"] += 1
            return
        dt = 0.0 if self._last_now is None else min(now - self._last_now,
                                                   self.params.max_step_s)
        self._last_now = now
        speed = self._speed()
        if not self.core.segments:
            return
        self.core.advance(speed * dt, speed)
        self.state_out.publish(self.core.state(now, speed))

    def _speed(self) -> float:
        message: SpeedNominal | None = self.speed_in.latest()
        if message is None:
            return 0.0
        if not math.isfinite(message.speed) or message.speed < 0:
            self.rejected["speed"] += 1
            return 0.0
        return float(message.speed)

    def _new_path(self, message: PathList) -> None:
        segments, reason, why = geometry.accept(message)
        if segments is None:
            self.rejected[reason] += 1
            self.last_error = why
            return
        self.core.set_path(segments, message.path_id, from_start=message.from_robot)
