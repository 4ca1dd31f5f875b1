"""Planner: MovingAI vs. optimum, segment output, replanning, partial paths, bad input."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import sweep_check
from scipy import ndimage
from sweep_check import swept_contacts

from optctl.core.bus import Bus
from optctl.core.messages import CrawlerState, CSpaceGrid, Goal, PoseEstimate, PoseGoal, SegType
from optctl.core.robot import RobotProfile
from planning import segments as sg
from planning.fitting import fit_segments
from planning.planner import GridPlanner, PathPlanner, PlannerParams

PROFILE = RobotProfile()
RES = 0.05


def cspace(occupied: np.ndarray, stamp: float = 0.0) -> CSpaceGrid:
    return sweep_check.cspace(occupied, PROFILE.inscribed_radius_m, RES, stamp)


def room(n: int = 200) -> np.ndarray:
    occ = np.zeros((n, n), dtype=bool)
    occ[:, :2] = occ[:, -2:] = occ[:2, :] = occ[-2:, :] = True
    return occ


def test_movingai_subset_matches_optimum(shared_data):
    from optctl.app.commands.plan import run
    from robot_io.formats.movingai import read_map, read_scen, spread

    root = shared_data / "movingai"
    for name, limit in (("den312d", 60), ("random512-10-0", 25), ("maze512-1-0", 10)):
        blocked = read_map(root / "maps" / f"{name}.map")
        scen = spread(read_scen(root / "scen" / f"{name}.map.scen"), limit)
        figures = run(blocked, scen)
        assert figures["solved"] == figures["solvable"] == limit
        assert figures["collisions"] == 0
        assert figures["max_length_ratio"] <= 1.0 + 1e-4
        assert figures["mean_length_ratio"] <= 1.0


def test_fitting_arcs_spins_and_goal_heading():
    lim = sg.SegmentLimits(1.0, 1.0, 0.5, 0.5)
    pts = np.array([[0, 0], [4, 0], [4, 4], [4.2, 0.2]])  # a gentle then a very sharp corner
    segs = fit_segments(pts, math.pi / 2, -math.pi / 4, lim, 0.5)
    types = [s.seg_type for s in segs]
    arcs = [s for s in segs if s.seg_type == SegType.ARC]
    assert len(arcs) == 1 and abs(1 / arcs[0].curvature) >= 0.5 - 1e-12
    # initial spin (heading pi/2 -> 0), the 175 deg corner as a spin, final spin to the goal
    assert types[0] == SegType.SPIN_IN_PLACE and types.count(SegType.SPIN_IN_PLACE) == 3
    end = sg.end_pose(segs[-1])
    assert math.hypot(end[0] - 4.2, end[1] - 0.2) < 1e-9
    assert abs(sg.wrap_angle(end[2] + math.pi / 4)) < 1e-9
    sg.validate(segs)
    # no room for the arc: the 0.5 m radius needs 0.5 m of each line at a right angle
    tight = fit_segments(np.array([[0, 0], [0.3, 0], [0.3, 0.3]]), 0.0, None, lim, 0.5)
    assert [s.seg_type for s in tight] == [SegType.LINE, SegType.SPIN_IN_PLACE, SegType.LINE]


def test_a_corner_takes_the_widest_arc_its_lines_and_the_clearance_check_allow():
    """A wider arc is driven faster (v² = a_lat·R): a corner takes the widest radius up to
    the cap that its lines leave room for, halved until the clearance check accepts it."""
    from optctl.control.speed_plan import Limits, plan

    lim = sg.SegmentLimits(1.0, 1.0, 0.5, 0.5)
    corner = np.array([[0, 0], [3, 0], [3, 3]])

    def radii(segs):
        return [round(1 / abs(s.curvature), 6) for s in segs if s.seg_type == SegType.ARC]

    tight = fit_segments(corner, 0.0, None, lim, 0.5)
    wide = fit_segments(corner, 0.0, None, lim, 0.5, max_turn_radius_m=1.6)
    assert radii(tight) == [0.5] and radii(wide) == [1.6]
    limits = Limits.from_robot(RobotProfile(max_lateral_accel_mps2=0.6))
    assert plan(list(wide), limits).time_s() < plan(list(tight), limits).time_s() - 0.3
    # the room the lines leave caps it: 1 m each side of a right angle, a 1 m radius
    short = fit_segments(np.array([[0, 0], [1, 0], [1, 1]]), 0.0, None, lim, 0.5,
                         max_turn_radius_m=1.6)
    assert radii(short) == [1.0]
    # the clearance check refuses radii over 0.7 m: 1.6, then 0.8, then 0.5 (the minimum)
    checked = fit_segments(corner, 0.0, None, lim, 0.5,
                           lambda arc: 1 / abs(arc.curvature) <= 0.7, max_turn_radius_m=1.6)
    assert radii(checked) == [0.5]


def test_planner_path_is_valid_and_meets_heading():
    occ = room()
    occ[40:160, 98:102] = True
    grid = cspace(occ)
    planner = GridPlanner(PlannerParams(), PROFILE)
    result = planner.plan(grid, (1.5, 5.0, 0.0), [Goal(8.5, 5.0, math.pi / 2)])
    assert result.state == "ok"
    segs = sg.validate(result.segments)
    assert math.isinf(planner.first_blocked_m(grid, segs))
    end = sg.end_pose(segs[-1])
    assert math.hypot(end[0] - 8.5, end[1] - 5.0) < 1e-6
    assert abs(sg.wrap_angle(end[2] - math.pi / 2)) < 1e-6
    for seg in segs:
        if seg.seg_type == SegType.ARC:
            assert 1 / abs(seg.curvature) >= PlannerParams().min_turn_radius_m - 1e-9
    # any-angle: far shorter than a grid detour, at most 10 % over the straight-line bound
    bound = math.hypot(5.0 - 1.5, 8.0 + 0.3 - 5.0) + math.hypot(8.5 - 5.0, 8.3 - 5.0)
    assert sg.path_length_m(segs) <= 1.1 * bound


def test_alternatives_pick_quickest_and_off_map_one_ignored():
    grid = cspace(room())
    planner = GridPlanner(PlannerParams(), PROFILE)
    result = planner.plan(grid, (2.0, 2.0, 0.0), [Goal(50, 5), Goal(8, 8), Goal(3, 2)])
    assert result.state == "ok" and result.goal == Goal(3, 2)


def _node(params: PlannerParams | None = None):
    bus = Bus()
    node = PathPlanner(params or PlannerParams(), PROFILE).bind(bus)
    paths, statuses = [], []
    bus.on("path_list", paths.append)
    bus.on("planner/status", statuses.append)
    return bus, node, paths, statuses


def test_wall_across_the_path_triggers_a_valid_replan():
    bus, node, paths, statuses = _node()
    occ = room()
    bus.publish("pose_actual", PoseEstimate(0.0, 1.5, 5.0, 0.0))
    bus.publish("cspace/lidar", cspace(occ))
    bus.publish("pose_goal", PoseGoal(0.0, 1, (Goal(8.5, 5.0),)))
    node.step(0.0)
    assert len(paths) == 1 and statuses[-1].state == "ok"
    # the crawler is 1 m along at 0.6 m/s; then a wall appears across the straight path
    first = paths[-1].segments
    i, s = sg.nearest_location(first, 2.5, 5.0, 0.0)
    x, y, psi = sg.pose_at(first[i], s)
    bus.publish("crawler_des_state", CrawlerState(0.1, paths[-1].path_id, i, s, x, y, psi,
                                                  0.0, first[i].seg_type, 0.6))
    occ[40:160, 118:122] = True
    bus.publish("cspace/lidar", cspace(occ, 0.1))
    node.step(0.1)
    # 3.4 m ahead of a path planned 0.1 s ago, further than the robot needs to brake and
    # clear it: one map is not believed (a door a cell narrower in one map must not send
    # the robot round)
    assert len(paths) == 1
    walled = cspace(occ, 1.2)  # still there in the maps of a second later: replan
    bus.publish("cspace/lidar", walled)
    node.step(1.2)
    assert len(paths) == 2 and node.plans["blocked"] == 1
    new = sg.from_path_list(paths[-1])
    assert paths[-1].path_id == paths[0].path_id + 1
    # starts at the desired pose (no jump), keeps the braking distance straight ahead
    start = sg.start_pose(new[0])
    assert math.hypot(start[0] - x, start[1] - y) < 1e-9
    braking = 0.6 ** 2 / (2 * PROFILE.max_decel_mps2)
    assert new[0].seg_type == SegType.LINE and new[0].length >= braking - 1e-9
    # never crosses the wall: footprint-clear on the new map, and it goes round the wall
    assert math.isinf(node.core.first_blocked_m(walled, new))
    poses, _ = sg.sample_path(new, RES / 2)
    assert poses[:, 1].max() > 8.0 or poses[:, 1].min() < 2.0
    # a map update that leaves the path clear does not replan
    bus.publish("cspace/lidar", cspace(occ, 0.2))
    node.step(0.2)
    assert len(paths) == 2


def test_unreachable_goal_gives_partial_path_and_boundary_following():
    bus, node, paths, statuses = _node()
    occ = room()
    occ[70:130, 150:154] = occ[70:74, 150:200] = occ[126:130, 150:200] = True
    occ[70:130, 196:200] = True  # a closed box around the goal, room for the robot inside
    grid = cspace(occ)
    bus.publish("pose_actual", PoseEstimate(0.0, 1.5, 5.0, 0.0))
    bus.publish("cspace/lidar", grid)
    bus.publish("pose_goal", PoseGoal(0.0, 1, (Goal(8.5, 5.0),)))
    node.step(0.0)
    assert statuses[-1].state == "partial" and len(paths) == 1
    segs = sg.from_path_list(paths[-1])
    planner = node.core
    assert math.isinf(planner.first_blocked_m(grid, segs))
    # the path reaches the box wall (nearest reachable point) and then follows it: the
    # wall is 1 m from the goal, the walk the spin margin from its C-space (the arc that
    # joins the two rounds that corner by a few centimetres)
    poses, _ = sg.sample_path(segs, RES / 2)
    d_goal = np.hypot(poses[:, 0] - 8.5, poses[:, 1] - 5.0)
    k = int(np.argmin(d_goal))
    free_dist = ndimage.distance_transform_edt(grid.cells < 100) * RES
    near = free_dist[(poses[k:, 1] / RES).astype(int), (poses[k:, 0] / RES).astype(int)]
    assert d_goal[k] < 2.2 and k < len(poses) - 10
    # the walk follows the box at the clearance where the footprint can spin anywhere
    spin_margin = node.core.margins(grid)[-1]
    assert spin_margin - RES <= near.min() and near.max() <= spin_margin + 4 * RES
    travelled = np.sum(np.hypot(*np.diff(poses[k:, :2], axis=0).T))
    assert travelled > 1.0
    # a later map opens the box: the retry finds a full path
    occ[86:114, 150:154] = False
    bus.publish("cspace/lidar", cspace(occ, 1.0))
    node.step(1.0)
    assert statuses[-1].state == "ok" and node.plans["map"] == 1


@pytest.mark.parametrize("goal, state", [
    (Goal(50.0, 5.0), "goal_off_map"),
    (Goal(5.0, 5.0), "goal_blocked"),
    (Goal(math.nan, 5.0), "invalid_goal"),
])
def test_bad_goals_give_a_clear_status(goal, state):
    bus, node, paths, statuses = _node()
    occ = room()
    occ[90:110, 90:110] = True
    bus.publish("pose_actual", PoseEstimate(0.0, 1.5, 5.0, 0.0))
    bus.publish("cspace/lidar", cspace(occ))
    bus.publish("pose_goal", PoseGoal(0.0, 1, (goal,)))
    node.step(0.0)
    assert statuses[-1].state == state and not paths


def test_a_blocked_goal_is_given_up_after_give_up_s_and_a_new_goal_starts_over():
    """On a robot there is no world to check a goal against up front: the planner says
    ``goal_blocked`` and, after ``give_up_s`` with no path, ``gave_up`` (the run ends)."""
    bus, node, paths, statuses = _node(PlannerParams(give_up_s=2.0))
    occ = room()
    occ[90:110, 90:110] = True
    bus.publish("pose_actual", PoseEstimate(0.0, 1.5, 5.0, 0.0))
    bus.publish("cspace/lidar", cspace(occ))
    bus.publish("pose_goal", PoseGoal(0.0, 1, (Goal(5.0, 5.0),)))
    for k in range(19):  # 10 Hz for 1.9 s
        node.step(0.1 * k)
    assert node.state == "goal_blocked"
    node.step(2.0)
    assert statuses[-1].state == "gave_up" and "inside an obstacle" in statuses[-1].detail
    assert not paths
    bus.publish("pose_goal", PoseGoal(2.1, 2, (Goal(8.0, 8.0),)))  # a new goal: progress
    node.step(2.1)
    assert statuses[-1].state == "ok" and paths


def test_goal_tolerance_moves_goal_and_says_so():
    occ = room()
    occ[90:110, 90:110] = True
    grid = cspace(occ)
    # within 0.5 m there is no pose where the footprint fits at any heading: still blocked
    tight = GridPlanner(PlannerParams(goal_tolerance_m=0.5), PROFILE)
    assert tight.plan(grid, (1.5, 5.0, 0.0), [Goal(4.45, 5.0)]).state == "goal_blocked"
    planner = GridPlanner(PlannerParams(goal_tolerance_m=1.0), PROFILE)
    result = planner.plan(grid, (1.5, 5.0, 0.0), [Goal(4.45, 5.0)])
    assert result.state == "goal_moved" and "moved" in result.detail
    end = sg.end_pose(result.segments[-1])
    assert 0.5 < math.hypot(end[0] - 4.45, end[1] - 5.0) <= 1.0
    assert math.isinf(planner.first_blocked_m(grid, result.segments))


def test_empty_map_and_start_in_obstacle():
    bus, node, paths, statuses = _node()
    bus.publish("pose_actual", PoseEstimate(0.0, 5.0, 5.0, 0.0))
    bus.publish("pose_goal", PoseGoal(0.0, 1, (Goal(8.0, 5.0),)))
    bus.publish("cspace/lidar", CSpaceGrid(0.0, RES, 0.0, 0.0, np.zeros((0, 0))))
    node.step(0.0)
    assert statuses[-1].state == "no_map" and node.rejected["cspace/lidar"] == 1
    occ = room()
    occ[90:110, 90:110] = True  # the robot got pushed into this box
    bus.publish("cspace/lidar", cspace(occ))
    bus.publish("pose_goal", PoseGoal(0.1, 2, (Goal(8.0, 5.0),)))
    node.step(0.1)
    assert statuses[-1].state == "start_blocked" and not paths
    # a NaN crawler state is refused and counted, nothing escapes
    bus.publish("crawler_des_state", CrawlerState(0.2, 1, 0, math.nan, 0, 0, 0, 0, 1, 0))
    node.step(0.2)
    assert node.rejected["crawler_des_state"] == 1


SCENE = """
name: wall_appears
bounds: [0.0, 0.0, 14.0, 10.0]
walls:
  - {start: [0.0, 0.0], end: [14.0, 0.0], thickness_m: 0.1}
  - {start: [14.0, 0.0], end: [14.0, 10.0], thickness_m: 0.1}
  - {start: [14.0, 10.0], end: [0.0, 10.0], thickness_m: 0.1}
  - {start: [0.0, 10.0], end: [0.0, 0.0], thickness_m: 0.1}
