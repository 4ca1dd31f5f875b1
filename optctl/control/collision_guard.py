"""The last check before the wheels: never command a motion the base cannot stop from.

Steering follows the desired state, and near the end of a path or after a replan its
correction of a following error can move the robot where the speed profiler never
looked. The guard (Nav2's collision monitor, in small, with the dynamic window's rule that
a command is admissible only if the robot can still stop after it) rolls each command
forward with a model of the base, not as if it took effect at once: the wheels start at
the speeds the pose estimate gives, follow the command through their first-order lag and
acceleration limit for ``hold_s``, then brake to rest. That matters at speed: a robot
moving at 1 m/s needs a metre to stop, and while both wheels brake at their limit the
spin they had is kept, so a "spin only" or "stop" command still sweeps an arc. The real
footprint is tested along the whole sweep, stop included, with the planner's own check
(:class:`planning.footprint.FootprintPolicy`) against two inputs:

- the raw sensor points, independent of every mapper (Nav2's collision monitor works on
  them): the latest scan's returns and the sonar echoes closer than ``sonar_reach_m`` (as
  arcs across the beam), put in the map frame with the pose estimate of their arrival.
  The bare body grown by the policy's ``point_margin_m`` may not meet them. A new reading
  re-judges the last command at once, so an obstacle that appears is braked for within
  the scan that shows it, not at the next map (``full_map_rate_hz``), and a mapper that
  stops or freezes cannot blind the guard;
- the fused C-space maps (full maps; :class:`perception.cspace_input.CSpaceInput`), what
  the sensors no longer see (behind the robot, a spin's sweep) with the padded footprint.

A command whose sweep is free passes; the guard's own stop then stays possible at the next
command. Otherwise it sends, of "spin only" (forward speed dropped) and "stop", the first
whose braking sweep is free, or else the one that meets an obstacle latest (the best
stop left). The footprint is padded (``footprint_padding_m``: what the estimate may be
off by); the policy's escape rule lets a robot inside its padding already move on but not
get closer, and one whose bare body the map shows touching (pushed, or the map moved) take
a command that gets it clear and keeps it clear; such a way out is rolled out with the
command held ``escape_s``. A spin on the spot from rest keeps the padding that fits its
whole sweep, as the first spin of a path does in the planner's check: in a gap where only
the bare body turns, a padding the guard insisted on would hold the robot there for good.

On an overloaded computer the commands come late: a command then drives the base until the
next one, and the pose it is judged from is already old. The rollout holds a command for
the longest gap between commands of the last ``LATENCY_WINDOW_S`` plus the pose's age, if
that exceeds ``hold_s``; on time (50 Hz steering, a fresh pose) it is ``hold_s``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from optctl.core.config import param
from optctl.core.geometry import sensor_pose
from optctl.core.kinematics import arc_step, body_velocity, wheel_split
from optctl.core.messages import (
    CSpaceGrid,
    LaserScan,
    PoseEstimate,
    SonarPings,
    Status,
    VelocityCommand,
)
from optctl.core.node import Node
from optctl.core.robot import Limits, RobotProfile
from perception.cspace_input import CSPACE_TOPICS, CSpaceInput
from planning.footprint import FootprintPolicy


@dataclass(frozen=True)
class CollisionGuardParams:
    hold_s: float = param(0.1, lo=0.0, hi=5.0,
                          doc="each command is rolled out held at least this long, then "
                              "braking to rest, against the maps (longer when commands "
                              "come late or the pose is old: see the module doc)")
    wheel_accel_mps2: float | None = param(None, lo=0.0, hi=100.0, open_lo=True,
                                           doc="each wheel's acceleration limit; None: "
                                               "max(accel, decel) + max_spin_accel * track "
                                               "/ 2, what the profile's limits need (the "
                                               "wheels' lag is robot.actuator_lag_s)")
    max_rollout_s: float = param(5.0, lo=0.1, hi=60.0,
                                 doc="a rollout ends here even if the base is not at rest")
    padding_steps: int = param(4, lo=1, hi=100,
                               doc="padding levels the guard keeps where the robot is inside "
                                   "its padding already: the most that fits there, along "
                                   "the whole rollout (footprint.escape_m does not apply)")
    escape_s: float = param(1.0, lo=0.0, hi=10.0,
                            doc="the bare body touching on the map already, a way out is "
                                "rolled out with the command held this long (the escape "
                                "rule itself is the footprint policy's)")
    points_max_age_s: float = param(0.5, lo=0.0, hi=10.0,
                                    doc="raw sensor points older than this are dropped (a "
                                        "silent sensor is the watchdogs' to stop for)")
    sonar_reach_m: float = param(0.6, lo=0.0, hi=10.0,
                                 doc="sonar echoes closer than this join the raw points, as "
                                     "arcs across the beam (0: none); further out a sonar "
                                     "cannot say where across its cone the echo is, and "
                                     "a wall at the cone's edge would stop the robot in "
                                     "free space")


#: integration step of a rollout (the simulated base's physics period)
STEP_S = 0.01
#: most motion between kept poses of a rollout (less where the map's cells are smaller)
POSE_SPACING_M = 0.05
#: spacing of the points along a sonar echo's arc
ARC_SPACING_M = 0.05
#: a wheel this slow has (with its lag) less than a millimetre left to travel
REST_MPS = 0.01
#: how far back the gaps between commands are remembered
LATENCY_WINDOW_S = 2.0
#: a gap longer than this is a pause of the command stream, not latency (the base's
#: watchdog stops it; see ``robot_io.sim.robot.DEADMAN_S``)
MAX_COMMAND_GAP_S = 0.5
#: the robot's own kinematics (:mod:`optctl.core.kinematics`), compiled for the rollout
_arc_step = nb.njit(cache=True)(arc_step)
_body_velocity = nb.njit(cache=True)(body_velocity)


@nb.njit(cache=True, nogil=True)
def _sweep(x, y, psi, left, right, target_left, target_right, hold_s, dt, decay, dv_max,
           track, max_s, rest, spacing, reach):
    """Poses (N, 3) of the base: wheels ``left``/``right`` follow the targets through the
    lag (``decay`` per step) and the rate limit (``dv_max`` per step) for ``hold_s``, then
    zero until at rest; a pose is kept whenever the footprint (``reach`` = circumscribed
    radius) may have moved ``spacing`` since the last one, and at the end."""
    n = int(max_s / dt) + 2
    out = np.empty((n, 3))
    out[0, 0], out[0, 1], out[0, 2] = x, y, psi
    kept = 1
    moved = 0.0
    t = 0.0
    for _ in range(n - 2):
        if t >= hold_s - 1e-12:
            target_left = 0.0
            target_right = 0.0
            if abs(left) < rest and abs(right) < rest:
                break
        new_left = target_left + (left - target_left) * decay
        new_left = left + min(max(new_left - left, -dv_max), dv_max)
        new_right = target_right + (right - target_right) * decay
        new_right = right + min(max(new_right - right, -dv_max), dv_max)
        # the wheels ramp linearly over the step; their mean speeds drive the arc
        speed, spin = _body_velocity(0.5 * (left + new_left), 0.5 * (right + new_right), track)
        x, y, psi = _arc_step(x, y, psi, speed, spin, dt)
        left, right = new_left, new_right
        t += dt
        moved += (abs(speed) + abs(spin) * reach) * dt
        if moved >= spacing:
            out[kept, 0], out[kept, 1], out[kept, 2] = x, y, psi
            kept += 1
            moved = 0.0
    if moved > 0.0:
        out[kept, 0], out[kept, 1], out[kept, 2] = x, y, psi
        kept += 1
    return out[:kept]


@dataclass(frozen=True)
class BaseModel:
    """A differential-drive base as the guard predicts it (no bus): per wheel a first-order
    lag and an acceleration limit, wheel speeds scaled into their limit together."""

    track_m: float
    wheel_limit_mps: float
    wheel_accel_mps2: float
    lag_s: float

    @classmethod
    def from_params(cls, params: CollisionGuardParams, profile: RobotProfile) -> BaseModel:
        limits = Limits.from_robot(profile)
        accel = params.wheel_accel_mps2
        if accel is None:  # a base that meets the profile's limits can do at least this
            accel = limits.wheel_accel_mps2
        return cls(limits.track_width_m, limits.max_wheel_speed_mps, accel,
                   profile.actuator_lag_s)

    def wheels(self, speed: float, spin: float) -> tuple[float, float]:
        """(left, right) for a body command, scaled together into the wheel limit."""
        return wheel_split(speed, spin, self.track_m, self.wheel_limit_mps)

    def sweep(self, pose: tuple[float, float, float], speed: float, spin: float,
              command: tuple[float, float], hold_s: float, max_s: float, spacing_m: float,
              reach_m: float) -> np.ndarray:
        """Poses (N, 3) from ``pose`` moving at (speed, spin): the command for ``hold_s``,
        then braking to rest (or ``max_s``), consecutive poses within ``spacing_m``."""
        left, right = self.wheels(speed, spin)
        target_left, target_right = self.wheels(*command)
        decay = math.exp(-STEP_S / self.lag_s) if self.lag_s > 0 else 0.0
        return _sweep(float(pose[0]), float(pose[1]), float(pose[2]), left, right,
                      target_left, target_right, hold_s, STEP_S, decay,
                      self.wheel_accel_mps2 * STEP_S, self.track_m, max_s, REST_MPS,
                      spacing_m, reach_m)


def scan_points(scan: LaserScan, sensor: tuple[float, float, float]) -> np.ndarray:
    """The scan's returns (M, 2) in the map frame, the laser at ``sensor`` = (x, y, yaw)
    there."""
    keep = scan.valid()
    r = scan.ranges[keep].astype(np.float64)
    angles = sensor[2] + scan.angles()[keep]
    return np.column_stack((sensor[0] + r * np.cos(angles), sensor[1] + r * np.sin(angles)))


def sonar_points(pings: SonarPings, sensors: Sequence[tuple[float, float, float]],
                 beam_width_rad: float, reach_m: float) -> np.ndarray:
    """Points (M, 2) along the arc of each echo closer than ``reach_m``, across the beam;
    ``sensors``: each sonar's (x, y, yaw), in the order of the ranges."""
    out = [np.zeros((0, 2))]
    for (x, y, yaw), r in zip(sensors, np.asarray(pings.ranges, dtype=np.float64),
                              strict=False):
        if not (math.isfinite(r) and pings.range_min <= r < pings.range_max and r <= reach_m):
            continue
        count = max(2, math.ceil(beam_width_rad * r / ARC_SPACING_M) + 1)
        angles = yaw + np.linspace(-beam_width_rad / 2, beam_width_rad / 2, count)
        out.append(np.column_stack((x + r * np.cos(angles), y + r * np.sin(angles))))
    return np.concatenate(out)


