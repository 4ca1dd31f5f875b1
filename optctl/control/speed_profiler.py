"""The speed profiler (``crawler_des_state`` + ``path_list`` + ``cspace/*`` ->
``speed_nominal``).

Offline, once per path, :func:`optctl.profile.plan` gives the time-optimal limit curve
(backward pass only: what each point allows, braking for the caps ahead included; the final
stop of each motion is left to ruckig's position target). Online, at
50 Hz, ruckig turns it into a jerk-limited speed: its position is the crawler's distance
along the current motion (a run of lines and arcs, or a spin), its target that motion's
end at rest, its velocity limit the lowest point of the limit curve over the next stretch
the robot needs to build up full braking (so jerk-limited braking still meets every cap).

It looks ahead along the path, at least the jerk-limited braking distance plus a margin, in
the fused C-space maps with the robot's real footprint; the changed tiles a mapper sends
between its full maps (``<map>/updates``) are applied at once, so an obstacle that appears
is seen within one tile period, not one full-map period. When the path is blocked, ruckig's
target moves to ``margin`` before the first blocked pose; when that is already behind, it
brakes as hard as the limits allow. When the path clears, the target goes back to the end.
A new path restarts from the current speed and acceleration. The profile uses
``authority_fraction`` of the robot's acceleration limits, so the steering controller (whose
commands obey the full limits) can still catch up with a lagging robot.

A watchdog (:mod:`optctl.watchdog`) knows the age of every input: no valid pose for
``pose_timeout_s``, no usable scan for ``scan_timeout_s``, a C-space map silent for
``map_timeout_s`` or no crawler state (the path in execution) for ``state_timeout_s``
makes it brake to rest as an obstacle behind the robot would (ruckig to zero within the
deceleration and jerk limits, never a step), with ``stop_reason`` and status state
``stale_<input>``; it drives on once the data is fresh again.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import ruckig

from optctl.control.speed_plan import Limits, Plan, braking_distance, plan
from optctl.core.config import param
from optctl.core.messages import (
    CrawlerState,
    CSpaceGrid,
    PathList,
    PathSegment,
    SegType,
    SpeedNominal,
    Status,
)
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from optctl.core.watchdog import Watchdog
from perception.fusion import MapFusion
from planning import segments as geometry
from planning.footprint import FootprintChecker


@dataclass(frozen=True)
class SpeedProfilerParams:
    rate_hz: float = param(50.0, lo=1.0, hi=1000.0)
    obstacle_margin_m: float = param(0.3, lo=0.0, hi=100.0,
                                     doc="stop this far (along the path) before the first "
                                         "pose whose footprint is blocked")
    lookahead_extra_m: float = param(0.5, lo=0.0, hi=100.0,
                                     doc="look ahead braking distance + margin + this")
    blocked_cost: int = param(100, lo=1, hi=100, doc="C-space cost under the footprint "
                                                     "that blocks the path")
    unknown_cost: int = param(0, lo=0, hi=100, doc="cost of unknown cells (0: free)")
    status_every: int = param(10, lo=1, hi=100000, doc="publish status every N steps")
    authority_fraction: float = param(0.9, lo=0.1, hi=1.0,
                                      doc="share of the robot's acceleration limits the "
                                          "profile uses; the rest is the steering "
                                          "controller's room to correct errors")
    pose_timeout_s: float = param(0.1, lo=0.001, hi=10.0,
                                  doc="watchdog: no valid pose for this long schedules a "
                                      "controlled stop (state stale_pose)")
    scan_timeout_s: float = param(0.2, lo=0.001, hi=10.0,
                                  doc="watchdog: no usable scan for this long: stop")
    map_timeout_s: float = param(1.5, lo=0.001, hi=100.0,
                                 doc="watchdog: a C-space map silent this long: stop "
                                     "(full maps come at full_map_rate_hz)")
    state_timeout_s: float = param(0.1, lo=0.001, hi=10.0,
                                   doc="watchdog: no crawler state (the path being "
                                       "executed) for this long: stop")
    max_following_error_m: float = param(1.0, lo=0.01, hi=100.0,
                                         doc="the desired pose is braked to rest while the "
                                             "robot is further than this from it (held by "
                                             "the collision guard, stalled, pushed)")
    min_valid_beams: float = param(0.5, lo=0.0, hi=1.0,
                                   doc="a scan with a smaller share of non-NaN ranges "
                                       "does not count as fresh")


CSPACE_TOPICS = ("cspace/lidar", "cspace/sonar", "cspace/vision")


class SpeedFollower:
    """Ruckig following a profile along one path; no bus, no maps (those come as inputs)."""

    RESYNC_M = 0.05

    def __init__(self, limits: Limits, dt_s: float):
        self._ruckig_mod = ruckig
        self.limits = limits
        self.dt_s = dt_s
        self.otg = ruckig.Ruckig(1, dt_s)
        self.inp = ruckig.InputParameter(1)
        self.out = ruckig.OutputParameter(1)
        self.inp.target_acceleration = [0.0]
        self.segments: tuple[PathSegment, ...] = ()
        self.plan: Plan | None = None
        self.speed = 0.0
        self.accel = 0.0
        self.position = 0.0  # ruckig's own position on the current motion
        self._motion: tuple[int, int] | None = None  # (path generation, motion index)
        self._generation = 0
        self._was_spin: bool | None = None
        self.errors = 0

    def set_path(self, segments: Sequence[PathSegment]) -> None:
        """A new path; the current speed and acceleration carry over."""
        self.segments = tuple(segments)
        self.plan = plan(self.segments, self.limits, start_speed=None, rest_at_end=False)
        self._generation += 1

    def locate(self, seg_index: int, lseg: float) -> tuple[int, float]:
        """(motion index, local position) of a crawler position."""
        k, offset = self.plan.motion_of(seg_index)
        return k, offset + lseg

    def step(self, motion: int, position: float, stop_at: float | None = None
             ) -> tuple[float, float]:
        """One period: the new (speed, accel) given the crawler's position on ``motion``.

        ruckig runs on its own state, so its output stays jerk-limited; it takes the
        crawler's position on a new path or motion, at rest (a stop a hair short of the end
        is finished), and when the two drift apart by more than ``RESYNC_M``.
        ``stop_at`` (local position) replaces the motion's end as the place to rest.
        """
        m = self.plan.motions[motion]
        if self._was_spin is not None and m.is_spin != self._was_spin:
            self.speed = self.accel = 0.0  # m/s <-> rad/s: the profile rested here
        self._was_spin = m.is_spin
        key = (self._generation, motion)
        at_rest = self.speed == 0.0 and self.accel == 0.0
        if key != self._motion or at_rest or abs(position - self.position) > self.RESYNC_M:
            self.position = position
        self._motion = key
        position = self.position
        lim = self.limits
        if m.is_spin:
            jerk = lim.spin_jerk_radps3
            accel = decel = lim.max_spin_accel_radps2
        else:
            _, accel, decel = m.limits_at(position)
            jerk = lim.max_jerk_mps3
        v = max(self.speed, 0.0)
        # far enough ahead that braking can build up before the limit curve drops
        window = v * (2.0 * decel / jerk + 2.0 * self.dt_s) + 1e-3
        v_max = max(m.min_speed_ahead(position, window), 1e-3)
        target = m.length if stop_at is None else min(stop_at, m.length)
        inp, out = self.inp, self.out
        inp.current_position = [position]
        inp.current_velocity = [v]
        inp.current_acceleration = [self.accel]
        inp.max_jerk = [jerk]
        inp.max_acceleration = [accel]
        inp.min_acceleration = [-decel]
        if target <= position:
            # already at (or past) the place to rest: stop as quickly as the limits allow
            inp.control_interface = self._ruckig_mod.ControlInterface.Velocity
            inp.target_velocity = [0.0]
            inp.max_velocity = [max(v, v_max)]
        else:
            inp.control_interface = self._ruckig_mod.ControlInterface.Position
            inp.target_position = [target]
            inp.target_velocity = [0.0]
            inp.max_velocity = [v_max]
        result = self.otg.update(inp, out)
        if result.value < 0:  # an invalid input: brake at the limit instead
            self.errors += 1
            new_v = max(v - decel * self.dt_s, 0.0)
            self.speed, self.accel = new_v, (new_v - v) / self.dt_s
            self.position += 0.5 * (v + new_v) * self.dt_s
        else:
            self.speed = max(float(out.new_velocity[0]), 0.0)
            self.accel = float(out.new_acceleration[0])
            self.position = float(out.new_position[0])
            if self.speed < 1e-9 and abs(self.accel) < 1e-9:
                self.speed = self.accel = 0.0
        return self.speed, self.accel


class PathChecker:
    """First blocked place along a stretch of path, with the robot's real footprint.

    The check is the planner's own (:class:`planning.footprint.FootprintChecker`), so the
    profiler never stops for a place the planner considers free, or the reverse.
    """

    def __init__(self, profile: RobotProfile, blocked_cost: int, unknown_cost: int):
        self.footprint = FootprintChecker.from_profile(
            profile, lethal_cost=blocked_cost, unknown_is_free=unknown_cost < blocked_cost)
        self.radius = self.footprint.circumscribed_radius_m

    def first_blocked(self, grid: CSpaceGrid, segments: Sequence[PathSegment],
                      pieces: Sequence[tuple[int, float, float, float]]) -> float | None:
        """Local position of the first blocked pose over ``pieces``, None if all clear.

        ``pieces`` are (segment index, s from, s to, local position of s = 0) in order,
        the first starting where the robot is meant to be.
        """
        step = grid.resolution_m / 2  # the checker's spacing for a continuous motion
        for k, (index, s_from, s_to, base) in enumerate(pieces):
            seg = segments[index]
            if s_to < s_from:
                continue
            scale = self.radius if seg.seg_type == SegType.SPIN_IN_PLACE else 1.0
            n = max(1, math.ceil((s_to - s_from) * scale / step))
            s = np.linspace(s_from, s_to, n + 1)
            poses = np.column_stack(geometry.pose_at(seg, s))
            hit = np.flatnonzero(self.footprint.hits(grid, poses, first_only=True,
                                                     from_robot=k == 0))
            if hit.size:
                return base + float(s[hit[0]])
        return None


class SpeedProfiler(Node):
    """The profiler node; publishes ``speed_nominal`` and ``speed_profiler/status``."""

    def __init__(self, params: SpeedProfilerParams, profile: RobotProfile, *,
                 state_topic: str = "crawler_des_state", path_topic: str = "path_list",
                 cspace_topics: Sequence[str] = CSPACE_TOPICS,
                 speed_topic: str = "speed_nominal",
                 status_topic: str = "speed_profiler/status", name: str = "speed_profiler",
                 pose_topic: str = "pose_actual", scan_topic: str = "scan"):
        super().__init__(name, params.rate_hz)
        self.params = params
        self.profile = profile
        self.limits = Limits.from_robot(profile).scaled(params.authority_fraction)
        self.state_in = self.subscribe(state_topic)
        self.path_in = self.subscribe(path_topic, depth=4)
        self.maps_in = [self.subscribe(t) for t in cspace_topics]
        self.tiles_in = [self.subscribe(t + "/updates", depth=256) for t in cspace_topics]
        self._maps: list[CSpaceGrid | None] = [None] * len(self.maps_in)
        self._full: list[CSpaceGrid | None] = [None] * len(self.maps_in)
        self.fusion = MapFusion(unknown_cost=-1)
        self.speed_out = self.advertise(speed_topic)
        self.status_out = self.advertise(status_topic)
        self.follower = SpeedFollower(self.limits, 1.0 / params.rate_hz)
        self.checker = PathChecker(profile, params.blocked_cost, params.unknown_cost)
        self.path_id = -1
        self.rejected = {"path": 0, "empty_path": 0, "state": 0}
        self.stops = 0
        self.blocked = False
        self.blocked_at: float | None = None
        self.last_error = ""
        self._steps = 0
        self.watchdog = Watchdog()
        self.pose_in = self.subscribe(pose_topic)
        self.watchdog.watch("pose", self.pose_in, params.pose_timeout_s,
                            lambda m: m.is_finite)
        self.watchdog.watch("scan", self.subscribe(scan_topic), params.scan_timeout_s,
                            self._usable_scan)
        self.watchdog.watch("state", self.state_in, params.state_timeout_s)
        for topic, sub in zip(cspace_topics, self.maps_in, strict=True):
            self.watchdog.watch("map_" + topic.rsplit("/", 1)[-1], sub, params.map_timeout_s)
        self.stale: str | None = None

    def _usable_scan(self, scan) -> bool:
        n = len(scan.ranges)
        return n > 0 and np.count_nonzero(~np.isnan(scan.ranges)) >= \
            self.params.min_valid_beams * n

    def step(self, now: float) -> None:
        for message in self.path_in.take():
            self._new_path(message)
        stale = self.watchdog.stale(now)
        changed = stale != self.stale
        self.stale = stale
        state: CrawlerState | None = self.state_in.latest()
        if self.follower.plan is None or state is None:
            return
        located = self._locate(state)
        if located is None:
            return
        motion, position = located
        stop_at = self._check_maps(motion, position)
        if stop_at is not None and not self.blocked:
            self.stops += 1
        self.blocked = stop_at is not None
        self.blocked_at = stop_at
        behind = self._robot_behind(state)
        if stale is not None or behind:
            stop_at = -math.inf  # brake now, within the limits, as for a close obstacle
        # at the path's end too: ruckig finishes its last jerk-limited ramp to rest
        speed, accel = self.follower.step(motion, position, stop_at)
        reason = (f"stale_{stale}" if stale else "obstacle" if self.blocked
                  else "robot_behind" if behind else "done" if state.done else "")
        self.speed_out.publish(SpeedNominal(now, self.path_id, speed, accel, reason))
        self._steps += 1
        if changed or self._steps % self.params.status_every == 0:
            self._publish_status(now, state)

    def _robot_behind(self, state: CrawlerState) -> bool:
        """Is the robot further from the desired pose than it may fall behind? (Held by
        the collision guard, stalled or pushed: the desired pose must not run away.)"""
        pose = self.pose_in.latest()
        if pose is None or not pose.is_finite:
            return False
        return math.hypot(pose.x - state.x_des, pose.y - state.y_des) > \
            self.params.max_following_error_m

    def _locate(self, state: CrawlerState) -> tuple[int, float] | None:
        if not all(math.isfinite(v) for v in (state.lseg_des, state.x_des, state.y_des,
                                                 state.psi_des)):
            self.rejected["state"] += 1
            return None
        segments = self.follower.segments
        if state.path_id == self.path_id and 0 <= state.seg_index < len(segments):
            return self.follower.locate(state.seg_index, state.lseg_des)
        # the crawler has not switched to our path yet: where it will enter it
        index, s = geometry.nearest_location(segments, state.x_des, state.y_des,
                                             state.psi_des)
        return self.follower.locate(index, s)

    def _current_maps(self) -> list[CSpaceGrid | None]:
        """Each source's newest full map with the tiles sent since applied."""
        for i, (full_in, tiles_in) in enumerate(zip(self.maps_in, self.tiles_in, strict=True)):
            full: CSpaceGrid | None = full_in.latest()
            tiles = tiles_in.take()
            if full is None:
                continue
            current = self._maps[i]
            if full is not self._full[i]:  # a new full map replaces the patched one
                self._full[i] = current = full
            tiles = [t for t in tiles if t.stamp >= full.stamp]
            if tiles:
                cells = np.array(current.cells)
                h, w = cells.shape
                for tile in tiles:
                    th, tw = tile.cells.shape
                    if 0 <= tile.row <= h - th and 0 <= tile.col <= w - tw:
                        cells[tile.row:tile.row + th, tile.col:tile.col + tw] = tile.cells
                current = replace(current, stamp=max(t.stamp for t in tiles), cells=cells)
            self._maps[i] = current
        return self._maps

    def _check_maps(self, motion: int, position: float) -> float | None:
        grid = self.fusion(self._current_maps())
        if grid is None:
            return None
        f = self.follower
        m = f.plan.motions[motion]
        lim = self.limits
        if m.is_spin:
            reach = m.length - position
        else:
            reach = (braking_distance(f.speed, f.accel, float(m.decel.min()),
                                      lim.max_jerk_mps3)
                     + self.params.obstacle_margin_m + self.params.lookahead_extra_m)
        end = min(position + reach, m.length)
        pieces = []
        for j in range(m.segment_count):
            lo, hi = float(m.knots[j]), float(m.knots[j + 1])
            if hi < position or lo > end:
                continue
            pieces.append((m.first_segment + j, max(position, lo) - lo, min(end, hi) - lo, lo))
        hit = self.checker.first_blocked(grid, f.segments, pieces)
        if hit is None:
            return None
        if m.is_spin:
            return position  # never spin into an obstacle: hold the heading
        return hit - self.params.obstacle_margin_m

    def _new_path(self, message: PathList) -> None:
        segments, reason, why = geometry.accept(message)
        if segments is None:
            self.rejected[reason] += 1
            self.last_error = why
            return
        self.follower.set_path(segments)
        self.path_id = message.path_id

    def _publish_status(self, now: float, state: CrawlerState) -> None:
        if self.stale:
            mode = f"stale_{self.stale}"
        elif self.blocked:
            mode = "blocked"
        elif state.done:
            mode = "done"
        else:
            mode = "moving" if self.follower.speed > 0 else "waiting"
        counters = tuple(sorted(self.rejected.items())) + (
            ("stops", self.stops), ("ruckig_errors", self.follower.errors)) + tuple(
            (f"stale_{k}", v) for k, v in self.watchdog.trips.items())
        detail = (f"stop at {self.blocked_at:.3f}" if self.blocked else self.last_error)
        self.status_out.publish(Status(now, self.name, mode, detail, counters))
