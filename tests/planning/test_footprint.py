"""The footprint policy: the one place that decides whether the body fits (lethal threshold,
unknown cells, padding and the escape rule), and the one name of its keys."""

import math

import numpy as np
import pytest
import sweep_check
from scipy import ndimage

from optctl.app.registry import Config
from optctl.core.config import ConfigError, load_text
from optctl.core.messages import CSpaceGrid
from optctl.core.robot import RobotProfile
from perception.inflation import CostModel, inflate
from planning import segments as sg
from planning.footprint import FootprintPolicy, FootprintPolicyParams, footprint_samples

RES = 0.05
PROFILE = RobotProfile()  # 1.0 x 0.6 m, padding 0.1 m
LIMITS = sg.SegmentLimits(1.0, 1.0, 0.5, 0.5)
HALF_WIDTH = PROFILE.footprint[0][1]  # 0.3 m


def cspace(occupied: np.ndarray) -> CSpaceGrid:
    return sweep_check.cspace(occupied, PROFILE.inscribed_radius_m, RES)


def wall_grid() -> CSpaceGrid:
    """A 10 x 10 m room with a wall along y = 5.0 .. 5.2 m from x = 1 to 9 m."""
    occ = np.zeros((200, 200), dtype=bool)
    occ[:, :2] = occ[:, -2:] = occ[:2, :] = occ[-2:, :] = True
    occ[100:104, 20:180] = True
    return cspace(occ)


def line(start, length):
    return (sg.line(*start, length, LIMITS),)


def test_inside_the_padding_the_robot_may_leave_but_not_get_closer():
    grid = wall_grid()
    policy = FootprintPolicy(PROFILE, FootprintPolicyParams(padding_steps=4),
                             touching_may_leave=True)
    # alongside the wall, the bare body 0.07 m clear of it: the 0.1 m padding touches
    start = (3.0, 5.0 - HALF_WIDTH - 0.07, 0.0)
    assert policy.hits(grid, np.array([start]))[0]
    level = policy.fitting_level(grid, start)
    assert 0 < level < len(policy.ladder) - 1  # some padding still fits, not all of it
    # along the wall: free for the escape distance, then the full padding applies again
    along = policy.first_blocked_m(grid, line(start, 3.0))
    assert policy.escape_m == 1.0 and 1.0 <= along < 1.1
    # closer: 0.05 rad toward the wall is blocked long before the escape distance ends
    closer = policy.first_blocked_m(grid, line((start[0], start[1], 0.05), 3.0))
    assert closer < 0.6
    # away from it: free all the way
    assert math.isinf(policy.first_blocked_m(grid, line((start[0], start[1], -0.3), 3.0)))
    # the same motion not starting at the robot gets no allowance
    assert policy.blocked_at(grid, line(start, 3.0), first_only=True)[0][0]
    # the escape distance is a parameter, not a constant
    short = FootprintPolicy(PROFILE, FootprintPolicyParams(escape_m=0.5, padding_steps=4))
    assert 0.5 <= short.first_blocked_m(grid, line(start, 3.0)) < 0.6
    # no padding ladder without padding: nothing to escape from
    bare = FootprintPolicy(RobotProfile(footprint_padding_m=0.0))
    assert len(bare.ladder) == 1 and not bare.hits(grid, np.array([start]))[0]


def test_a_padded_body_that_fits_only_at_its_own_heading_may_still_turn_away():
    """Beside a wall with the padding 4 cm clear, every turn swings a rear corner's padding
    into it: the turn the motion begins with comes under the escape rule, as a start
    inside the padding does, so the robot is not stuck where its bare body has room."""
    grid = wall_grid()
    policy = FootprintPolicy(PROFILE, FootprintPolicyParams(padding_steps=4))
    pad = PROFILE.footprint_padding_m
    start = (3.0, 5.0 - HALF_WIDTH - pad - 0.04, 0.0)
    assert not policy.hits(grid, np.array([start]))[0]  # it fits where it stands
    away = sg.concatenate((sg.spin(*start, -0.3, LIMITS),), line((*start[:2], -0.3), 2.0))
    assert policy.blocked_at(grid, away)[0].any()  # the padded body meets the wall ...
    assert math.isinf(policy.first_blocked_m(grid, away))  # ... but from the robot: free
    # a turn that would take the bare body into the wall stays blocked where it is
    into = sg.concatenate((sg.spin(*start, 0.8, LIMITS),), line((*start[:2], 0.8), 2.0))
    assert policy.first_blocked_m(grid, into) == 0.0