boxes:
  - {x: 4.0, y: 7.0, size: [1.0, 1.0]}
dynamic:
  - {shape: box, x: 7.0, y: 4.0, size: [0.4, 5.0], appear_s: 5.0}
start: {x: 1.5, y: 4.0, psi: 0.0}
"""


def test_simulated_wall_appearing_world_truth():
    """In a simulated world, a wall appears across the path 6 s after it was planned: the
    replan after that one map update avoids it, checked against the world's true geometry
    with the real footprint."""
    from perception.inflation import CostModel, inflate
    from robot_io.sim.world import world_from_text

    world = world_from_text(SCENE)
    model = CostModel(RES, PROFILE.inscribed_radius_m, 0.3, 10.0)

    def cspace_at(t):
        occ = world.occupancy(RES, t)
        cells = inflate(occ.cells >= 100, np.ones(occ.cells.shape, bool), model)
        return CSpaceGrid(t, RES, occ.origin_x, occ.origin_y, cells)

    bus, node, paths, statuses = _node()
    bus.publish("pose_actual", PoseEstimate(0.0, 1.5, 4.0, 0.0))
    bus.publish("cspace/lidar", cspace_at(0.0))
    bus.publish("pose_goal", PoseGoal(0.0, 1, (Goal(12.0, 4.0, 0.0),)))
    node.step(0.0)

    def true_collisions(segs, t):
        poses, _ = sg.sample_path(segs, RES / 2, radius_m=PROFILE.circumscribed_radius_m)
        return sum(world.collides_pose(PROFILE.footprint, *p, t) for p in poses)

    assert statuses[-1].state == "ok" and true_collisions(paths[-1].segments, 0.0) == 0
    assert true_collisions(paths[-1].segments, 6.0) > 0  # the wall will cut this path
    bus.publish("cspace/lidar", cspace_at(6.0))
    node.step(6.0)
    assert len(paths) == 2 and node.plans["blocked"] == 1 and statuses[-1].state == "ok"
    assert true_collisions(paths[-1].segments, 6.0) == 0
    end = sg.end_pose(paths[-1].segments[-1])
    assert math.hypot(end[0] - 12.0, end[1] - 4.0) < 1e-6 and abs(end[2]) < 1e-6


def test_goal_change_while_moving_keeps_the_braking_distance():
    bus, node, paths, statuses = _node()
    bus.publish("pose_actual", PoseEstimate(0.0, 1.5, 5.0, 0.0))
    bus.publish("cspace/lidar", cspace(room()))
    bus.publish("pose_goal", PoseGoal(0.0, 1, (Goal(8.5, 5.0),)))
    node.step(0.0)
    first = paths[-1].segments
    i, s = sg.nearest_location(first, 4.0, 5.0, 0.0)
    x, y, psi = sg.pose_at(first[i], s)
    bus.publish("crawler_des_state", CrawlerState(0.1, paths[-1].path_id, i, s, x, y, psi,
                                                  0.0, first[i].seg_type, 0.8))
    bus.publish("pose_goal", PoseGoal(0.1, 2, (Goal(5.0, 8.5, math.pi),)))
    node.step(0.1)
    assert node.plans["goal"] == 2 and paths[-1].goal_id == 2
    new = sg.from_path_list(paths[-1])
    braking = 0.8 ** 2 / (2 * PROFILE.max_decel_mps2)
    start = sg.start_pose(new[0])
    assert math.hypot(start[0] - x, start[1] - y) < 1e-9
    assert new[0].seg_type == SegType.LINE and new[0].length == pytest.approx(braking)
    assert math.isinf(node.core.first_blocked_m(cspace(room()), new))
    end = sg.end_pose(new[-1])
    assert math.hypot(end[0] - 5.0, end[1] - 8.5) < 1e-6


def test_blocked_new_goal_stops_the_robot_instead_of_driving_on():
    bus, node, paths, statuses = _node()
    occ = room()
    occ[90:110, 90:110] = True
    bus.publish("pose_actual", PoseEstimate(0.0, 1.5, 2.0, 0.0))
    bus.publish("cspace/lidar", cspace(occ))
    bus.publish("pose_goal", PoseGoal(0.0, 1, (Goal(8.5, 2.0),)))
    node.step(0.0)
    first = paths[-1].segments
    i, s = sg.nearest_location(first, 3.0, 2.0, 0.0)
    x, y, psi = sg.pose_at(first[i], s)
    bus.publish("crawler_des_state", CrawlerState(0.1, paths[-1].path_id, i, s, x, y, psi,
                                                  0.0, first[i].seg_type, 0.5))
    bus.publish("pose_goal", PoseGoal(0.1, 2, (Goal(5.0, 5.0),)))  # inside the box
    node.step(0.1)
    assert statuses[-1].state == "goal_blocked" and len(paths) == 2
    stop = sg.from_path_list(paths[-1])
    # brake along the current line for v^2 / 2a, then hold there
    assert [seg.seg_type for seg in stop] == [SegType.LINE, SegType.SPIN_IN_PLACE]
    assert stop[0].length == pytest.approx(0.5 ** 2 / (2 * PROFILE.max_decel_mps2))
    assert stop[1].length == 0.0


def test_plan_command_json_and_user_errors(shared_data, capsys):
    import json

    from optctl.app.cli import main

    root = shared_data / "movingai"
    arena = str(root / "maps" / "arena.map")
    assert main(["plan", arena, "--scen", str(root / "scen" / "arena.map.scen"),
                 "--limit", "20", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(figures) == {"queries", "solvable", "solved", "collisions", "max_length_ratio",
                            "mean_length_ratio", "median_ms", "p95_ms"}
    assert figures["queries"] == figures["solved"] == 20 and figures["collisions"] == 0
    # a scenario file for another map, a missing file: one line, exit status 2
    assert main(["plan", arena, "--scen", str(root / "scen" / "den312d.map.scen")]) == 2
    assert main(["plan", arena + ".missing", "--scen", "x.scen"]) == 2
    assert "optctl plan:" in capsys.readouterr().err


def _door_world() -> np.ndarray:
    occ = room()
    occ[:, 98:102] = True  # a wall at x = 4.9..5.1 m with a 1.4 m door at y = 4.3..5.7 m
    occ[int(4.3 / RES):int(5.7 / RES), 98:102] = False
    return occ


@pytest.mark.parametrize("min_turn_radius_m, how", [(0.5, "kept"), (0.0, "heading lattice")])
def test_robot_lines_up_before_a_door_it_cannot_turn_in(min_turn_radius_m, how):
    """Driving along the wall toward the door, the centre path turns at the door post,
    where the 1 m long footprint cannot spin: a wide arc turns it before the post, and
    with spins only the heading lattice turns it where there is room."""
    occ = _door_world()
    grid = cspace(occ)
    planner = GridPlanner(PlannerParams(min_turn_radius_m=min_turn_radius_m), PROFILE)
    result = planner.plan(grid, (4.2, 2.5, math.pi / 2), [Goal(7.0, 5.0)])
    assert result.state == "ok" and how in result.detail
    segs = sg.validate(result.segments)
    assert math.isinf(planner.first_blocked_m(grid, segs))
    assert swept_contacts(occ, segs, PROFILE.footprint) == 0
    end = sg.end_pose(segs[-1])
    assert math.hypot(end[0] - 7.0, end[1] - 5.0) < 0.1
    # pulled straight: close to the shortest way round (back out from the wall, in, on)
    assert sg.path_length_m(segs) <= 1.3 * (math.hypot(3.8 - 4.2, 5.0 - 2.5) + 7.0 - 3.8)


def test_a_robot_inside_its_padding_can_still_leave():
    """A map update puts an obstacle inside the pose-error padding but clear of the body:
    the path out is checked with the bare body for its first metre, never beyond."""
    from planning.footprint import FootprintPolicy

    occ = room()
    occ[100:104, 60:140] = True  # a wall at y = 5.0..5.2 m
    grid = cspace(occ)
    checker = FootprintPolicy(PROFILE)
    # alongside the wall, 0.07 m of it clear of the bare body (padding 0.1 m)
    start = (3.0, 5.0 - PROFILE.footprint[0][1] - 0.07, 0.0)
    leave = (sg.line(*start, 3.0, sg.SegmentLimits(1.0, 1.0, 0.5, 0.5)),)
    assert checker.hits(grid, np.array([start]))[0]  # the padded footprint touches
    assert not checker.body_hits(grid, np.array([start]), level=-1)[0]
    # along the wall: free for the escape metre, then the padding applies again
    blocked = checker.first_blocked_m(grid, leave)
    assert checker.escape_m <= blocked < checker.escape_m + 0.1
    away = fit_segments(np.array([start[:2], (6.0, 4.2)]), 0.0, None,  # veer off
                        sg.SegmentLimits(1.0, 1.0, 0.5, 0.5), 0.0)
    assert math.isinf(checker.first_blocked_m(grid, away))
    # the same motion not starting at the robot gets no such allowance
    assert checker.blocked_at(grid, away, first_only=True)[0][0]
    # and the planner finds the way out instead of standing still
    result = GridPlanner(PlannerParams(), PROFILE).plan(grid, start, [Goal(8.0, 4.0)])
    assert result.state == "ok"
    assert swept_contacts(occ, result.segments, PROFILE.footprint) == 0


def test_lattice_masks_follow_the_footprint_not_its_mirror_image():
    """The 1 m body reaches 0.7 m ahead of the axle and 0.3 m behind it: a post 0.55 m
    ahead blocks the robot facing it, not the robot facing away; a spin sweeps it."""
    from planning.lattice import HEADINGS, lattice_masks

    res = 0.05
    obstacles = np.zeros((60, 60), dtype=bool)
    obstacles[30, 41] = True  # the robot's cell is (30, 30): the post is 0.55 m east
    masks = lattice_masks(obstacles, res, 0.0, 0.0, np.asarray(PROFILE.footprint))
    east, west = int(np.argmin(np.abs(HEADINGS))), int(np.argmin(np.abs(HEADINGS - math.pi)))
    assert not masks.pose_free[east, 30, 30] and masks.pose_free[west, 30, 30]
    north = int(np.argmin(np.abs(HEADINGS - math.pi / 2)))
    assert masks.pose_free[north, 30, 30]  # 0.3 m half-width clears it sideways
    assert not masks.spin_free[east, 30, 30]  # turning off east still sweeps the post


def test_a_robot_left_behind_gets_a_path_from_where_it_is():
    """The desired pose ran 2 m ahead while the robot was held: after behind_replan_s the
    planner plans from the robot's own pose instead of from the unreachable desired one."""
    bus, node, paths, statuses = _node()
    grid = cspace(room())
    bus.publish("cspace/lidar", grid)
    bus.publish("pose_actual", PoseEstimate(0.0, 1.5, 5.0, 0.0))
    bus.publish("pose_goal", PoseGoal(0.0, 1, (Goal(8.5, 5.0),)))
    node.step(0.0)
    assert len(paths) == 1
    params = PlannerParams()
    t = 0.0
    while t < params.behind_replan_s + 0.2:
        t += 0.1
        bus.publish("crawler_des_state", CrawlerState(t, 1, 0, 2.0, 3.5, 5.0, 0.0, 0.0,
                                                      SegType.LINE, 0.0))
        bus.publish("pose_actual", PoseEstimate(t, 1.5, 4.8, 0.3))  # held 2 m back
        node.step(t)
    assert len(paths) == 2 and node.plans["behind"] == 1
    first = sg.from_path_list(paths[-1])[0]
    assert (first.ref_x, first.ref_y) == pytest.approx((1.5, 4.8))
    assert sg.start_pose(first)[2] == pytest.approx(0.3)
    # it says so: the crawler starts it where the robot is, not near the old desired pose
    assert paths[-1].from_robot and not paths[0].from_robot


