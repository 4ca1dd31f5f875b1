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
``robot.authority_fraction`` of the robot's acceleration limits, so the steering controller (whose
commands obey the full limits) can still catch up with a lagging robot.

A watchdog (:mod:`optctl.watchdog`) knows the age of every input: no valid pose for
``pose_timeout_s``, no usable scan for ``scan_timeout_s``, a mapper's C-space map silent
for ``map_timeout_s`` (not the prior map's, which never changes and goes out again only
every ``static_map.republish_s``) or no crawler state (the path in execution) for
``state_timeout_s`` makes it brake to rest as an obstacle behind the robot would (ruckig
to zero within the deceleration and jerk limits, never a step), with ``stop_reason`` and
status state ``stale_<input>``; it drives on once the data is fresh again.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import ruckig

from optctl.control.speed_plan import (
    Limits,
    Plan,
    braking_distance,
    extrapolated_speed,
    plan,
)
from optctl.core.config import param
from optctl.core.messages import (
    CrawlerState,
    CSpaceGrid,
    LaserScan,
    PathList,
    PathSegment,
    PoseEstimate,
    SegType,
    SpeedNominal,
    Status,
)
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from optctl.core.watchdog import Watchdog
from perception.cspace_input import CSPACE_TOPICS, STATIC_TOPIC, CSpaceInput
from planning import segments as geometry
from planning.footprint import FootprintPolicy


