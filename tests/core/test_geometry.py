"""optctl.core.geometry: angle wrap, rigid transforms, sensor poses, polygon helpers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optctl.core.geometry import (
    compose_poses,
    fit_rigid_2d,
    point_segment_distance,
    points_to_world,
    polygon_edges,
    relative_pose,
    sensor_pose,
    to_local,
    to_world,
    wrap_angle,
)
from optctl.core.robot import MountPose, RobotProfile


@pytest.mark.parametrize("angle,wrapped", [
    (0.0, 0.0), (1.0, 1.0), (-1.0, -1.0), (3.5, 3.5 - 2 * math.pi),
    (-3.5, 2 * math.pi - 3.5), (7.0, 7.0 - 2 * math.pi), (-7.0, 2 * math.pi - 7.0),
    (100.0, 100.0 - 32 * math.pi), (math.pi, -math.pi), (-math.pi, -math.pi)])
def test_wrap_angle_floats_land_in_half_open_range(angle, wrapped):
    out = wrap_angle(angle)
    assert type(out) is float
    assert out == pytest.approx(wrapped, abs=1e-12)
    assert -math.pi <= out < math.pi


def test_wrap_angle_arrays_match_floats_bit_for_bit():
    angles = np.linspace(-20.0, 20.0, 1001)
    out = wrap_angle(angles)
    assert isinstance(out, np.ndarray)
    assert np.all((out >= -math.pi) & (out < math.pi))
    assert out.tolist() == [wrap_angle(float(a)) for a in angles]
    np.testing.assert_allclose(np.cos(out), np.cos(angles), atol=1e-12)
    np.testing.assert_allclose(np.sin(out), np.sin(angles), atol=1e-12)


def test_to_world_and_to_local_are_inverse():
    pose = (2.0, -1.0, 0.7)
    px, py = 0.3, 0.4
    wx, wy = to_world(*pose, px, py)
    # rotate (0.3, 0.4) by 0.7 rad, then shift
    c, s = math.cos(0.7), math.sin(0.7)
    assert (wx, wy) == pytest.approx((2.0 + 0.3 * c - 0.4 * s, -1.0 + 0.3 * s + 0.4 * c))
    assert to_local(*pose, wx, wy) == pytest.approx((px, py), abs=1e-12)
    assert to_world(1.0, 2.0, math.pi / 2, 1.0, 0.0) == pytest.approx((1.0, 3.0))


def test_points_to_world_matches_the_point_transform():
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, -2.0]])
    pose = (-3.0, 4.0, -2.2)
    out = points_to_world(pts, pose)
    assert out.shape == (3, 2)
    for (px, py), row in zip(pts, out, strict=True):
        assert tuple(row) == to_world(*pose, px, py)


def test_sensor_pose_places_the_mount_in_the_world():
    mount = MountPose(x=0.45, y=0.1, yaw=0.3)
    x, y, yaw = sensor_pose(5.0, 1.0, math.pi / 2, mount)
    # facing +y: the mount's forward offset goes along +y, its left offset along -x
    assert (x, y) == pytest.approx((5.0 - 0.1, 1.0 + 0.45))
    assert yaw == pytest.approx(math.pi / 2 + 0.3)
    assert sensor_pose(0.0, 0.0, 0.0, MountPose()) == (0.0, 0.0, 0.0)


def test_point_segment_distance_and_edges():
    assert point_segment_distance((0.0, 1.0), (-1.0, 0.0), (1.0, 0.0)) == 1.0
    assert point_segment_distance((3.0, 4.0), (0.0, 0.0), (0.0, 0.0)) == 5.0
    assert point_segment_distance((2.0, 1.0), (-1.0, 0.0), (1.0, 0.0)) == pytest.approx(
        math.sqrt(2.0))
    square = ((1, 1), (-1, 1), (-1, -1), (1, -1))
    edges = polygon_edges(square)
    assert len(edges) == 4 and edges[-1] == ((1, -1), (1, 1))
    robot = RobotProfile()
    assert robot.inscribed_radius_m == pytest.approx(0.3)
    assert robot.circumscribed_radius_m == pytest.approx(math.hypot(0.7, 0.3))


def test_relative_pose_undoes_compose_poses():
    a, b = (1.0, -2.0, 3.0), (0.5, 0.25, 1.0)
    np.testing.assert_allclose(relative_pose(a, compose_poses(a, b)), b, atol=1e-12)
    x, y, psi = compose_poses(a, relative_pose(a, (4.0, 5.0, -3.0)))
    assert (x, y) == pytest.approx((4.0, 5.0)) and psi == pytest.approx(-3.0)


def test_fit_rigid_2d_recovers_a_known_motion_of_noisy_points():
    rng = np.random.default_rng(0)
    points = rng.uniform(-5, 5, (200, 2))
    motion = (0.7, -1.2, 0.4)
    targets = points_to_world(points, motion) + rng.normal(0, 0.01, (200, 2))
    np.testing.assert_allclose(fit_rigid_2d(points, targets), motion, atol=5e-3)