def test_a_robot_whose_bare_body_touches_may_only_get_clear():
    grid = wall_grid()
    policy = FootprintPolicy(PROFILE, touching_may_leave=True)  # the guard's
    # facing away from the wall (south), its rear 0.05 m into it
    touching = (3.0, 5.0 - HALF_WIDTH + 0.05, -math.pi / 2)
    assert policy.fitting_level(grid, touching) is None
    # a path check leaves a touching robot where it is (for the guard and a replan)
    assert FootprintPolicy(PROFILE).first_blocked_m(grid, line(touching, 2.0)) == 0.0
    assert math.isinf(policy.first_blocked_m(grid, line(touching, 2.0)))  # drives clear
    # along the wall in contact: the contact never ends, blocked where it is
    sliding = (3.0, 5.0 - HALF_WIDTH + 0.05, 0.0)
    assert policy.fitting_level(grid, sliding) is None
    assert policy.first_blocked_m(grid, line(sliding, 2.0)) == 0.0
    # clear of the contact, it may not touch again: a way out that comes back into the wall
    # within the escape distance is no way out, blocked where it is
    back = fit_out_and_back(touching)
    hits, poses = policy.blocked_at(grid, back, from_robot=True)
    assert hits[0]
    travelled = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))])
    assert hits[travelled <= policy.escape_m].all()


def fit_out_and_back(start):
    """0.6 m out (south), a half turn, 0.6 m back north into the wall."""
    x, y, psi = start
    out = sg.line(x, y, psi, 0.6, LIMITS)
    x1, y1, _ = sg.end_pose(out)
    turn = sg.spin(x1, y1, psi, math.pi, LIMITS)
    back = sg.line(x1, y1, psi + math.pi, 0.8, LIMITS)
    return (out, turn, back)


def test_the_lethal_threshold_and_unknown_cells_are_decided_once():
    cells = np.zeros((60, 60), dtype=np.int8)
    cells[10:30, 10:30] = 60  # a costly patch
    cells[35:55, 35:55] = -1  # unknown
    grid = CSpaceGrid(0.0, RES, 0.0, 0.0, cells)
    default = FootprintPolicy(PROFILE)
    assert not default.lethal(grid).any()
    w = default.cost_weights(grid, cost_weight=1.0)
    assert w[20, 20] == pytest.approx(1.6) and w[45, 45] == 1.0 and w[0, 0] == 1.0
    strict = FootprintPolicy(PROFILE, FootprintPolicyParams(lethal_cost=50))
    assert strict.lethal(grid)[20, 20] and not strict.lethal(grid)[45, 45]
    assert np.isinf(strict.cost_weights(grid, 1.0)[20, 20])
    cautious = FootprintPolicy(PROFILE, FootprintPolicyParams(unknown_cost=100))
    assert cautious.lethal(grid)[45, 45] and not cautious.lethal(grid)[20, 20]
    assert np.isinf(cautious.cost_weights(grid, 1.0)[45, 45])
    wary = FootprintPolicy(PROFILE, FootprintPolicyParams(unknown_cost=40))
    assert wary.cost_weights(grid, 1.0)[45, 45] == pytest.approx(1.4)
    # the body check reads the same threshold: the robot in the unknown patch
    inside = np.array([(2.25, 2.25, 0.0)])
    assert not default.hits(grid, inside)[0] and cautious.hits(grid, inside)[0]
    # the whole-map obstacles (the lattice's) agree with the lazy check
    assert cautious.obstacles(grid)[45, 45] and not cautious.obstacles(grid)[36, 36]
    assert not default.obstacles(grid).any()


@pytest.mark.parametrize("old, new", [
    ("planner.lethal_cost", "footprint.lethal_cost"),
    ("planner.unknown_is_free", "footprint.unknown_cost"),
    ("speed_profiler.blocked_cost", "footprint.lethal_cost"),
    ("speed_profiler.unknown_cost", "footprint.unknown_cost"),
])
def test_a_file_setting_a_moved_key_is_told_its_new_place(old, new):
    section, key = old.split(".")
    value = "true" if key == "unknown_is_free" else "90"
    with pytest.raises(ConfigError, match=f"{old}: this key has moved to {new}") as caught:
        load_text(f"{section}:\n  {key}: {value}\n", Config, "my.yaml")
    assert caught.value.line == 2
    config = load_text("footprint:\n  lethal_cost: 90\n  unknown_cost: 100\n", Config)
    assert (config.footprint.lethal_cost, config.footprint.unknown_cost) == (90, 100)


def test_footprint_cost_sees_obstacles_under_the_real_polygon():
    robot = RobotProfile()
    samples = footprint_samples(robot.footprint, 0.05)
    cells = np.zeros((100, 100))
    cells[50, 62] = 100  # x = 6.25, y = 5.05
    g = CSpaceGrid(0.0, 0.1, 0.0, 0.0, cells.astype(np.int8))
    # robot at (5.6, 5.0) facing +x: its front edge (x + 0.7 = 6.3) covers the obstacle
    poses = np.array([[5.6, 5.0, 0.0], [5.6, 5.0, np.pi], [4.0, 5.0, 0.0], [5.9, 5.4, 0.0]])
    cost = sweep_check.footprint_cost(g, poses, samples)
    assert cost.tolist() == [100, 0, 0, 0]
    off = sweep_check.footprint_cost(g, np.array([[-3.0, 5.0, 0.0]]), samples, outside=100)
    assert off.tolist() == [100]
    assert sweep_check.footprint_cost(g, np.zeros((0, 3)), samples).shape == (0,)


