"""The node registry: each stack node's name, config section and factory, and the ``Config``
they make up (a section per node, as Nav2 does, plus the robot profile).

``build_node(name, config)`` is the one place a node of the stack is constructed, so ``optctl
run``, ``optctl node``, ``optctl replay`` and the distributed run all build the same nodes.
Each node module owns its parameters dataclass; this module only gathers them. What a run
knows beyond the file (the mission, a simulated start, the simulated world's datum, the
simulated clock) is handed to the factories as a :class:`RunContext`, never written into a
node's section.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from optctl.app.faults import FaultParams
from optctl.control.collision_guard import CollisionGuard, CollisionGuardParams
from optctl.control.crawler import CrawlerParams, PathCrawler
from optctl.control.speed_profiler import SpeedProfiler, SpeedProfilerParams
from optctl.control.steering import Steering, SteeringParams
from optctl.core.camera_model import CameraParams, intrinsics_for
from optctl.core.config import load_file, param
from optctl.core.errors import UserError
from optctl.core.geodesy import Datum
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from perception.lidar_mapper import LidarMapperNode, LidarMapperParams
from perception.pose_estimator import PoseEstimatorNode, PoseEstimatorParams
from perception.scan_localizer import ScanLocalizer, localization_mapper, prior_localization_mapper
from perception.sonar_mapper import SonarMapperNode, SonarMapperParams
from perception.static_map import StaticMapNode, StaticMapParams, WallMask
from perception.vision.mapper import VisionMapperNode, VisionMapperParams
from planning.footprint import FootprintPolicy, FootprintPolicyParams
from planning.goal_publisher import GoalPublisher, GoalPublisherParams, GoalSpec
from planning.planner import PathPlanner, PlannerParams
from robot_io.driver_params import DriversParams
from robot_io.formats.map_server import read_map_yaml
from robot_io.sim.params import SimParams
from robot_io.transport import TransportParams


@dataclass(frozen=True)
class Config:
    """The whole configuration file: one section per node plus the robot profile."""

    robot: RobotProfile = param(default_factory=RobotProfile)
    #: the map frame's origin on the earth (estimator, GPS goals, the simulated GPS)
    datum: Datum = param(default_factory=Datum)
    #: how every footprint check reads the maps (planner, lattice, profiler, guard)
    footprint: FootprintPolicyParams = param(default_factory=FootprintPolicyParams)
    sim: SimParams = param(default_factory=SimParams)
    goal_publisher: GoalPublisherParams = param(default_factory=GoalPublisherParams)
    pose_estimator: PoseEstimatorParams = param(default_factory=PoseEstimatorParams)
    lidar_mapper: LidarMapperParams = param(default_factory=LidarMapperParams)
    sonar_mapper: SonarMapperParams = param(default_factory=SonarMapperParams)
    #: a prior map, fused with the live maps (Nav2's static layer)
    static_map: StaticMapParams = param(default_factory=StaticMapParams)
    planner: PlannerParams = param(default_factory=PlannerParams)
    crawler: CrawlerParams = param(default_factory=CrawlerParams)
    speed_profiler: SpeedProfilerParams = param(default_factory=SpeedProfilerParams)
    steering: SteeringParams = param(default_factory=SteeringParams)
    collision_guard: CollisionGuardParams = param(default_factory=CollisionGuardParams)
    camera: CameraParams = param(default_factory=CameraParams)
    vision_mapper: VisionMapperParams = param(default_factory=VisionMapperParams)
    drivers: DriversParams = param(default_factory=DriversParams)
    transport: TransportParams = param(default_factory=TransportParams)
    faults: FaultParams = param(default_factory=FaultParams)


def load_config(path=None) -> Config:
    """The shipped defaults, overridden by the YAML file at ``path`` if given."""
    return Config() if path is None else load_file(path, Config, base=Config())


def footprint_policy(config: Config) -> FootprintPolicy:
    """The configured footprint policy for path checks (one per node: it caches per map)."""
    return FootprintPolicy(config.robot, config.footprint)


@dataclass(frozen=True, kw_only=True)
class RunContext:
    """What a run knows beyond the config file, handed to the node factories.

    ``mission``: the goal publisher's sub-goals (None: its section's); ``start``: the pose
    (x, y, psi) a simulated robot is set down at: the pose estimator starts there unless its
    section gives an initial pose; ``world_datum``: where the simulated world lies (latitude,
    longitude), the map frame's datum when the config's ``datum`` gives none;
    ``simulated_time``: the nodes run on the simulated clock (steering's MPC then keeps
    only its iteration cap, see ``SIMULATED_TIME_BUDGET_MS``).
    """

    mission: tuple | None = None
    start: tuple[float, float, float] | None = None
    world_datum: tuple[float, float] | None = None
    simulated_time: bool = False

    def datum(self, config: Config) -> tuple[float, float] | None:
        """The map frame's datum: the config's, else the simulated world's, else None
        (the first GPS fix)."""
        return config.datum.point or self.world_datum


#: each stack node's factory, in the order the simulated executor steps them at one instant:
#: estimate, map, then plan, crawl, profile, steer (so a command uses this instant's data)
NODE_FACTORIES: dict[str, Callable[[Config, RunContext], Node]] = {
    "static_map": lambda c, run: StaticMapNode(c.static_map, read_prior_map(c.static_map),
                                               c.lidar_mapper.grid, c.robot),
    "pose_estimator": lambda c, run: PoseEstimatorNode(c.pose_estimator, c.robot,
                                                       datum=run.datum(c), start=run.start,
                                                       localizer=scan_localizer(c, run)),
    "lidar_mapper": lambda c, run: LidarMapperNode(c.lidar_mapper, c.robot,
                                                   prior=prior_wall_mask(c.static_map)),
    "sonar_mapper": lambda c, run: SonarMapperNode(c.sonar_mapper, c.robot),
    "vision_mapper": lambda c, run: VisionMapperNode(c.vision_mapper, c.robot,
                                                     intrinsics_for(c.camera)),
    "goal_publisher": lambda c, run: GoalPublisher(c.goal_publisher, c.robot,
                                                   mission=run.mission, datum=run.datum(c)),
    "planner": lambda c, run: PathPlanner(c.planner, c.robot, policy=footprint_policy(c)),
    "crawler": lambda c, run: PathCrawler(c.crawler, c.robot),
    "speed_profiler": lambda c, run: SpeedProfiler(
        c.speed_profiler, c.robot, policy=footprint_policy(c),
        preview_steps=c.steering.horizon_steps, preview_dt_s=c.steering.horizon_dt_s),
    "steering": lambda c, run: Steering(c.steering, c.robot, cmd_topic="cmd_vel/steering",
                                        simulated_time=run.simulated_time),
    "collision_guard": lambda c, run: CollisionGuard(c.collision_guard, c.robot,
                                                     sonar_beam_width_rad=(
                                                         c.sonar_mapper.beam_width_rad),
                                                     policy=FootprintPolicy.for_rollouts(
                                                         c.robot, c.footprint,
                                                         c.collision_guard.padding_steps)),
}
STACK_NODES = tuple(NODE_FACTORIES)


def scan_localizer(config: Config, run: RunContext) -> ScanLocalizer | None:
    """The pose estimator's scan matching (``pose_estimator.scan_matching``; auto: on when
    the run has a LIDAR): against the prior map when there is one (``static_map.file``),
    else against a map of its own about the start; None: off."""
    mode = config.pose_estimator.scan_matching
    lidar = config.drivers.lidar != "none"
    if mode == "on" and not lidar:
        raise UserError("pose_estimator.scan_matching is on but drivers.lidar is none: "
                        "there are no scans to match")
    if mode == "off" or not lidar:
        return None
    if config.static_map.file:
        mapper = prior_localization_mapper(config.lidar_mapper, config.robot,
                                           read_prior_map(config.static_map),
                                           config.static_map.occupied_from,
                                           config.static_map.unknown_is_obstacle)
        return ScanLocalizer(mapper, config.pose_estimator.scan_matcher, prior=True)
    center = (0.0, 0.0) if run.start is None else tuple(run.start[:2])
    return ScanLocalizer(localization_mapper(config.lidar_mapper, config.robot, center),
                         config.pose_estimator.scan_matcher)


def read_prior_map(params: StaticMapParams):
    """The map file ``static_map.file`` names; UserError (one line) if there is none or it
    is not a map_server map. Read once however many nodes take it, again only when the
    file changed."""
    if not params.file:
        raise UserError("static_map.file is empty: give a map_server YAML (--map)")
    path = Path(params.file).resolve()
    try:
        version = path.stat().st_mtime_ns
    except OSError:
        version = None  # the reader says what is wrong
    return _read_map(str(path), version)


@functools.lru_cache(maxsize=2)
def _read_map(path: str, version: int | None):
    return read_map_yaml(path)


def prior_wall_mask(params: StaticMapParams) -> WallMask | None:
    """The prior map's walls for the LIDAR mapper (None without a prior map)."""
    if not params.file:
        return None
    return WallMask.of(read_prior_map(params), params.occupied_from, params.unknown_is_obstacle)


def build_node(name: str, config: Config, run: RunContext | None = None) -> Node:
    """A stack node by its name (see ``STACK_NODES``), configured from ``config`` and what
    the run knows besides (``run``)."""
    factory = NODE_FACTORIES.get(name)
    if factory is None:
        raise UserError(f"unknown node {name!r} (nodes: {', '.join(STACK_NODES)})")
    return factory(config, run or RunContext())


def mission_of(goals) -> tuple:
    """The goal publisher's mission (a sequence of single-pose sub-goals) from Goals."""
    return tuple((GoalSpec(g.x, g.y, g.psi, tolerance_m=None),) for g in goals)
