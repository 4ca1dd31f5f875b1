"""The time a goal would take with the whole world known: the yardstick of
``optimal_time_ratio``.

The planner plans on the simulator's true occupancy at the moment the goal became current
(inflated as the mappers inflate, nothing unknown) from the robot's true pose then, for the
shortest way the footprint fits (no clearance cost, no margin it does not need, an exact
search), and the speed profiler's time-optimal schedule drives that path at the robot's
limits. Where every shortest way hugs a corner the body cannot round (a door taken on the
diagonal), the planner's own way on the true map is the yardstick: longer than the
shortest the body fits, so the ratio is then a little flattering, never a goal called
unreachable that the robot can reach. A run's time against this counts
every detour, wait and replan, which the time-optimal traversal of the last plan alone
cannot (a robot that explores a dead end first could score below 1).
"""

from __future__ import annotations

import numpy as np

from optctl.app.registry import Config, footprint_policy
from optctl.control.speed_plan import Limits, plan
from optctl.core.messages import CSpaceGrid, PoseGoal
from perception.inflation import inflate
from perception.mapper_base import cost_model
from planning.planner import GridPlanner


def optimal_time_s(world, config: Config, goal: PoseGoal,
                   start: tuple[float, float, float], at_s: float) -> float | None:
    """Time-optimal seconds from ``start`` to ``goal`` on ``world`` as it is at ``at_s``;
    None when even the true world has no path (an unreachable goal)."""
    grid_params = config.lidar_mapper.grid
    truth = world.occupancy(grid_params.resolution_m, t=at_s)
    occupied = truth.cells == 100
    cspace = CSpaceGrid(at_s, truth.resolution_m, truth.origin_x, truth.origin_y,
                        inflate(occupied, np.ones_like(occupied),
                                cost_model(grid_params, config.robot)))
    policy = footprint_policy(config)  # one for both planners: its masks are per map
    for make in (GridPlanner.shortest_way, GridPlanner):  # the second only if needed
        result = make(config.planner, config.robot, policy).plan(cspace, start,
                                                                 goal.alternatives)
        if result.state == "ok" and result.segments:
            return plan(list(result.segments), Limits.from_robot(config.robot)).time_s()
    return None
