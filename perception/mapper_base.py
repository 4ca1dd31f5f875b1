"""What the LIDAR and sonar mappers share: poses by stamp, forgetting, map publication.

A reading is placed with the robot pose at its stamp, interpolated between the two
``pose_actual`` messages around it (nearest when only one side is known and it is within
``pose_max_age_s``); a reading waits up to ``pose_wait_s`` for a pose after it. The node
publishes the whole C-space (latched) at ``full_map_rate_hz`` and, in between, the tiles
whose cells changed (``CSpaceTile``, like map_msgs/OccupancyGridUpdate) at ``updates_rate_hz``.
Every reading or pose that cannot be used is counted in ``rejected`` and skipped.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

from optctl.core.messages import CSpaceGrid, CSpaceTile, PoseEstimate, PoseGoal
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from perception.grid import TILE, GridParams, LogOddsGrid, LogOddsModel, tile_runs
from perception.inflation import CostModel, IncrementalCSpace

POSE_HISTORY_S = 5.0


class PoseBuffer:
    """Recent poses by stamp, for placing sensor readings."""

    def __init__(self, max_age_s: float, history_s: float = POSE_HISTORY_S):
        self.max_age_s = max_age_s
        self.history_s = history_s
        self.stamps: deque[float] = deque()
        self.poses: deque[tuple[float, float, float]] = deque()

    def add(self, pose: PoseEstimate) -> str | None:
        """Keep ``pose``; returns the reason it was rejected, or None."""
        if not (pose.is_finite and math.isfinite(pose.stamp)):
            return "bad_pose"
        if self.stamps and pose.stamp < self.stamps[-1]:
            return "pose_time_backwards"
        self.stamps.append(pose.stamp)
        self.poses.append((pose.x, pose.y, pose.psi))
        while self.stamps and self.stamps[0] < pose.stamp - self.history_s:
            self.stamps.popleft()
            self.poses.popleft()
        return None

    @property
    def newest(self) -> float:
        return self.stamps[-1] if self.stamps else -math.inf

    def at(self, stamp: float) -> tuple[float, float, float] | None:
        """Pose at ``stamp`` (interpolated), or None when no pose is close enough."""
        stamps = self.stamps
        if not stamps:
            return None
        i = bisect.bisect_left(stamps, stamp)
        if i < len(stamps) and stamps[i] == stamp:
            return self.poses[i]
        if 0 < i < len(stamps):
            t0, t1 = stamps[i - 1], stamps[i]
            if t1 - t0 <= 2 * self.max_age_s:
                a = (stamp - t0) / (t1 - t0)
                x0, y0, p0 = self.poses[i - 1]
                x1, y1, p1 = self.poses[i]
                dpsi = math.remainder(p1 - p0, 2 * math.pi)
                return x0 + a * (x1 - x0), y0 + a * (y1 - y0), p0 + a * dpsi
        best = min((j for j in (i - 1, i) if 0 <= j < len(stamps)),
                   key=lambda j: abs(stamps[j] - stamp))
        if abs(stamps[best] - stamp) <= self.max_age_s:
            return self.poses[best]
        return None


def cost_model(grid: GridParams, robot: RobotProfile) -> CostModel:
    """How a mapper's occupancy becomes C-space costs: lethal within the robot's inscribed
    radius, the grid's fall-off beyond."""
    return CostModel(grid.resolution_m, robot.inscribed_radius_m, grid.inflation_m,
                     grid.cost_scaling_per_m)


def build_grid(grid: GridParams, model: LogOddsModel, robot: RobotProfile,
               center: tuple[float, float] = (0.0, 0.0)):
    """A log-odds grid and its incremental C-space for one mapper."""
    occupancy = LogOddsGrid(grid.resolution_m, center[0], center[1], grid.initial_size_m,
                            model)
    return occupancy, IncrementalCSpace(occupancy, cost_model(grid, robot))