def test_a_robot_behind_a_desired_pose_gone_into_an_obstacle_plans_from_where_it_is():
    """The robot was held 2 m behind its desired pose, then a map update put that desired
    pose inside an obstacle: the plan from it fails (``start_blocked``), and would for good.
    The planner plans from the robot's own pose instead, at once."""
    bus, node, paths, statuses = _node()
    occ = room()
    bus.publish("cspace/lidar", cspace(occ))
    bus.publish("pose_actual", PoseEstimate(0.0, 1.5, 5.0, 0.0))
    bus.publish("pose_goal", PoseGoal(0.0, 1, (Goal(8.5, 5.0),)))
    node.step(0.0)
    assert len(paths) == 1
    bus.publish("crawler_des_state", CrawlerState(0.1, paths[-1].path_id, 0, 2.0, 3.5, 5.0,
                                                  0.0, 0.0, SegType.LINE, 0.0))
    bus.publish("pose_actual", PoseEstimate(0.1, 1.5, 4.8, 0.0))
    occ[96:104, 66:74] = True  # a box at (3.3 .. 3.7, 4.8 .. 5.2) m, around the desired pose
    bus.publish("cspace/lidar", cspace(occ, stamp=0.1))
    node.step(0.1)
    assert len(paths) == 2 and statuses[-1].state == "ok"
    first = sg.from_path_list(paths[-1])[0]
    assert (first.ref_x, first.ref_y) == pytest.approx((1.5, 4.8))
    assert paths[-1].from_robot


