"""The heading lattice: a long footprint that must turn in a tight place gets a path, and
the path it gives passes the footprint policy and an independent contact check."""

import math

import numpy as np
import sweep_check
from sweep_check import swept_contacts

from optctl.core.messages import CSpaceGrid
from optctl.core.robot import RobotProfile
from planning import segments as sg
from planning.fitting import fit_segments
from planning.footprint import FootprintPolicy
from planning.lattice import LatticeSearch, corners, shortcut

RES = 0.05
PROFILE = RobotProfile()  # 1.0 x 0.6 m, 0.7 m ahead of the axle, padding 0.1 m
LIMITS = sg.SegmentLimits.from_profile(PROFILE)
HALF_WIDTH = PROFILE.footprint[0][1]  # 0.3 m


def door_world() -> np.ndarray:
    """A 10 x 10 m room split by a wall at x = 4.9 .. 5.1 m with a 1.4 m door at
    y = 4.3 .. 5.7 m."""
    occ = np.zeros((200, 200), dtype=bool)
    occ[:, :2] = occ[:, -2:] = occ[:2, :] = occ[-2:, :] = True
    occ[:, 98:102] = True
    occ[int(4.3 / RES):int(5.7 / RES), 98:102] = False
    return occ


def cspace(occupied: np.ndarray) -> CSpaceGrid:
    return sweep_check.cspace(occupied, PROFILE.inscribed_radius_m, RES)


def lattice_path(policy, grid, start, goal_xy):
    """The lattice's path pulled straight with the policy's check, as spins and lines."""
    lattice = LatticeSearch(policy, PROFILE.max_speed_mps, PROFILE.max_spin_radps)
    poses = lattice.search(grid, policy.cost_weights(grid, 1.0), start, goal_xy)
    assert poses is not None

    def fits(pose, point, from_start):
        leg = fit_segments(np.array([pose[:2], point]), pose[2], None, LIMITS, 0.0)
        return not policy.blocked_at(grid, leg, first_only=True, from_robot=from_start)[0].any()

    points = shortcut(corners(poses), start[2], fits)
    assert points is not None
    return fit_segments(points, start[2], None, LIMITS, 0.0)


def test_a_long_footprint_turns_where_it_fits_and_passes_the_door():
    """Along the wall toward the door (heading north, 0.7 m from the wall): turning at the
    door post, as the centre path would, sweeps the 1 m body through the post."""
    occ = door_world()
    grid = cspace(occ)
    policy = FootprintPolicy(PROFILE)
    start, goal = (4.2, 2.5, math.pi / 2), (7.0, 5.0)
    # the direct way (spin toward the goal, then straight) does not fit
    direct = fit_segments(np.array([start[:2], goal]), start[2], None, LIMITS, 0.0)
    assert math.isfinite(policy.first_blocked_m(grid, direct))
    segs = sg.validate(lattice_path(policy, grid, start, goal))
    assert math.isinf(policy.first_blocked_m(grid, segs))
    assert swept_contacts(occ, segs, PROFILE.footprint) == 0
    end = sg.end_pose(segs[-1])
    assert math.hypot(end[0] - goal[0], end[1] - goal[1]) < 0.1
    assert any(s.seg_type == sg.SegType.SPIN_IN_PLACE and s.length > 0.3 for s in segs)


def test_a_start_inside_the_padding_still_gets_a_lattice_path():
    """The robot backed up to the wall (its rear 0.05 m off it: the padded body does not
    fit): the escape rule lets the lattice leave with the padding that fits there, and
    nowhere on the way does the body touch."""
    occ = door_world()
    grid = cspace(occ)
    policy = FootprintPolicy(PROFILE)
    start = (4.9 - 0.3 - 0.05, 2.5, math.pi)  # facing west, the wall behind it
    level = policy.fitting_level(grid, start)
    assert level not in (0, None)
    lattice = LatticeSearch(policy, PROFILE.max_speed_mps, PROFILE.max_spin_radps)
    poses = lattice.search(grid, policy.cost_weights(grid, 1.0), start, (7.0, 5.0))
    assert poses is not None and math.hypot(*(poses[-1, :2] - (7.0, 5.0))) < 1e-9
    assert poses[1, 0] < start[0]  # first away from the wall
    touching = [policy.body_hits(grid, pose[None], level=-1)[0] for pose in poses]
    assert not any(touching)
    # beyond the escape distance every state has the full padding
    far = np.hypot(poses[:, 0] - start[0], poses[:, 1] - start[1]) > policy.escape_m + 0.2
    assert far.sum() > 10
    assert not any(policy.body_hits(grid, pose[None])[0] for pose in poses[far])