class GridMapperNode(Node):
    """Base of the mapper nodes: subclasses set ``self.grid``/``self.cspace`` and implement
    ``integrate(reading, pose) -> str | None`` (the rejection reason, None when used)."""

    #: the message type of the readings (subclasses: LaserScan, SonarPings, Image)
    reading_type: type = object

    def __init__(self, name: str, grid_params: GridParams, decay_per_s: float,
                 reading_topic: str, reading_depth: int, pose_topic: str, map_topic: str,
                 goal_topic: str = "pose_goal"):
        super().__init__(name, rate_hz=None)
        self.grid_params = grid_params
        self.decay_per_s = decay_per_s
        self.readings_in = self.subscribe(reading_topic, self.reading_type, depth=reading_depth)
        self.poses_in = self.subscribe(pose_topic, PoseEstimate, depth=100)
        self.goals_in = self.subscribe(goal_topic, PoseGoal, depth=4)
        self.goal: PoseGoal | None = None
        self._centered = False
        self.map_out = self.advertise(map_topic, CSpaceGrid, latched=True)
        self.updates_out = self.advertise(map_topic + "/updates", CSpaceTile)
        self.source = map_topic.rsplit("/", 1)[-1]
        self.poses = PoseBuffer(grid_params.pose_max_age_s)
        self.pending: deque = deque()
        self.rejected: dict[str, int] = {}
        self.integrated = 0
        self._last_reading = -math.inf
        self._last_decay: float | None = None
        self._last_full: float | None = None
        self._last_updates = -math.inf
        self._published_origin: tuple | None = None

    def reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    # -- one activation -------------------------------------------------------------------
    def step(self, now: float) -> None:
        for pose in self.poses_in.take():
            reason = self.poses.add(pose)
            if reason:
                self.reject(reason)
            elif not self._centered:  # the grid starts around the robot, holding the goal
                self._centered = True
                if self.grid.recenter(pose.x, pose.y) and self.goal is not None:
                    self.hold_goal(self.goal)
        for goal in self.goals_in.take():
            self.goal = goal
            self.hold_goal(goal)
        for reading in self.readings_in.take():
            if not math.isfinite(reading.stamp) or reading.stamp < self._last_reading:
                self.reject("time_backwards")
                continue
            self._last_reading = reading.stamp
            self.pending.append(reading)
        wait = self.grid_params.pose_wait_s
        while self.pending:
            reading = self.pending[0]
            if reading.stamp > self.poses.newest and now - reading.stamp < wait:
                break  # its pose may still come
            self.pending.popleft()
            pose = self.poses.at(reading.stamp)
            if pose is None:
                self.reject("no_pose")
                continue
            reason = self.integrate(reading, pose)
            if reason:
                self.reject(reason)
            else:
                self.integrated += 1
        self.forget(now)
        self.publish(now)

    def hold_goal(self, goal: PoseGoal) -> None:
        """Grow the grid to hold the goal's places (within ``grid.max_size_m``), so the
        planner can plan to a goal beyond what the robot has seen, through unknown space."""
        p = self.grid_params
        for place in goal.alternatives:
            if math.isfinite(place.x) and math.isfinite(place.y):
                self.grid.ensure_contains(place.x, place.y, place.x, place.y,
                                          p.growth_margin_m, p.max_size_m)

    def forget(self, now: float) -> None:
        """Decay toward unknown in steps of ``decay_interval_s``."""
        if self._last_decay is None or now < self._last_decay:
            self._last_decay = now
            return
        elapsed = now - self._last_decay
        if elapsed >= self.grid_params.decay_interval_s:
            self.grid.decay(self.decay_per_s * elapsed)
            self._last_decay = now

    # -- publication ----------------------------------------------------------------------
    def grid_message(self, stamp: float) -> CSpaceGrid:
        self.cspace.refresh()
        g = self.grid
        return CSpaceGrid(stamp, g.resolution_m, g.origin_x, g.origin_y, self.cspace.cells,
                          source=self.source)

    def publish(self, now: float) -> None:
        g = self.grid
        p = self.grid_params
        origin = (g.origin_x, g.origin_y, g.shape)
        full_due = self._last_full is None or now - self._last_full >= 1.0 / p.full_map_rate_hz
        if full_due or origin != self._published_origin:
            self.map_out.publish(self.grid_message(now))
            self._last_full = now
            self._last_updates = now
            self._published_origin = origin
            return
        if now - self._last_updates < 1.0 / p.updates_rate_hz:
            return
        self._last_updates = now
        changed = self.cspace.refresh()
        if self._published_origin != (g.origin_x, g.origin_y, g.shape):
            return  # the refresh found a grown grid: the next full map covers it
        cells = self.cspace.cells
        for tr, t0, t1 in tile_runs(changed):  # one message per run of tiles in a tile row
            r0, c0 = tr * TILE, t0 * TILE
            self.updates_out.publish(CSpaceTile(now, c0, r0, cells[r0:r0 + TILE,
                                                                  c0:t1 * TILE],
                                                source=self.source))
