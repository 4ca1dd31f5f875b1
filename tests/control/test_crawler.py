"""Path crawler: every segment type, leftover carry, end hold, mid-segment replacement."""

import math

import pytest

from optctl.control.crawler import Crawler, CrawlerParams, PathCrawler
from optctl.core.bus import Bus
from optctl.core.messages import PathList, SpeedNominal
from optctl.core.robot import RobotProfile
from planning import segments as sg

LIM = sg.SegmentLimits(1.0, 1.0, 0.5, 0.5)


def path():
    a = sg.line(0.0, 0.0, 0.0, 1.0, LIM)
    b = sg.arc(*sg.end_pose(a), 0.5, math.pi, LIM)  # radius 2, quarter turn
    c = sg.spin(*sg.end_pose(b), -1.0, LIM)
    d = sg.line(*sg.end_pose(c), 2.0, LIM)
    return (a, b, c, d)


def test_pose_from_distance_on_every_segment_type():
    crawler = Crawler()
    crawler.set_path(path(), 1)
    crawler.advance(0.4, 1.0)
    assert crawler.pose() == pytest.approx((0.4, 0.0, 0.0))
    crawler.advance(0.6 + math.pi / 2, 1.0)  # 1.0 m line, then half the arc (45 deg)
    x, y, psi = crawler.pose()
    assert (crawler.seg_index, psi) == (1, pytest.approx(math.pi / 4))
    assert (x, y) == pytest.approx((1.0 + 2 * math.sin(math.pi / 4),
                                    2 - 2 * math.cos(math.pi / 4)))


def test_leftover_carries_into_next_segment():
    crawler = Crawler()
    crawler.set_path(path(), 1)
    crawler.advance(1.25, 1.0)  # 0.25 m past the line's end
    assert crawler.seg_index == 1
    assert crawler.lseg == pytest.approx(0.25)


def test_spin_progresses_in_radians_and_end_is_held():
    crawler = Crawler()
    crawler.set_path(path(), 1)
    crawler.advance(1.0 + math.pi, 1.0)  # exactly the line and the arc: at the spin
    crawler.advance(0.0, 0.0)
    assert crawler.seg_index == 2
    crawler.advance(0.5, 0.5)
    assert crawler.pose()[2] == pytest.approx(math.pi / 2 - 0.5)
    crawler.advance(100.0, 1.0)  # past the spin: radians do not carry into metres
    assert (crawler.seg_index, crawler.lseg, crawler.done) == (3, 0.0, False)
    crawler.advance(100.0, 1.0)
    assert crawler.done
    assert crawler.pose() == pytest.approx(sg.end_pose(path()[-1]))
    crawler.advance(5.0, 1.0)
    assert crawler.pose() == pytest.approx(sg.end_pose(path()[-1]))


def test_stop_a_hair_short_snaps_to_next_segment():
    crawler = Crawler(snap_tolerance=1e-4)
    crawler.set_path(path(), 1)
    crawler.advance(1.0 - 5e-5, 0.0)
    assert (crawler.seg_index, crawler.lseg) == (1, 0.0)


def test_a_path_planned_from_the_robot_is_entered_at_its_start():
    """The robot was held 0.6 m back while the desired pose went on; the planner's path
    from the robot passes right by that desired pose, but the crawler must start it where
    the robot is, or the robot stays out of reach for good."""
    crawler = Crawler()
    crawler.set_path(path(), 1)
    crawler.advance(0.6, 1.0)
    from_robot = (sg.line(0.0, 0.01, 0.0, 5.0, LIM),)
    crawler.set_path(from_robot, 2, from_start=True)
    assert (crawler.seg_index, crawler.lseg) == (0, 0.0)
    assert crawler.pose()[:2] == pytest.approx((0.0, 0.01))


def test_replacement_mid_segment_continues_without_jump():
    crawler = Crawler()
    crawler.set_path(path(), 1)
    crawler.advance(0.6, 1.0)
    before = crawler.pose()
    # a new plan from (-1, 0.01) along x: the nearest point is 1.6 m along its first line
    new = (sg.line(-1.0, 0.01, 0.0, 5.0, LIM),)
    crawler.set_path(new, 2)
    after = crawler.pose()
    assert crawler.lseg == pytest.approx(1.6)
    assert math.hypot(after[0] - before[0], after[1] - before[1]) <= 0.011


def test_node_rejects_bad_input_and_advances_by_speed_dt():
    bus = Bus()
    node = PathCrawler(CrawlerParams(), RobotProfile()).bind(bus)
    states = []
    bus.on("crawler_des_state", states.append)
    bus.publish("path_list", PathList(0.0, 1, ()))
    bus.publish("path_list", PathList(0.0, 2, (sg.line(0, 0, 0, 0.0, LIM),
                                               sg.line(0, 0, 0, 1.0, LIM))))
    node.step(0.0)
    bus.publish("speed_nominal", SpeedNominal(0.0, 2, 0.5))
    node.step(0.02)
    node.step(0.04)
    bus.publish("speed_nominal", SpeedNominal(0.04, 2, math.nan))
    node.step(0.06)
    node.step(0.05)  # time going backwards
    assert node.rejected["empty_path"] == 1 and node.rejected["time"] == 1
    assert node.rejected["speed"] >= 1
    # the zero-length first segment is passed through; 2 steps x 0.5 m/s x 0.02 s
    assert (states[-1].seg_index, states[-1].lseg_des) == (1, pytest.approx(0.02))