def _boxes(seed: int, n: int = 160) -> np.ndarray:
    """An 8 x 8 m room with 6-13 random boxes."""
    rng = np.random.default_rng(seed)
    occupied = np.zeros((n, n), bool)
    occupied[:2, :] = occupied[-2:, :] = occupied[:, :2] = occupied[:, -2:] = True
    for _ in range(rng.integers(6, 14)):
        r, c = rng.integers(0, n, 2)
        h, w = rng.integers(3, 40, 2)
        occupied[r:r + h, c:c + w] = True
    return occupied


@pytest.mark.parametrize("seed", [143, 241])
def test_where_the_weighted_search_cuts_a_corner_the_body_cannot_round_the_exact_one_is_tried(
        seed):
    """The small indoor robot (0.6 x 0.5 m padded) among boxes: the weighted search's way
    at the side margin hugs a box diagonally and the body does not fit; the exact search's
    way at that margin does, and is found before narrower margins and the lattice give up
    (the planner said 'partial' here before)."""
    from optctl.app.registry import footprint_policy, load_config
    from perception.inflation import inflate
    from perception.mapper_base import cost_model

    config = load_config(Path(__file__).resolve().parents[2] / "configs" / "indoor_small.yaml")
    occupied = _boxes(seed)
    grid = CSpaceGrid(0.0, RES, 0.0, 0.0, inflate(occupied, np.ones_like(occupied),
                                                  cost_model(config.lidar_mapper.grid,
                                                             config.robot)))
    rng = np.random.default_rng(seed + 99)
    free = np.argwhere(grid.cells == 0)
    a, b = free[rng.integers(len(free), size=2)]
    start = ((a[1] + 0.5) * RES, (a[0] + 0.5) * RES, float(rng.uniform(-3, 3)))
    goal = Goal((b[1] + 0.5) * RES, (b[0] + 0.5) * RES, None, 0.2)
    planner = GridPlanner(config.planner, config.robot, policy=footprint_policy(config))
    result = planner.plan(grid, start, [goal])
    assert result.state == "ok", result.detail
    assert planner.first_blocked_m(grid, result.segments) == math.inf
    shortest = GridPlanner.shortest_way(config.planner, config.robot,
                                        footprint_policy(config)).plan(grid, start, [goal])
    assert sg.path_length_m(result.segments) < 1.3 * sg.path_length_m(shortest.segments)


