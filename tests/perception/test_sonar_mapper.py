"""Sonar cone model: free inside the cone, occupied on the arc, max range clears only."""

from __future__ import annotations

import math

import numpy as np

from optctl.core.bus import Bus
from optctl.core.messages import CSpaceGrid, PoseEstimate, SonarPings
from optctl.core.robot import MountPose, RobotProfile
from perception.sonar_mapper import SonarMapper, SonarMapperNode, SonarMapperParams

ONE = RobotProfile(sonar_mounts=(MountPose(x=0.2, yaw=0.0),))


def value_at(m, x, y):
    col, row = np.floor(m.grid.to_cells(x, y)).astype(int)
    return m.grid.logodds[row, col]


def polar(r, bearing, origin=(0.2, 0.0)):
    return origin[0] + r * math.cos(bearing), origin[1] + r * math.sin(bearing)


def test_echo_marks_the_arc_and_frees_the_cone():
    m = SonarMapper(SonarMapperParams(), ONE)
    half = 0.2  # default beam width 0.4 rad
    # one echo's evidence is spread over the arc: it takes several views of the wall 2 m
    # ahead (the robot backing away 6 cm a ping) to mark it
    for k in range(8):
        back = 0.06 * k
        assert m.integrate(SonarPings(0.0, [2.0 + back], 0.1, 5.0), (-back, 0.0, 0.0)) is None
    assert value_at(m, *polar(2.0, 0.0)) > m.grid.model.occupied_above  # on the axis
    assert value_at(m, *polar(2.0, 0.15)) > 0  # across the arc, weighted down
    assert value_at(m, *polar(1.0, 0.1)) < m.grid.model.free_below  # inside the cone
    assert value_at(m, *polar(2.5, 0.0)) == 0  # beyond the echo: unseen
    assert value_at(m, *polar(1.0, half + 0.15)) == 0  # outside the cone
    assert m.grid.occupied().sum() > 5


def test_one_view_counts_as_one_observation():
    params = SonarMapperParams()
    m = SonarMapper(params, ONE)
    for _ in range(params.pings_per_view):  # a near wall, seen from where the robot stands
        m.integrate(SonarPings(0.0, [0.5], 0.1, 5.0), (0.0, 0.0, 0.0))
    axis = value_at(m, *polar(0.5, 0.0))
    assert axis > m.grid.model.occupied_above
    before = m.grid.logodds.copy()
    for k in range(100):  # the same view again (range noise within the uncertainty)
        m.integrate(SonarPings(0.0, [0.5 + 0.04 * (-1) ** k], 0.1, 5.0), (0.0, 0.01, 0.05))
    assert m.repeated_pings == 100
    assert value_at(m, *polar(0.5, 0.0)) == axis  # the arc got nothing more
    assert np.all(m.grid.logodds <= before)  # the cone's free part counted each time
    assert value_at(m, *polar(0.3, 0.0)) == m.grid.model.lo
    # moved, turned or a new range: a new view, whose arc counts
    step = 1.5 * params.view_change_m
    for pose, r in (((step, 0.0, 0.0), 0.5 - step),
                    ((0.0, 0.0, 1.5 * params.view_change_rad), 0.5), ((0.0, 0.0, 0.0), 0.3)):
        before = m.grid.logodds.copy()
        m.integrate(SonarPings(0.0, [r], 0.1, 5.0), pose)
        assert (m.grid.logodds > before).any()
    assert m.repeated_pings == 100


def test_max_range_clears_only_and_bad_pings_are_counted():
    m = SonarMapper(SonarMapperParams(), ONE)
    m.integrate(SonarPings(0.0, [5.0], 0.1, 5.0), (0.0, 0.0, 0.0))
    assert not m.grid.occupied().any()
    assert value_at(m, *polar(4.5, 0.0)) < 0
    before = m.grid.logodds.copy()
    assert m.integrate(SonarPings(0.0, [math.nan], 0.1, 5.0), (0.0, 0.0, 0.0)) is None
    assert m.integrate(SonarPings(0.0, [-1.0], 0.1, 5.0), (0.0, 0.0, 0.0)) is None
    assert m.bad_pings == 2
    assert m.integrate(SonarPings(0.0, [1.0, 2.0], 0.1, 5.0), (0, 0, 0)) == "sonar_count"
    assert m.integrate(SonarPings(0.0, [1.0], 0.1, 5.0), (0, math.nan, 0)) == "bad_pose"
    np.testing.assert_array_equal(m.grid.logodds, before)


def test_ring_node_maps_a_wall_in_the_world_frame():
    params = SonarMapperParams()
    node = SonarMapperNode(params, RobotProfile())  # default 8-sonar ring, radius 0.3
    bus = Bus()
    node.bind(bus)
    maps = []
    bus.on("cspace/sonar", maps.append)
    # robot at (1, 1) facing +y, backing away from a wall 2 m ahead of the front sonar:
    # y = 1 + 0.3 + 2
    for k in range(12):
        t = 0.1 * k
        back = 0.06 * k
        bus.publish("pose_actual", PoseEstimate(t, 1.0, 1.0 - back, math.pi / 2))
        ranges = np.full(8, 5.0)
        ranges[0] = 2.0 + back
        bus.publish("sonar_pings", SonarPings(t, ranges, 0.1, 5.0))
        node.step(t)
    assert node.integrated == 12 and not node.rejected
    assert value_at(node.mapper, 1.0, 3.3) > params.grid.occupied_above
    assert isinstance(maps[0], CSpaceGrid) and maps[0].source == "sonar"
    node.cspace.refresh()
    assert CSpaceGrid(0.0, 0.05, node.grid.origin_x, node.grid.origin_y,
                      node.cspace.cells).cost_at(1.0, 3.3) == 100
