"""Segment geometry of DESIGN.md §4: lines, arcs, spins, continuity, conversion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optctl.core.errors import UserError
from optctl.core.messages import PathList, PathSegment, SegType
from optctl.core.robot import RobotProfile
from planning import segments as sg

LIM = sg.SegmentLimits(max_speed=1.0, max_spin=1.2, max_accel=0.5, max_decel=0.5)


def test_line_pose_curvature_and_sampling():
    seg = sg.line(1.0, 2.0, math.pi / 6, 3.0, LIM)
    x, y, psi = sg.pose_at(seg, np.array([0.0, 1.5, 3.0]))
    np.testing.assert_allclose(x, 1.0 + np.array([0, 1.5, 3.0]) * math.cos(math.pi / 6))
    np.testing.assert_allclose(y, 2.0 + np.array([0, 1.5, 3.0]) * math.sin(math.pi / 6))
    np.testing.assert_allclose(psi, math.pi / 6)
    assert sg.curvature_at(seg, 1.0) == 0.0
    pts = sg.sample(seg, 0.1)
    assert pts.shape == (31, 3)
    assert np.max(np.hypot(*np.diff(pts[:, :2], axis=0).T)) <= 0.1 + 1e-12
    np.testing.assert_allclose(pts[-1], sg.end_pose(seg))
    # s is clamped to the segment, so a crawler past the end holds the final pose
    np.testing.assert_allclose(sg.pose_at(seg, 5.0), sg.end_pose(seg))


@pytest.mark.parametrize("curvature", [0.5, -2.0])
def test_arc_geometry(curvature):
    seg = sg.arc(0.0, 0.0, 0.0, curvature, math.pi / 2 / abs(curvature), LIM)
    radius = 1 / abs(curvature)
    # the centre is on the left for a left turn, on the right for a right turn
    assert seg.seg_type == SegType.ARC
    np.testing.assert_allclose((seg.ref_x, seg.ref_y), (0.0, math.copysign(radius, curvature)))
    x, y, psi = sg.end_pose(seg)
    np.testing.assert_allclose((x, y), (radius, math.copysign(radius, curvature)), atol=1e-12)
    np.testing.assert_allclose(psi, math.copysign(math.pi / 2, curvature))
    s = np.linspace(0, seg.length, 17)
    px, py, _ = sg.pose_at(seg, s)
    np.testing.assert_allclose(np.hypot(px - seg.ref_x, py - seg.ref_y), radius)
    assert sg.curvature_at(seg, 0.3) == curvature
    pts = sg.sample(seg, 0.05)
    assert np.max(np.hypot(*np.diff(pts[:, :2], axis=0).T)) <= 0.05 + 1e-12
    assert sg.path_length_m([seg]) == pytest.approx(math.pi / 2 * radius)


def test_arc_heading_tangent_matches_finite_difference():
    seg = sg.arc(1.0, -1.0, 2.0, 0.8, 3.0, LIM)
    s = np.linspace(0.1, 2.9, 9)
    h = 1e-6
    x0, y0, psi = sg.pose_at(seg, s)
    x1, y1, _ = sg.pose_at(seg, s + h)
    np.testing.assert_allclose(np.arctan2(y1 - y0, x1 - x0), psi, atol=1e-5)


@pytest.mark.parametrize("turn", [2.0, -1.0])
def test_spin(turn):
    seg = sg.spin(3.0, 4.0, 0.5, turn, LIM)
    assert seg.length == pytest.approx(abs(turn))
    assert seg.curvature == math.copysign(1.0, turn)
    x, y, psi = sg.pose_at(seg, np.array([0.0, abs(turn) / 2, abs(turn)]))
    np.testing.assert_allclose(x, 3.0)
    np.testing.assert_allclose(y, 4.0)
    np.testing.assert_allclose(psi, sg.wrap_angle(0.5 + np.array([0, turn / 2, turn])))
    assert sg.path_length_m([seg]) == 0.0
    pts = sg.sample(seg, 0.05, radius_m=0.5)
    assert np.max(np.abs(np.diff(np.unwrap(pts[:, 2])))) * 0.5 <= 0.05 + 1e-12


def test_limits_from_profile():
    profile = RobotProfile()
    lim = sg.SegmentLimits.from_profile(profile)
    assert (lim.max_speed, lim.max_spin, lim.max_accel, lim.max_decel) == (
        profile.max_speed_mps, profile.max_spin_radps, profile.max_accel_mps2,
        profile.max_decel_mps2)
    seg = sg.line(0, 0, 0, 1, lim.scaled(0.5))
    assert seg.max_speed == pytest.approx(0.5 * profile.max_speed_mps)


def _chain():
    a = sg.line(0.0, 0.0, 0.0, 2.0, LIM)
    b = sg.arc(*sg.end_pose(a), 1.0, math.pi / 2, LIM)
    c = sg.spin(*sg.end_pose(b), -2.5, LIM)
    d = sg.line(*sg.end_pose(c), 1.0, LIM)
    return [a, b, c, d]


def test_validate_accepts_continuous_chain_and_rejects_gaps():
    path = _chain()
    assert sg.validate(path) == tuple(path)
    moved = PathSegment(**{**_fields(path[2]), "ref_x": path[2].ref_x + 0.01})
    with pytest.raises(sg.DiscontinuousPathError, match=r"segment 2.*0\.01") as info:
        sg.validate([path[0], path[1], moved, path[3]])
    assert isinstance(info.value, UserError)
    assert info.value.index == 2
    assert info.value.gap_m == pytest.approx(0.01)
    turned = PathSegment(**{**_fields(path[3]), "init_tan_angle": path[3].init_tan_angle + 0.01})
    with pytest.raises(sg.DiscontinuousPathError) as info:
        sg.validate([*path[:3], turned])
    assert info.value.index == 3 and info.value.gap_rad == pytest.approx(0.01)
    # within 1 mm / 1 mrad is continuous
    nudged = PathSegment(**{**_fields(path[3]), "ref_x": path[3].ref_x + 5e-4,
                            "init_tan_angle": path[3].init_tan_angle + 5e-4})
    sg.validate([*path[:3], nudged])


def test_validate_accepts_heading_wrap():
    a = sg.line(0, 0, math.pi - 1e-4, 1.0, LIM)
    b = sg.line(*sg.end_pose(a)[:2], -math.pi + 1e-4, 1.0, LIM)
    sg.validate([a, b])


@pytest.mark.parametrize("change", [
    {"length": -1.0}, {"ref_x": math.nan}, {"seg_type": 7}, {"max_speed": 0.0},
    {"seg_type": SegType.ARC, "curvature": 0.0}, {"max_decel": math.inf},
])
def test_validate_rejects_bad_segments(change):
    seg = PathSegment(**{**_fields(sg.line(0, 0, 0, 1, LIM)), **change})
    with pytest.raises(sg.InvalidSegmentError, match="segment 0"):
        sg.validate([seg])


def test_nearest_location():
    path = _chain()
    # a point beside the first line
    i, s = sg.nearest_location(path, 1.2, 0.3, 0.0)
    assert (i, s) == (0, pytest.approx(1.2))
    # on the arc, 45 degrees round
    cx, cy = path[1].ref_x, path[1].ref_y
    i, s = sg.nearest_location(path, cx + math.sin(math.pi / 4), cy - math.cos(math.pi / 4),
                               math.pi / 4)
    assert (i, s) == (1, pytest.approx(math.pi / 4))
    # at the spin's pivot the heading decides how far the spin has got
    px, py, psi0 = sg.start_pose(path[2])
    i, s = sg.nearest_location(path, px, py, psi0 - 1.0)
    assert (i, s) == (2, pytest.approx(1.0))
    # past the end: the end of the last segment
    end = sg.end_pose(path[3])
    i, s = sg.nearest_location(path, end[0] + 5 * math.cos(end[2]),
                               end[1] + 5 * math.sin(end[2]), end[2])
    assert (i, s) == (3, pytest.approx(1.0))


def test_path_list_round_trip_and_rejection():
    path = _chain()
    msg = sg.to_path_list(path, stamp=1.5, path_id=7, goal_id=3)
    assert isinstance(msg, PathList)
    assert (msg.path_id, msg.goal_id, msg.stamp) == (7, 3, 1.5)
    assert sg.from_path_list(msg) == tuple(path)
    broken = PathList(0.0, 1, (path[0], path[2]))
    with pytest.raises(sg.DiscontinuousPathError, match="segment 1"):
        sg.from_path_list(broken)


def test_sample_path_covers_every_segment():
    path = _chain()
    pts, index = sg.sample_path(path, 0.1, radius_m=0.6)
    assert pts.shape[1] == 3 and len(index) == len(pts)
    assert set(index) == {0, 1, 2, 3}
    steps = np.hypot(*np.diff(pts[:, :2], axis=0).T)
    assert steps.max() <= 0.1 + 1e-9
    np.testing.assert_allclose(pts[-1], sg.end_pose(path[-1]))


def test_truncate_keeps_prefix():
    path = _chain()
    head = sg.truncate(path, 1, 0.5)
    assert len(head) == 2
    np.testing.assert_allclose(sg.end_pose(head[-1]), sg.pose_at(path[1], 0.5))
    tail = sg.remainder(path, 1, 0.5)
    np.testing.assert_allclose(sg.start_pose(tail[0]), sg.pose_at(path[1], 0.5), atol=1e-12)
    sg.validate(head + tail)
    assert sg.path_length_m(head) + sg.path_length_m(tail) == pytest.approx(
        sg.path_length_m(path))


def _fields(seg: PathSegment) -> dict:
    return {name: getattr(seg, name) for name in PathSegment.__slots__}


def test_a_reverse_line_moves_against_the_heading_it_keeps():
    back = sg.reverse_line(1.0, 2.0, math.pi / 2, 1.5, LIM)  # facing +y, backing to -y
    x, y, psi = sg.pose_at(back, np.array([0.0, 0.5, 1.5]))
    np.testing.assert_allclose(x, 1.0, atol=1e-12)
    np.testing.assert_allclose(y, [2.0, 1.5, 0.5], atol=1e-12)
    np.testing.assert_allclose(psi, math.pi / 2)
    assert sg.end_pose(back) == pytest.approx((1.0, 0.5, math.pi / 2))
    # what follows starts at the body's pose: a spin from the heading it kept
    path = sg.validate((back, sg.spin(1.0, 0.5, math.pi / 2, -math.pi / 2, LIM)))
    assert sg.nearest_location(path, 1.02, 1.1, math.pi / 2) == (0, pytest.approx(0.9))
    rest = sg.remainder(path, 0, 0.5)
    assert rest[0].seg_type == SegType.REVERSE_LINE and sg.start_pose(rest[0]) == \
        pytest.approx((1.0, 1.5, math.pi / 2)) and rest[0].length == pytest.approx(1.0)
    assert sg.path_length_m(path) == pytest.approx(1.5)
    assert [sg.motion_kind(s) for s in path] == [1, 2]
