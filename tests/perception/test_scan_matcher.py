"""The scan matcher on simulated scans of known worlds: a room it must find itself in, a
corridor that says nothing along its axis, scans too poor to match."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optctl.core.messages import LaserScan
from optctl.core.robot import MountPose, RobotProfile
from perception.grid import GridParams
from perception.lidar_mapper import LidarMapper, LidarMapperParams
from perception.scan_matcher import LikelihoodField, ScanMatcher, scan_points
from robot_io.sim.scene import Box, Wall
from robot_io.sim.world import World

FOV_RAD = 1.5 * math.pi
BEAMS = 361
#: the prediction's uncertainty after a 1 m, 0.6 rad step of raw odometry
STEP = (1.0, 0.0, 0.6)


def room() -> World:
    walls = [Wall(start=a, end=b, thickness_m=0.1) for a, b in (
        ((-5, -4), (5, -4)), ((5, -4), (5, 4)), ((5, 4), (-5, 4)), ((-5, 4), (-5, -4)))]
    boxes = [Box(x=2.0, y=1.5, size=(0.6, 0.4), yaw=0.3),
             Box(x=-2.5, y=-1.0, size=(1.0, 0.5), yaw=0.0),
             Box(x=-1.0, y=2.5, size=(0.3, 0.3), yaw=0.7)]
    return World(name="room", walls=walls, boxes=boxes)


def corridor() -> World:
    """2 m wide and 60 m long: from its middle a 30 m laser sees no end."""
    return World(name="corridor", walls=[
        Wall(start=(-30, -1), end=(30, -1), thickness_m=0.1),
        Wall(start=(-30, 1), end=(30, 1), thickness_m=0.1)])


def scan(world: World, pose, seed: int, beams: int = BEAMS) -> LaserScan:
    rng = np.random.default_rng(seed)
    increment = FOV_RAD / (beams - 1)
    angles = -FOV_RAD / 2 + increment * np.arange(beams)
    ranges = world.raycast(pose[0], pose[1], angles + pose[2], 30.0) + rng.normal(0, 0.01,
                                                                                  beams)
    return LaserScan(0.0, -FOV_RAD / 2, increment, ranges.astype(np.float32), 0.05, 30.0)


def mapped(world: World, poses) -> LidarMapper:
    mapper = LidarMapper(LidarMapperParams(grid=GridParams(resolution_m=0.05,
                                                           initial_size_m=70.0)),
                         RobotProfile(lidar_mount=MountPose()))
    for seed, pose in enumerate(poses):
        mapper.integrate(scan(world, pose, seed), pose)
    return mapper


@pytest.fixture(scope="module")
def room_map() -> LidarMapper:
    return mapped(room(), [(0, 0, 0), (1, 0.5, 1.0), (-1, -0.5, 2.0), (0.5, -1, 3.5),
                           (-2, 1, 4.5)])


@pytest.mark.parametrize("offset", [(0.2, -0.15, 0.1), (-0.3, 0.3, -0.3), (0.4, 0.1, 0.4),
                                    (0.0, 0.0, 0.0)])
def test_a_displaced_room_scan_is_found_within_2_cm_and_half_a_degree(room_map, offset):
    truth = (0.3, 0.2, 0.4)
    matcher = ScanMatcher()
    field = LikelihoodField(room_map.grid, matcher.params.max_distance_m)
    predicted = tuple(t + o for t, o in zip(truth, offset, strict=True))
    result = matcher.match(matcher.points(scan(room(), truth, seed=99)), predicted, field,
                           matcher.prior_covariance(STEP))
    assert result.accepted and result.reason is None and result.score > 0.9
    assert math.hypot(result.pose[0] - truth[0], result.pose[1] - truth[1]) < 0.02
    assert abs(math.remainder(result.pose[2] - truth[2], 2 * math.pi)) < math.radians(0.5)
    assert np.all(np.sqrt(np.diag(result.covariance)) < [0.03, 0.03, 0.01])  # sure of it


@pytest.mark.parametrize("offset", [(0.2, -0.15, 0.1), (-0.3, 0.3, -0.3), (0.45, 0.1, 0.45)])
def test_a_corridor_keeps_the_prediction_along_its_axis_with_a_large_covariance(offset):
    mapper = mapped(corridor(), [(x, 0.1 * math.sin(x), 0.7 * x) for x in
                                 np.arange(-10.0, 10.0, 0.5)])
    truth = (0.3, 0.2, 0.4)
    matcher = ScanMatcher()
    field = LikelihoodField(mapper.grid, matcher.params.max_distance_m)
    predicted = tuple(t + o for t, o in zip(truth, offset, strict=True))
    prior = matcher.prior_covariance(STEP)
    result = matcher.match(matcher.points(scan(corridor(), truth, seed=99)), predicted,
                           field, prior)
    assert result.accepted
    # across the corridor and in yaw the scan is believed; along it, the prediction is kept
    assert abs(result.pose[1] - truth[1]) < 0.02
    assert abs(math.remainder(result.pose[2] - truth[2], 2 * math.pi)) < math.radians(0.5)
    assert abs(result.pose[0] - predicted[0]) < 0.02  # no jump
    values, vectors = np.linalg.eigh(result.covariance[:2, :2])
    assert abs(vectors[0, -1]) > 0.99  # the largest axis is the corridor's
    assert math.sqrt(values[-1]) > 0.5 * math.sqrt(prior[0, 0])  # as unsure as odometry
    assert values[0] < 0.05 * values[-1]  # across it, a fraction of that


def test_too_few_returns_or_no_map_is_rejected_at_the_prediction(room_map):
    matcher = ScanMatcher()
    field = LikelihoodField(room_map.grid, matcher.params.max_distance_m)
    predicted = (0.5, 0.3, 0.2)
    sparse = scan(room(), (0.3, 0.2, 0.4), seed=1, beams=12)
    result = matcher.match(matcher.points(sparse), predicted, field)
    assert (result.accepted, result.reason, result.pose) == (False, "too_few_returns",
                                                             predicted)
    np.testing.assert_allclose(result.covariance, matcher.prior_covariance())
    empty = LikelihoodField(mapped(room(), []).grid)
    result = matcher.match(matcher.points(scan(room(), predicted, seed=2)), predicted, empty)
    assert (result.accepted, result.reason, result.pose) == (False, "no_map", predicted)
    away = matcher.match(matcher.points(scan(room(), (0.3, 0.2, 0.4), seed=3)),
                         (30.0, 30.0, 0.0), field)  # far off the map: nothing explained
    assert not away.accepted and away.reason == "weak_match" and away.pose == (30.0, 30.0,
                                                                               0.0)


def test_the_field_kept_up_to_date_box_by_box_equals_a_rebuild():
    world = room()
    mapper = mapped(world, [(0, 0, 0)])
    field = LikelihoodField(mapper.grid, 0.5)
    for seed, pose in enumerate([(1, 0.5, 1.0), (-1, -0.5, 2.0), (0.5, -1, 3.5)]):
        mapper.integrate(scan(world, pose, seed), pose)
        field.update(*mapper.changed_box)
    fresh = LikelihoodField(mapper.grid, 0.5)
    np.testing.assert_array_equal(field.distance, fresh.distance)
    np.testing.assert_array_equal(field.levels, fresh.levels)
    assert field.distance.min() == 0.0 and field.distance.max() == pytest.approx(0.5)
    assert 0.0 < np.mean(field.distance < 0.5) < 0.1  # walls and a band around them


def test_scan_points_are_the_returns_thinned_to_one_per_square():
    s = LaserScan(0.0, 0.0, 0.001, np.array([1.01, 1.01, np.inf, 0.01, 2.0, np.nan]), 0.05,
                  10.0)
    assert len(scan_points(s)) == 3  # no-return, below range_min and NaN left out
    assert len(scan_points(s, max_range_m=1.5)) == 2
    assert len(scan_points(s, spacing_m=0.05)) == 2  # the first two share a square


def test_a_match_the_prediction_cannot_explain_is_gated_not_jumped_to(room_map):
    """Odometry that claims 5 cm and 3° while the scan fits 0.35 m and 17° away."""
    matcher = ScanMatcher()
    field = LikelihoodField(room_map.grid, matcher.params.max_distance_m)
    truth, predicted = (0.3, 0.2, 0.4), (0.55, -0.05, 0.7)
    points = matcher.points(scan(room(), truth, seed=99))
    result = matcher.match(points, predicted, field, np.diag([0.05, 0.05, 0.05]) ** 2)
    assert (result.accepted, result.reason, result.pose) == (False, "gated", predicted)
    trusting = matcher.match(points, predicted, field, matcher.prior_covariance(STEP))
    assert trusting.accepted and math.dist(trusting.pose[:2], truth[:2]) < 0.02