@pytest.mark.parametrize("angle_rad", [-1.25, 0.4, 2.2])
def test_a_corridor_at_an_odd_angle_is_driven_as_one_straight_line(angle_rad):
    """A corridor the grid's axes do not run along: the weighted search's way leaves the
    start on a diagonal and joins the middle later, and the cost field's ridge down the
    middle is a staircase of cells. Pulled only to the next turn, both stayed, each turn a
    spin or a slow arc (on the Intel building's 35 m trip the plan took 1.17x the shortest
    way's time for them); the planner's way is the one straight line."""
    import cv2

    from optctl.app.registry import footprint_policy, load_config
    from optctl.control.speed_plan import Limits, plan
    from perception.inflation import inflate
    from perception.mapper_base import cost_model

    config = load_config(Path(__file__).resolve().parents[2] / "configs" / "indoor_small.yaml")
    length_m, width_m, centre = 12.0, 1.3, np.array([8.0, 8.0])
    along = np.array([math.cos(angle_rad), math.sin(angle_rad)])
    across = np.array([-along[1], along[0]])
    corners = [centre + sa * along * length_m / 2 + sw * across * width_m / 2
               for sa, sw in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    free = np.zeros((320, 320), dtype=np.uint8)
    cv2.fillPoly(free, [np.round(np.array(corners) / RES).astype(np.int32)], 1)
    occupied = free == 0
    grid = CSpaceGrid(0.0, RES, 0.0, 0.0, inflate(occupied, np.ones_like(occupied),
                                                  cost_model(config.lidar_mapper.grid,
                                                             config.robot)))
    a, b = centre - along * (length_m / 2 - 1.0), centre + along * (length_m / 2 - 1.0)
    planner = GridPlanner(config.planner, config.robot, policy=footprint_policy(config))
    result = planner.plan(grid, (a[0], a[1], angle_rad), [Goal(b[0], b[1])])
    assert result.state == "ok", result.detail
    assert planner.first_blocked_m(grid, result.segments) == math.inf
    spins = [s for s in result.segments if s.seg_type == SegType.SPIN_IN_PLACE
             and abs(s.length) > 0.05]
    assert not spins
    limits = Limits.from_robot(config.robot)
    straight = plan([sg.line(a[0], a[1], angle_rad, length_m - 2.0, planner.limits)], limits)
    assert plan(list(result.segments), limits).time_s() <= 1.03 * straight.time_s()


def test_a_tight_gap_is_taken_rather_than_a_tour_that_keeps_a_margin():
    """A post narrows a corridor to a gap the small robot's body fits through only without
    the side margin; the way round keeps the margin but is twice as long. The planner took
    the tour (in the Freiburg building, explored, a 55 m tour for a 19 m trip, and the
    robot shuttled between the two); it takes the gap."""
    from optctl.app.registry import footprint_policy, load_config
    from perception.inflation import inflate
    from perception.mapper_base import cost_model

    config = load_config(Path(__file__).resolve().parents[2] / "configs" / "indoor_small.yaml")
    occupied = np.zeros((120, 200), dtype=bool)  # 10 x 6 m
    occupied[:, :2] = occupied[:, -2:] = occupied[:2, :] = occupied[-2:, :] = True
    occupied[32:34, 30:170] = True  # the corridor's far wall at y = 1.6 m, open at both ends
    occupied[2:19, 100] = True  # a post from the near wall: a 0.65 m gap
    grid = CSpaceGrid(0.0, RES, 0.0, 0.0, inflate(occupied, np.ones_like(occupied),
                                                  cost_model(config.lidar_mapper.grid,
                                                             config.robot)))
    planner = GridPlanner(config.planner, config.robot, policy=footprint_policy(config))
    result = planner.plan(grid, (2.0, 0.8, 0.0), [Goal(8.0, 0.8)])
    assert result.state == "ok", result.detail
    assert planner.first_blocked_m(grid, result.segments) == math.inf
    assert sg.path_length_m(result.segments) < 1.1 * 6.0


def _small_robot(occupied: np.ndarray):
    """The small indoor robot's C-space of ``occupied``, its planner, and its padded body
    (0.6 x 0.5 m)."""
    from optctl.app.registry import footprint_policy, load_config
    from perception.inflation import inflate
    from perception.mapper_base import cost_model

    config = load_config(Path(__file__).resolve().parents[2] / "configs" / "indoor_small.yaml")
    cells = inflate(occupied, np.ones_like(occupied), cost_model(config.lidar_mapper.grid,
                                                                 config.robot))
    planner = GridPlanner(config.planner, config.robot, policy=footprint_policy(config))
    corners = np.array(config.robot.footprint)
    body = corners + np.sign(corners) * config.robot.footprint_padding_m
    return cells, planner, body


def _two_channels():
    """A 2 m wall between the start and the goal, pierced by two 0.7 m channels: a short
    one with two square bends the small robot's padded 0.6 x 0.5 m body cannot turn in,
    and a straight one 8 m away. The centre fits through both, no margin fits either."""
    occupied = room(240)[:160]  # 12 x 8 m
    occupied[-2:, :] = True
    occupied[60:100, :] = True  # the wall, y 3..5 m
    occupied[60:90, 40:54] = occupied[76:90, 40:78] = occupied[76:100, 64:78] = False
    occupied[60:100, 210:224] = False  # the straight channel, x 10.5..11.2 m
    return (occupied, *_small_robot(occupied))


def test_a_gap_the_body_cannot_turn_in_is_passed_by_another_way_round():
    """The tightest way is through the bends, so every margin's way collided and the
    planner said there was no way (the robot followed the wall into the dead end); it
    drives the straight channel."""
    occupied, cells, planner, body = _two_channels()
    grid = CSpaceGrid(0.0, RES, 0.0, 0.0, cells)
    result = planner.plan(grid, (2.35, 1.5, math.pi / 2), [Goal(3.55, 6.5)])
    assert result.state == "ok", result.detail
    assert swept_contacts(occupied, result.segments, body) == 0
    poses, _ = sg.sample_path(result.segments, 0.05)
    assert poses[:, 0].max() > 10.5  # through the straight channel
    assert sg.path_length_m(result.segments) < 1.1 * (math.hypot(10.85 - 2.35, 3.0 - 1.5)
                                                      + 2.0 + math.hypot(10.85 - 3.55, 1.5))


def test_no_tour_through_unseen_space_round_a_gap_seen_too_tight():
    """The same walls, but no sensor has seen either side of the straight channel: the
    way round is a guess 3x longer, where a gap seen too narrow from afar is often a
    smeared map that opens once near (in the Freiburg building, explored, the robot took
    65 m tours through the unseen and back for a gap it then drove through). The planner
    says there is no way, and the partial path stays this side of the unseen."""
    occupied, cells, planner, _ = _two_channels()
    cells = cells.copy()
    cells[2:60, 180:238] = cells[100:158, 180:238] = -1  # x 9..11.9 m, both sides
    grid = CSpaceGrid(0.0, RES, 0.0, 0.0, cells)
    result = planner.plan(grid, (2.35, 1.5, math.pi / 2), [Goal(3.55, 6.5)])
    assert result.state == "partial", result.detail
    poses, _ = sg.sample_path(result.segments, 0.05)
    assert poses[:, 0].max() < 9.0


def test_a_robot_facing_a_dead_end_it_cannot_turn_in_backs_out_first():
    """Braked in a 0.65 m dead end (a gap the map has just closed), the small robot can
    neither spin (its padded body needs 0.78 m) nor drive on: it backs out along its
    heading to where it can turn, and only then drives to the goal; before, the planner
    said partial and the robot stood there until the run gave the goal up."""
    occupied = room(120)[:80]  # 6 x 4 m
    occupied[-2:, :] = True
    occupied[40:, :] = True
    occupied[40:70, 50:63] = False  # the dead end: x 2.5..3.15 m, y 2.0..3.5 m
    cells, planner, body = _small_robot(occupied)
    grid = CSpaceGrid(0.0, RES, 0.0, 0.0, cells)
    result = planner.plan(grid, (2.8, 2.6, math.pi / 2), [Goal(4.5, 1.0)])
    assert result.state == "ok", result.detail
    back = result.segments[0]
    assert back.seg_type == SegType.REVERSE_LINE and back.init_tan_angle == pytest.approx(
        math.pi / 2)
    assert sg.end_pose(back)[1] <= 2.0  # out of the dead end before it turns
    assert swept_contacts(occupied, result.segments, body) == 0
    assert all(seg.seg_type != SegType.REVERSE_LINE for seg in result.segments[1:])
    end = sg.end_pose(result.segments[-1])
    assert math.hypot(end[0] - 4.5, end[1] - 1.0) <= 0.05