class CollisionGuard(Node):
    """``cmd_vel/steering`` + ``pose_actual`` + ``scan`` + ``sonar_pings`` + ``cspace/*``
    -> ``cmd_vel``."""

    def __init__(self, params: CollisionGuardParams, profile: RobotProfile, *,
                 cmd_in_topic: str = "cmd_vel/steering", cmd_topic: str = "cmd_vel",
                 pose_topic: str = "pose_actual", scan_topic: str = "scan",
                 sonar_topic: str = "sonar_pings", sonar_beam_width_rad: float = 0.4,
                 cspace_topics: Sequence[str] = CSPACE_TOPICS,
                 status_topic: str = "collision_guard/status", name: str = "collision_guard",
                 policy: FootprintPolicy | None = None):
        super().__init__(name, rate_hz=None)
        self.params = params
        #: whether the body fits (default: the shipped footprint policy)
        self.policy = (policy if policy is not None else
                       FootprintPolicy.for_rollouts(profile, padding_steps=params.padding_steps))
        self.base = BaseModel.from_params(params, profile)
        self.base.sweep((0.0, 0.0, 0.0), 0.0, 0.0, (0.0, 0.0), 0.0, STEP_S, 1.0, 1.0)  # jit now
        self.cmd_in = self.subscribe(cmd_in_topic, VelocityCommand, depth=4)
        self.pose_in = self.subscribe(pose_topic, PoseEstimate)
        self.scan_in = self.subscribe(scan_topic, LaserScan)
        self.sonar_in = self.subscribe(sonar_topic, SonarPings)
        self.lidar_mount = profile.lidar_mount
        self.sonar_mounts = profile.sonar_mounts
        self.sonar_beam_width_rad = sonar_beam_width_rad
        #: source topic -> (arrival time, its latest points in the map frame)
        self.readings: dict[str, tuple[float, np.ndarray]] = {}
        # full maps only: with tiles at their rate the guard vetoes what the planner (on
        # full maps) still plans through, and a corridor of the scenario suite is no
        # longer reached; what is new near the robot the raw points bring at sensor rate
        self.cspace = CSpaceInput(self, cspace_topics, tiles=False)
        self.cmd_out = self.advertise(cmd_topic, VelocityCommand)
        self.status_out = self.advertise(status_topic, Status, latched=True)
        self.stops = 0
        self.spin_only = 0
        self._state = ""
        #: the last command in, and what was sent for it (re-judged on each new reading)
        self._last: tuple[VelocityCommand, VelocityCommand] | None = None
        #: (arrival, gap since the previous command) of the last ``LATENCY_WINDOW_S``
        self._gaps: deque[tuple[float, float]] = deque()
        self._last_command_s: float | None = None
        #: how long the command being judged is rolled out held (see ``note_command``)
        self.hold_s = params.hold_s

    def sweep(self, grid: CSpaceGrid | None, pose, command: tuple[float, float],
              hold_s: float | None = None) -> np.ndarray:
        """The poses the base passes through under ``command`` (see the module doc)."""
        p = self.params
        speed = pose.speed if math.isfinite(pose.speed) else 0.0
        spin = pose.spin if math.isfinite(pose.spin) else 0.0
        spacing = POSE_SPACING_M if grid is None else min(POSE_SPACING_M,
                                                          grid.resolution_m / 2)
        return self.base.sweep((pose.x, pose.y, pose.psi), speed, spin, command,
                               self.hold_s if hold_s is None else hold_s, p.max_rollout_s,
                               spacing, self.policy.circumscribed_radius_m)

    def note_command(self, now: float, pose) -> None:
        """Remember the gap since the previous command and set ``hold_s`` for this one."""
        if self._last_command_s is not None:
            gap = now - self._last_command_s
            if 0.0 < gap <= MAX_COMMAND_GAP_S:
                self._gaps.append((now, gap))
        self._last_command_s = now
        while self._gaps and now - self._gaps[0][0] > LATENCY_WINDOW_S:
            self._gaps.popleft()
        gap = max((g for _, g in self._gaps), default=0.0)
        age = now - pose.stamp if pose is not None and math.isfinite(pose.stamp) else 0.0
        self.hold_s = max(self.params.hold_s, gap + min(max(age, 0.0), MAX_COMMAND_GAP_S))

    def first_hit(self, grid: CSpaceGrid | None, pose, command: tuple[float, float],
                  points: np.ndarray | None = None) -> float:
        """Poses of the sweep (each at most ``POSE_SPACING_M`` or half a cell of motion)
        before it first meets an obstacle of the map or a raw point; inf if it never does.
        The sweep starts where the robot is, so the footprint policy's escape rule applies:
        closer than its padding to an obstacle already (the map moved, or the estimate),
        the robot keeps the clearance it has; one whose bare body touches (pushed) may take
        a way out, judged on the command held ``escape_s``."""
        points = np.zeros((0, 2)) if points is None else points
        poses = self.sweep(grid, pose, command)
        escaping = ((grid is not None and self.policy.fitting_level(grid, poses[0]) is None)
                    or bool(self.policy.point_hits(points, poses[:1])[0]))
        if escaping:
            poses = self.sweep(grid, pose, command, self.params.escape_s)
        hits = self.policy.point_hits(points, poses, first_only=True, from_robot=True)
        if grid is not None:
            hits |= self.policy.hits(grid, poses, first_only=True, from_robot=True)
        if not hits.any():
            return math.inf
        return 0.0 if escaping else float(np.argmax(hits))  # a way out that touches again: no

    def guard(self, command: VelocityCommand, pose, grid: CSpaceGrid | None,
              points: np.ndarray | None = None) -> tuple[VelocityCommand, str]:
        """The command to send, and why it was changed ("" if it was not)."""
        if ((grid is None and (points is None or len(points) == 0)) or pose is None
                or (command.speed == 0.0 and command.spin == 0.0)):
            return command, ""
        if self.first_hit(grid, pose, (command.speed, command.spin), points) == math.inf:
            return command, ""
        options = ((("spin_only", (0.0, command.spin)),) if command.spin != 0.0 else ()) + (
            ("stop", (0.0, 0.0)),)
        best, best_hit = "stop", -1.0
        for why, (speed, spin) in options:
            hit = self.first_hit(grid, pose, (speed, spin), points)
            if hit == math.inf:
                return VelocityCommand(command.stamp, speed, spin), why
            if hit >= best_hit:  # a tie goes to the plain stop (listed last)
                best, best_hit = why, hit
        spin = command.spin if best == "spin_only" else 0.0
        return VelocityCommand(command.stamp, 0.0, spin), best

    def take_readings(self, pose, now: float) -> bool:
        """Put new scans and pings in the map frame with ``pose``; True if there were any."""
        scan = self.scan_in.take()
        pings = self.sonar_in.take()
        if pose is None:
            return False
        if scan:
            sensor = sensor_pose(pose.x, pose.y, pose.psi, self.lidar_mount)
            self.readings["scan"] = (now, scan_points(scan[-1], sensor))
        if pings and self.params.sonar_reach_m > 0:
            sensors = [sensor_pose(pose.x, pose.y, pose.psi, m) for m in self.sonar_mounts]
            self.readings["sonar"] = (now, sonar_points(pings[-1], sensors,
                                                        self.sonar_beam_width_rad,
                                                        self.params.sonar_reach_m))
        return bool(scan or pings)

    def points(self, now: float) -> np.ndarray:
        """The raw points of the readings younger than ``points_max_age_s``."""
        fresh = [points for stamp, points in self.readings.values()
                 if now - stamp <= self.params.points_max_age_s]
        return np.concatenate(fresh) if fresh else np.zeros((0, 2))

    def step(self, now: float) -> None:
        pose = self.pose_in.latest()
        if pose is not None and not pose.is_finite:
            pose = None
        fresh = self.take_readings(pose, now)
        grid = self.cspace.grid()  # fused as maps arrive, off the commands' path
        commands = self.cmd_in.take()
        rejudge = fresh and not commands and self._last is not None
        if not (commands or rejudge):
            return  # a pose or a map alone: nothing to judge
        points = self.points(now)
        if rejudge:
            # the last command, judged again with what the sensors see now
            command, sent = self._last
            out, why = self.guard(command, pose, grid, points)
            if (out.speed, out.spin) != (sent.speed, sent.spin) and why:
                self._send(VelocityCommand(now, out.speed, out.spin), why, command, now)
        if commands:
            self.note_command(now, pose)
        for command in commands:
            out, why = self.guard(command, pose, grid, points)
            self._send(out, why, command, now)

    def _send(self, out: VelocityCommand, why: str, command: VelocityCommand,
              now: float) -> None:
        if why == "stop":
            self.stops += 1
        elif why == "spin_only":
            self.spin_only += 1
        self.cmd_out.publish(out)
        self._last = (command, out)
        state = why or "clear"
        if state != self._state:
            self._state = state
            self.status_out.publish(Status(now, self.name, state,
                                           "command would touch an obstacle" if why
                                           else "", (("stops", self.stops),
                                                     ("spin_only", self.spin_only))))