def test_footprint_samples_cover_the_polygon():
    robot = RobotProfile()
    pts = footprint_samples(robot.footprint, 0.05)
    assert pts[:, 0].min() == pytest.approx(-0.3) and pts[:, 0].max() == pytest.approx(0.7)
    assert pts[:, 1].min() == pytest.approx(-0.3) and pts[:, 1].max() == pytest.approx(0.3,
                                                                                      abs=0.05)
    # spacing: every point of the 1.0 x 0.6 m rectangle is within 0.05 m of a sample
    rng = np.random.default_rng(1)
    probe = np.column_stack([rng.uniform(-0.3, 0.7, 2000), rng.uniform(-0.3, 0.3, 2000)])
    d = np.min(np.hypot(probe[:, None, 0] - pts[None, :, 0], probe[:, None, 1]
                        - pts[None, :, 1]), axis=1)
    assert d.max() <= 0.05


def test_footprint_checker_passes_a_door_the_inflated_map_would_close():
    res, profile = 0.05, RobotProfile()
    occ = np.zeros((120, 120), dtype=bool)
    occ[:, 58:62] = True
    occ[42:60, 58:62] = False  # a 0.9 m door (rows 42..59) for a 0.6 m wide robot
    d = ndimage.distance_transform_edt(~occ) * res
    cells = np.where(d <= profile.inscribed_radius_m, 100, 0).astype(np.int8)
    grid = CSpaceGrid(0.0, res, 0.0, 0.0, cells)
    checker = FootprintPolicy(profile)
    xs = np.arange(1.5, 4.5, res / 2)
    through = np.column_stack([xs, np.full_like(xs, 2.55), np.zeros_like(xs)])
    assert not checker.hits(grid, through).any()  # 0.15 m each side
    beside = through + (0.0, 0.3, 0.0)  # 0.15 m too far up: the left side meets the jamb
    assert checker.hits(grid, beside).any()
    # a naive test of the polygon against the inflated map sees the door as shut
    naive = sweep_check.footprint_cost(grid, through,
                                       footprint_samples(profile.footprint, res / 2))
    assert (naive >= 100).any()


def test_a_spin_does_not_sweep_the_body_into_cells_no_sensor_has_seen():
    # the sensed end of a wall face along y = 3.0 m, x = 2.0 .. 2.2 m, seen from the south;
    # north of it nothing is seen: the wall may well go on round the corner
    occupied = np.zeros((120, 120), dtype=bool)
    occupied[60, 40:45] = True
    seen = np.zeros_like(occupied)
    seen[20:59, 20:100] = True  # the free side, south of the face
    seen |= occupied
    model = CostModel(RES, PROFILE.inscribed_radius_m, 0.3, 10.0)
    grid = CSpaceGrid(0.0, RES, 0.0, 0.0, inflate(occupied, seen, model))
    assert grid.cells[61, 46] == CSpaceGrid.UNSEEN and grid.cells[58, 46] == CSpaceGrid.LETHAL
    # the bare body just east of the wall's end, its rear corner 0.1 m from it: turning on
    # the spot where it stands sweeps that corner through unseen cells next to the wall,
    # and is refused; driving straight on is not (the inflation is undone as for any
    # lethal cell), nor is the same spin further along a path (seen by then)
    x, y = 2.3 + 0.3 + 0.02, 3.05 + HALF_WIDTH
    policy = FootprintPolicy(PROFILE)
    spin = np.array([(x, y, 0.0), (x, y, 0.05), (x, y, 0.1)])
    drive = np.array([(x, y, 0.0), (x + 0.025, y, 0.0), (x + 0.05, y, 0.0)])
    assert policy.body_hits(grid, spin, level=-1, from_robot=True)[1:].all()
    assert policy.hits(grid, spin, from_robot=True)[1:].all()
    assert not policy.body_hits(grid, drive, level=-1, from_robot=True).any()
    assert not policy.body_hits(grid, spin, level=-1).any()
    # the same cells seen free: the spin is allowed
    seen[59:, :] = True
    grid_seen = CSpaceGrid(0.0, RES, 0.0, 0.0, inflate(occupied, seen, model))
    assert not (grid_seen.cells == CSpaceGrid.UNSEEN).any()
    assert not policy.body_hits(grid_seen, spin, level=-1, from_robot=True).any()