@dataclass(frozen=True)
class SpeedProfilerParams:
    rate_hz: float = param(50.0, lo=1.0, hi=1000.0)
    obstacle_margin_m: float = param(0.3, lo=0.0, hi=100.0,
                                     doc="stop this far (along the path) before the first "
                                         "pose whose footprint is blocked")
    lookahead_extra_m: float = param(0.5, lo=0.0, hi=100.0,
                                     doc="look ahead braking distance + margin + this")
    status_every: int = param(10, lo=1, hi=100000, doc="publish status every N steps")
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
    min_valid_beams: float = param(0.5, lo=0.0, hi=1.0,
                                   doc="a scan with a smaller share of non-NaN ranges "
                                       "does not count as fresh")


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

    The check is the planner's own (:class:`planning.footprint.FootprintPolicy`), so the
    profiler never stops for a place the planner considers free, or the reverse.
    """

    def __init__(self, policy: FootprintPolicy):
        self.footprint = policy
        self.radius = self.footprint.circumscribed_radius_m

    def first_blocked(self, grid: CSpaceGrid, segments: Sequence[PathSegment],
                      pieces: Sequence[tuple[int, float, float, float]]) -> float | None:
        """Local position of the first blocked pose over ``pieces``, None if all clear.

        ``pieces`` are (segment index, s from, s to, local position of s = 0) in order,
        the first starting where the robot is meant to be.
        """
        step = grid.resolution_m / 2  # the checker's spacing for a continuous motion
        poses, where, forward = [], [], []
        for index, s_from, s_to, base in pieces:
            seg = segments[index]
            if s_to < s_from:
                continue
            scale = self.radius if seg.seg_type == SegType.SPIN_IN_PLACE else 1.0
            n = max(1, math.ceil((s_to - s_from) * scale / step))
            s = np.linspace(s_from, s_to, n + 1)
            poses.append(np.column_stack(geometry.pose_at(seg, s)))
            where.append(base + s)
            # straight ahead from the pose before, except into a piece's first pose
            ahead = np.full(n + 1, seg.seg_type == SegType.LINE)
            ahead[0] = False
            forward.append(ahead)
        if not poses:
            return None
        # one motion from the robot, as the planner checks it: the escape rule runs on
        # across the segments' ends
        hit = np.flatnonzero(self.footprint.hits(grid, np.concatenate(poses), first_only=True,
                                                 forward=np.concatenate(forward),
                                                 from_robot=True))
        return float(np.concatenate(where)[hit[0]]) if hit.size else None


class SpeedProfiler(Node):
    """The profiler node; publishes ``speed_nominal`` and ``speed_profiler/status``."""

    def __init__(self, params: SpeedProfilerParams, profile: RobotProfile, *,
                 state_topic: str = "crawler_des_state", path_topic: str = "path_list",
                 cspace_topics: Sequence[str] = CSPACE_TOPICS,
                 speed_topic: str = "speed_nominal",
                 status_topic: str = "speed_profiler/status", name: str = "speed_profiler",
                 pose_topic: str = "pose_actual", scan_topic: str = "scan",
                 policy: FootprintPolicy | None = None, preview_steps: int = 20,
                 preview_dt_s: float = 0.05):
        """``preview_steps``/``preview_dt_s``: the speed schedule ahead that ``speed_nominal``
        carries (the steering MPC's horizon and step; the registry passes steering's)."""
        super().__init__(name, params.rate_hz)
        self.params = params
        self.profile = profile
        self.limits = Limits.planned(profile)
        self.state_in = self.subscribe(state_topic, CrawlerState)
        self.path_in = self.subscribe(path_topic, PathList, depth=4)
        self.cspace = CSpaceInput(self, cspace_topics)  # full maps and their tiles
        self.maps_in = self.cspace.maps_in
        self.speed_out = self.advertise(speed_topic, SpeedNominal)
        self.status_out = self.advertise(status_topic, Status)
        self.follower = SpeedFollower(self.limits, 1.0 / params.rate_hz)
        self.checker = PathChecker(policy if policy is not None else FootprintPolicy(profile))
        self.path_id = -1
        self.rejected = {"path": 0, "empty_path": 0, "state": 0}
        self.stops = 0
        self.blocked = False
        self.blocked_at: float | None = None
        self.last_error = ""
        self._steps = 0
        self.watchdog = Watchdog()
        self.pose_in = self.subscribe(pose_topic, PoseEstimate)
        self.watchdog.watch("pose", self.pose_in, params.pose_timeout_s,
                            lambda m: m.is_finite)
        self.watchdog.watch("scan", self.subscribe(scan_topic, LaserScan), params.scan_timeout_s,
                            self._usable_scan)
        self.watchdog.watch("state", self.state_in, params.state_timeout_s)
        for topic, sub in zip(cspace_topics, self.maps_in, strict=True):
            if topic != STATIC_TOPIC:  # a prior map never changes: its silence says nothing
                self.watchdog.watch("map_" + topic.rsplit("/", 1)[-1], sub,
                                    params.map_timeout_s)
        self.stale: str | None = None
        self.preview_dt_s = preview_dt_s
        self._preview_t = preview_dt_s * np.arange(preview_steps)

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
        self.speed_out.publish(SpeedNominal(now, self.path_id, speed, accel, reason,
                                            self.preview_dt_s, self._preview(state, speed,
                                                                             accel)))
        self._steps += 1
        if changed or self._steps % self.params.status_every == 0:
            self._publish_status(now, state)

    def _preview(self, state: CrawlerState, speed: float, accel: float) -> tuple[float, ...]:
        """The speed ahead from ``state``, every ``preview_dt_s``: extrapolated with the
        acceleration (once stopped it stays stopped; zero when the crawler is done), capped
        by the profile braking to rest at the motion's end (spins, the path's end) at the
        positions the extrapolated speed reaches. Empty while the crawler is on another path.
        """
        plan = self.follower.plan
        if state.path_id != self.path_id or not 0 <= state.seg_index < len(
                self.follower.segments):
            return ()
        if not (math.isfinite(speed) and math.isfinite(accel)):
            speed, accel = 0.0, 0.0
        t = self._preview_t
        v = extrapolated_speed(speed, accel, t, state.done)
        travelled = np.zeros(len(t))
        np.cumsum(0.5 * (v[1:] + v[:-1]) * self.preview_dt_s, out=travelled[1:])
        k, offset = plan.motion_of(state.seg_index)
        v[1:] = np.minimum(v[1:], plan.motions[k].speed_at(
            offset + state.lseg_des + travelled[1:], to_rest=True))
        return tuple(v.tolist())

    def _robot_behind(self, state: CrawlerState) -> bool:
        """Is the robot further from the desired pose than it may fall behind
        (``robot.max_following_error_m``)? (Held by the collision guard, stalled or pushed:
        the desired pose must not run away.)"""
        pose = self.pose_in.latest()
        if pose is None or not pose.is_finite:
            return False
        return math.hypot(pose.x - state.x_des, pose.y - state.y_des) > \
            self.profile.max_following_error_m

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

    def _check_maps(self, motion: int, position: float) -> float | None:
        grid = self.cspace.grid()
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
