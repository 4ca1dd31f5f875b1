"""The last check before the wheels: never command a motion the map says would hit.

Steering follows the desired state, and near the end of a path or after a replan its
correction of a following error can move the robot where the speed profiler never
looked. The guard (Nav2's collision monitor, in small) rolls each command forward over a
short horizon with the unicycle model and tests the real footprint against the fused
C-space maps with the planner's own check; a command that would touch an obstacle keeps
its spin if turning in place is free and loses its forward speed, otherwise stops.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from optctl.messages import CSpaceGrid, Status, VelocityCommand
from optctl.node import Node
from optctl.params import CollisionGuardParams, RobotProfile
from perception.fusion import MapFusion
from planning.footprint import FootprintChecker

CSPACE_TOPICS = ("cspace/lidar", "cspace/sonar", "cspace/vision")


def rollout(x: float, y: float, psi: float, speed: float, spin: float, horizon_s: float,
            step_s: float) -> np.ndarray:
    """(N, 3) poses of a constant (speed, spin) motion, closed-form arcs."""
    t = np.arange(0.0, horizon_s + 1e-9, step_s)
    heading = psi + spin * t
    if abs(spin) < 1e-9:
        xs = x + speed * t * math.cos(psi)
        ys = y + speed * t * math.sin(psi)
    else:
        radius = speed / spin
        xs = x + radius * (np.sin(heading) - math.sin(psi))
        ys = y - radius * (np.cos(heading) - math.cos(psi))
    return np.column_stack((np.broadcast_to(xs, t.shape), np.broadcast_to(ys, t.shape),
                            heading))


class CollisionGuard(Node):
    """``cmd_vel/steering`` + ``pose_actual`` + ``cspace/*`` -> ``cmd_vel``."""

    def __init__(self, params: CollisionGuardParams, profile: RobotProfile, *,
                 cmd_in_topic: str = "cmd_vel/steering", cmd_topic: str = "cmd_vel",
                 pose_topic: str = "pose_actual", cspace_topics: Sequence[str] = CSPACE_TOPICS,
                 status_topic: str = "collision_guard/status", name: str = "collision_guard"):
        super().__init__(name, rate_hz=None)
        self.params = params
        self.checker = FootprintChecker.from_profile(profile)
        self.fusion = MapFusion(unknown_cost=-1)
        self.cmd_in = self.subscribe(cmd_in_topic, depth=4)
        self.pose_in = self.subscribe(pose_topic)
        self.maps_in = [self.subscribe(t) for t in cspace_topics]
        self.cmd_out = self.advertise(cmd_topic)
        self.status_out = self.advertise(status_topic, latched=True)
        self.stops = 0
        self.spin_only = 0
        self._state = ""

    def _touches(self, grid: CSpaceGrid, pose, speed: float, spin: float) -> bool:
        p = self.params
        step = grid.resolution_m / 2 / max(abs(speed) + abs(spin) *
                                            self.checker.circumscribed_radius_m, 1e-3)
        poses = rollout(pose.x, pose.y, pose.psi, speed, spin, p.horizon_s,
                        min(step, p.horizon_s))
        hits = self.checker.hits(grid, poses)
        if hits[0]:  # already touching (pushed, or the map moved): only a way out is allowed
            return bool(hits[-1])
        return bool(hits.any())

    def guard(self, command: VelocityCommand, pose, grid: CSpaceGrid | None
              ) -> tuple[VelocityCommand, str]:
        """The command to send, and why it was changed ("" if it was not)."""
        if grid is None or pose is None or (command.speed == 0.0 and command.spin == 0.0):
            return command, ""
        if not self._touches(grid, pose, command.speed, command.spin):
            return command, ""
        if command.spin != 0.0 and not self._touches(grid, pose, 0.0, command.spin):
            return VelocityCommand(command.stamp, 0.0, command.spin), "spin_only"
        return VelocityCommand(command.stamp, 0.0, 0.0), "stop"

    def step(self, now: float) -> None:
        pose = self.pose_in.latest()
        if pose is not None and not pose.is_finite:
            pose = None
        grid = self.fusion(sub.latest() for sub in self.maps_in)
        for command in self.cmd_in.take():
            out, why = self.guard(command, pose, grid)
            if why == "stop":
                self.stops += 1
            elif why == "spin_only":
                self.spin_only += 1
            self.cmd_out.publish(out)
            state = why or "clear"
            if state != self._state:
                self._state = state
                self.status_out.publish(Status(now, self.name, state,
                                               "command would touch an obstacle" if why
                                               else "", (("stops", self.stops),
                                                         ("spin_only", self.spin_only))))
