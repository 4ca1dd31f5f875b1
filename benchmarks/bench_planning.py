"""Planner speed: our search + segment fitting vs. pyastar2d, and a 1000×1000 replan.

MovingAI part: the same queries (spread over every bucket of every shared map) through our
planner (JPS, string pulling, line/spin fitting) and through pyastar2d (C++ A*, cell path
only), timed alternately in the same run; the paths' lengths against the listed optimum and
pyastar2d's corner cuts are reported too (untimed), since they are why it is not used.
Replan part: a 1000×1000 C-space grid (0.05 m, inflated, cost fall-off), a path planned,
then a wall dropped across it; the timed call is the node's replan (block check of the old
path + search + fitting + footprint checks).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from benchmarks.data import DATA as SHARED
from optctl.core.output import emit, table

DATA = SHARED / "movingai"
MAPS = ("arena", "den312d", "8room_000", "Berlin_0_256", "maze512-1-0", "random512-10-0")


def _movingai(per_map: int) -> dict:
    import pyastar2d

    from planning import segments as sg
    from planning.fitting import fit_segments
    from planning.grid_search import GridSearch, polyline_collisions, weights_from_blocked
    from robot_io.formats.movingai import read_map, read_scen, spread

    ours, peer, our_ratio, peer_ratio = [], [], [], []
    peer_cuts = 0
    limits = sg.SegmentLimits(1.0, 1.0, 1.0, 1.0)
    for name in MAPS:
        blocked = read_map(DATA / "maps" / f"{name}.map")
        scen = spread(read_scen(DATA / "scen" / f"{name}.map.scen"), per_map)
        w = weights_from_blocked(blocked)
        search = GridSearch(blocked.shape)
        search.search(w, (scen[0].start_col + .5, scen[0].start_row + .5),
                      (scen[0].goal_col + .5, scen[0].goal_row + .5), uniform=True)  # compile
        for s in scen:
            t0 = time.perf_counter()
            r = search.search(w, (s.start_col + .5, s.start_row + .5),
                              (s.goal_col + .5, s.goal_row + .5), uniform=True)
            segments = fit_segments(r.waypoints, 0.0, None, limits, 0.0)
            t1 = time.perf_counter()
            cells = pyastar2d.astar_path(w, (s.start_row, s.start_col),
                                         (s.goal_row, s.goal_col), allow_diagonal=True)
            t2 = time.perf_counter()
            ours.append(t1 - t0)
            peer.append(t2 - t1)
            # path quality, untimed: pyastar2d moves diagonally past blocked cells and
            # counts a diagonal step as 1, so its paths cut corners and run long
            if s.optimal_length > 0:
                pts = cells[:, ::-1] + 0.5
                our_ratio.append(sg.path_length_m(segments) / s.optimal_length)
                peer_ratio.append(float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))
                                  / s.optimal_length)
                peer_cuts += polyline_collisions(blocked, pts) > 0
    ours_ms, peer_ms = np.array(ours) * 1e3, np.array(peer) * 1e3
    return {"queries": len(ours), "median_ms": float(np.median(ours_ms)),
            "p95_ms": float(np.percentile(ours_ms, 95)),
            "pyastar2d_median_ms": float(np.median(peer_ms)),
            "pyastar2d_p95_ms": float(np.percentile(peer_ms, 95)),
            "ratio_vs_pyastar2d": float(np.median(ours_ms) / np.median(peer_ms)),
            "max_length_ratio": float(max(our_ratio)),
            "pyastar2d_max_length_ratio": float(max(peer_ratio)),
            "pyastar2d_corner_cutting_paths": int(peer_cuts)}


def _cspace(occupied: np.ndarray, resolution: float, inscribed: float):
    from scipy import ndimage

    from optctl.core.messages import CSpaceGrid

    d = ndimage.distance_transform_edt(~occupied) * resolution
    cost = np.where(d <= inscribed, 100, np.clip(99 * np.exp(-3 * (d - inscribed)), 0, 99))
    return CSpaceGrid(0.0, resolution, 0.0, 0.0, cost.astype(np.int8), source="bench")


def _replan(repeats: int) -> dict:
    from optctl.core.bus import Bus
    from optctl.core.messages import CrawlerState, Goal, PoseEstimate, PoseGoal
    from optctl.core.robot import RobotProfile
    from planning.planner import PathPlanner, PlannerParams

    n, res = 1000, 0.05
    profile = RobotProfile()
    occ = np.zeros((n, n), dtype=bool)
    occ[:, :2] = occ[:, -2:] = occ[:2, :] = occ[-2:, :] = True
    grid = _cspace(occ, res, profile.inscribed_radius_m)
    occ_wall = occ.copy()
    occ_wall[300:700, 500:510] = True  # 20 m wall across the straight path
    walled = _cspace(occ_wall, res, profile.inscribed_radius_m)
    times = []
    for i in range(repeats):
        bus = Bus()
        # the wall believed at once (no blocked_patience_s): the replan's cost is timed
        node = PathPlanner(PlannerParams(blocked_patience_s=0.0), profile).bind(bus)
        bus.publish("pose_actual", PoseEstimate(0.0, 5.0, 25.0, 0.0))
        bus.publish("cspace/lidar", grid)
        bus.publish("pose_goal", PoseGoal(0.0, 1, (Goal(45.0, 25.0, 0.0),)))
        node.step(0.0)
        bus.publish("crawler_des_state", CrawlerState(0.1, node.path_id, 1, 0.5, 5.5, 25.0,
                                                      0.0, 0.0, 1, 0.5))
        bus.publish("cspace/lidar", walled)
        t0 = time.perf_counter()
        node.step(0.1 + i)
        times.append(time.perf_counter() - t0)
        # the replan happened, and its path is clear of the wall for the whole footprint
        assert node.plans["blocked"] == 1 and node.state == "ok", (node.plans, node.state)
        assert math.isinf(node.core.first_blocked_m(walled, node.path))
    ms = np.array(times) * 1e3
    return {"replan_1000_median_ms": float(np.median(ms)),
            "replan_1000_max_ms": float(ms.max())}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-map", type=int, default=100, help="queries per map")
    parser.add_argument("--repeats", type=int, default=7, help="replans timed")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if not (DATA / "maps").is_dir():
        raise SystemExit(f"bench_planning: MovingAI maps not found under {DATA} "
                         "(set OPTCTL_DATA to the shared data folder)")
    figures = {**_movingai(args.per_map), **_replan(args.repeats)}
    text = table({"ours median ms (search + fitting)": figures["median_ms"],
                  "pyastar2d median ms (cell path)": figures["pyastar2d_median_ms"],
                  "ours p95 ms": figures["p95_ms"],
                  "pyastar2d p95 ms": figures["pyastar2d_p95_ms"],
                  "ratio ours / pyastar2d (bar <= 2)": figures["ratio_vs_pyastar2d"],
                  "ours max length / 8-connected optimum": figures["max_length_ratio"],
                  "pyastar2d max length / optimum": figures["pyastar2d_max_length_ratio"],
                  "pyastar2d paths cutting a corner": figures["pyastar2d_corner_cutting_paths"],
                  "replan 1000x1000 median ms (bar <= 50)": figures["replan_1000_median_ms"]},
                 title=f"planning on {figures['queries']} MovingAI queries")
    emit(figures, args.json, text=text)
    return figures


if __name__ == "__main__":
    main()
