"""Assemble the simulator: a world, the robot model, the physics node and the sensors.

``build_simulation(world, profile, params, seed)`` gives a :class:`Simulation` whose ``nodes`` (in
a fixed order: physics first, so sensors stepped at the same instant see the new state) go
to an executor beside the stack's nodes. All randomness comes from one
``numpy.random.SeedSequence(seed)``, spawned per component in a fixed order that does not
depend on which sensors are switched on, so a seed names one run bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from optctl.core.errors import UserError
from optctl.core.messages import GroundTruth
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from robot_io.sim.params import SIM_DATUM, SimParams
from robot_io.sim.robot import DiffDriveModel, SimRobot
from robot_io.sim.scene import Pose2D
from robot_io.sim.sensors import SimGps, SimLidar, SimOdometry, SimSonar
from robot_io.sim.world import World

#: seed streams, in spawn order (never reorder: it would change every seeded run)
COMPONENTS = ("robot", "lidar", "sonar", "gps", "odometry")
SENSORS = ("odometry", "lidar", "sonar", "gps")


@dataclass
class Simulation:
    world: World
    robot: DiffDriveModel
    robot_node: SimRobot
    nodes: list[Node]
    lidar: SimLidar | None = None
    sonar: SimSonar | None = None
    gps: SimGps | None = None
    odometry: SimOdometry | None = None
    rngs: dict[str, np.random.Generator] = field(default_factory=dict)
    #: (latitude, longitude) of the world's origin, the datum of the simulated GPS's fixes
    datum: tuple[float, float] = SIM_DATUM

    @property
    def collisions(self) -> int:
        """Contacts of the footprint with the world so far."""
        return self.robot_node.collisions

    @property
    def in_contact(self) -> bool:
        return self.robot_node.in_contact

    def ground_truth(self, stamp: float | None = None) -> GroundTruth:
        s = self.robot.state
        return GroundTruth(stamp=self.robot.time_s if stamp is None else stamp, x=s.x, y=s.y,
                           psi=s.psi, speed=s.speed, spin=s.spin,
                           collided=self.robot_node.in_contact)

    def distance_to(self, x: float, y: float) -> float:
        s = self.robot.state
        return math.hypot(x - s.x, y - s.y)


def _as_pose(start) -> Pose2D:
    if isinstance(start, Pose2D):
        return start
    x, y, *rest = start
    return Pose2D(x=float(x), y=float(y), psi=float(rest[0]) if rest else 0.0)


def check_goal(world: World, profile: RobotProfile, goal) -> None:
    """Refuse (UserError) a goal (x, y, tolerance_m) outside the world's bounds, or where the
    robot cannot stand within its tolerance at any heading: every footprint holds the
    inscribed disk, so a centre within ``tolerance_m`` of the goal puts a disk of radius
    inscribed - tolerance about the goal under the body; that one touching an obstacle,
    no such pose fits (never refuses a goal the robot can reach)."""
    x, y = float(goal.x), float(goal.y)
    xmin, ymin, xmax, ymax = world.bounds
    if not (xmin <= x <= xmax and ymin <= y <= ymax):
        raise UserError(f"goal ({x:g}, {y:g}) is outside world {world.name!r} (x {xmin:g} "
                        f"to {xmax:g}, y {ymin:g} to {ymax:g})")
    tolerance = float(getattr(goal, "tolerance_m", 0.0) or 0.0)
    # a 16-gon inside that circle (a point's worth at least)
    r = max(profile.inscribed_radius_m - tolerance, 1e-3) * math.cos(math.pi / 16)
    a = np.arange(16) * (math.pi / 8)
    if world.collides(np.column_stack((x + r * np.cos(a), y + r * np.sin(a))), 0.0):
        raise UserError(f"goal ({x:g}, {y:g}) is inside an obstacle of world "
                        f"{world.name!r}: the robot cannot stand within {tolerance:g} m of "
                        "it")


def build_simulation(world: World, profile: RobotProfile, params: SimParams, seed: int = 0,
                     start=None, sensors: tuple[str, ...] = SENSORS,
                     datum: tuple[float, float] | None = None, goals=()) -> Simulation:
    """The simulator's nodes for ``world``, robot at ``start`` (Pose2D or (x, y[, psi]);
    default: the world's start pose). ``sensors`` picks from ``SENSORS``. The world's origin
    lies at ``datum`` (latitude, longitude; None: ``SIM_DATUM``). ``goals`` are refused as
    a start is (see :func:`check_goal`)."""
    unknown = set(sensors) - set(SENSORS)
    if unknown:
        raise UserError(f"unknown simulated sensor(s): {', '.join(sorted(unknown))}")
    pose = _as_pose(start) if start is not None else world.start
    if pose is None:
        raise UserError(f"world {world.name!r} has no start pose: give one (--start x,y,psi)")
    if world.collides_pose(profile.footprint, pose.x, pose.y, pose.psi, 0.0):
        raise UserError(f"start pose ({pose.x:g}, {pose.y:g}, {pose.psi:g}) puts the robot's "
                        f"footprint into an obstacle of world {world.name!r}")
    for goal in goals:
        for alternative in getattr(goal, "alternatives", (goal,)):
            check_goal(world, profile, alternative)
    streams = np.random.SeedSequence(seed).spawn(len(COMPONENTS))
    rngs = {name: np.random.default_rng(s) for name, s in zip(COMPONENTS, streams, strict=True)}
    model = DiffDriveModel(profile, wheel_noise=params.wheel_slip_noise, rng=rngs["robot"])
    model.reset(pose.x, pose.y, pose.psi)
    robot_node = SimRobot(params, profile, world, model)
    sim = Simulation(world=world, robot=model, robot_node=robot_node, nodes=[robot_node],
                     rngs=rngs, datum=SIM_DATUM if datum is None else tuple(datum))
    if "odometry" in sensors:
        sim.odometry = SimOdometry(params.odometry, profile, model, rngs["odometry"])
        sim.nodes.append(sim.odometry)
    if "lidar" in sensors:
        sim.lidar = SimLidar(params.lidar, profile, world, model, rngs["lidar"])
        sim.nodes.append(sim.lidar)
    if "sonar" in sensors:
        sim.sonar = SimSonar(params.sonar, profile, world, model, rngs["sonar"])
        sim.nodes.append(sim.sonar)
    if "gps" in sensors and params.gps.enabled:
        sim.gps = SimGps(params.gps, profile, model, rngs["gps"], datum=sim.datum)
        sim.nodes.append(sim.gps)
    return sim
