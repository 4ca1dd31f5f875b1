"""The yardstick of optimal_time_ratio: the time-optimal way to a goal with the world known."""

import math

from optctl.app.optimum import optimal_time_s
from optctl.app.registry import Config
from optctl.control.speed_plan import plan
from optctl.core.messages import Goal, PoseGoal
from optctl.core.robot import Limits
from planning import segments as sg
from robot_io.sim.scene import Pose2D, Wall
from robot_io.sim.world import World

CONFIG = Config()


def room(inner_walls=()):
    walls = [Wall(start=(0.0, 0.0), end=(12.0, 0.0)), Wall(start=(12.0, 0.0), end=(12.0, 8.0)),
             Wall(start=(12.0, 8.0), end=(0.0, 8.0)), Wall(start=(0.0, 8.0), end=(0.0, 0.0)),
             *inner_walls]
    return World(name="room", walls=walls, start=Pose2D(2.0, 4.0, 0.0),
                 bounds=(0.0, 0.0, 12.0, 8.0))


def goal_at(x, y):
    return PoseGoal(0.0, 1, (Goal(x, y, None),))


def test_an_open_room_takes_the_straight_line_at_full_profile():
    limits = Limits.from_robot(CONFIG.robot)
    straight = plan([sg.line(2.0, 4.0, 0.0, 8.0, sg.SegmentLimits.from_profile(CONFIG.robot))],
                    limits).time_s()
    optimum = optimal_time_s(room(), CONFIG, goal_at(10.0, 4.0), (2.0, 4.0, 0.0), 0.0)
    assert math.isclose(optimum, straight, rel_tol=0.03)


def test_a_wall_in_the_way_costs_the_detour_and_a_sealed_goal_has_none():
    wall = Wall(start=(6.0, 1.5), end=(6.0, 8.0))  # the way round is by y < 1.5
    blocked = optimal_time_s(room([wall]), CONFIG, goal_at(10.0, 4.0), (2.0, 4.0, 0.0), 0.0)
    open_room = optimal_time_s(room(), CONFIG, goal_at(10.0, 4.0), (2.0, 4.0, 0.0), 0.0)
    assert blocked > open_room + 4.0 / CONFIG.robot.max_speed_mps
    sealed = Wall(start=(6.0, 0.0), end=(6.0, 8.0))
    assert optimal_time_s(room([sealed]), CONFIG, goal_at(10.0, 4.0), (2.0, 4.0, 0.0),
                          0.0) is None
