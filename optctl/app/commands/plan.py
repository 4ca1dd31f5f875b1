"""``optctl plan MAP.map --scen FILE.scen``: offline planning on MovingAI benchmarks.

Point robot, no inflation, 8-connected semantics without corner cutting. Each query runs the
planner's search (JPS, string pulling) and segment fitting (lines and spins: a point robot
has no turn radius); the path is then checked by an independent dense sampler and its length
compared with the scenario's optimal 8-connected length (``RATIO_NOTE``: a ratio below 1 is
expected, not an error).
"""

from __future__ import annotations

import math
import time

import numpy as np

from optctl.core.errors import UserError
from optctl.core.output import emit, table
from planning import segments as sg
from planning.fitting import fit_segments
from planning.grid_search import GridSearch, polyline_collisions, weights_from_blocked
from robot_io.formats.movingai import read_map, read_scen, spread

#: why ``mean_length_ratio`` is usually below 1: printed under the figures and in --help
RATIO_NOTE = ("length ratio = our path length / the scenario's optimal 8-connected length; "
              "below 1 because any-angle (string-pulled) paths are shorter than the best "
              "8-connected path")


def add_arguments(parser) -> None:
    parser.epilog = RATIO_NOTE
    parser.add_argument("map", help="a MovingAI .map file")
    parser.add_argument("--scen", required=True, help="its .scen file")
    parser.add_argument("--limit", type=int, default=None,
                        help="take N scenario lines spread over all buckets")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON last")


def run(blocked, scenarios) -> dict:
    """Figures of the issue's acceptance for ``scenarios`` on the ``blocked`` grid."""
    w = weights_from_blocked(blocked)
    search = GridSearch(blocked.shape)
    limits = sg.SegmentLimits(1.0, 1.0, 1.0, 1.0)
    times, ratios = [], []
    solvable = solved = collisions = 0
    for s in scenarios:
        if not math.isfinite(s.optimal_length) or blocked[s.start_row, s.start_col] or \
                blocked[s.goal_row, s.goal_col]:
            continue
        solvable += 1
        start = (s.start_col + 0.5, s.start_row + 0.5)
        goal = (s.goal_col + 0.5, s.goal_row + 0.5)
        t0 = time.perf_counter()
        result = search.search(w, start, goal, uniform=True)
        segments = fit_segments(result.waypoints, 0.0, None, limits, 0.0) if result.reached \
            else ()
        times.append(time.perf_counter() - t0)
        if not result.reached:
            continue
        solved += 1
        corners = [sg.start_pose(seg)[:2] for seg in segments] + [sg.end_pose(segments[-1])[:2]]
        collisions += polyline_collisions(blocked, np.array(corners)) > 0
        length = sg.path_length_m(segments)
        ratios.append(length / s.optimal_length if s.optimal_length > 0 else
                      (1.0 if length == 0 else math.inf))
    ms = np.array(times) * 1e3
    return {
        "queries": len(scenarios), "solvable": solvable, "solved": solved,
        "collisions": int(collisions),
        "max_length_ratio": float(max(ratios)) if ratios else math.nan,
        "mean_length_ratio": float(np.mean(ratios)) if ratios else math.nan,
        "median_ms": float(np.median(ms)) if len(ms) else math.nan,
        "p95_ms": float(np.percentile(ms, 95)) if len(ms) else math.nan,
    }


def main(args) -> int:
    blocked = read_map(args.map)
    scenarios = read_scen(args.scen)
    if args.limit is not None and args.limit < 1:
        raise UserError(f"--limit must be >= 1, got {args.limit}")
    height, width = blocked.shape
    for s in scenarios:
        if (s.width, s.height) != (width, height):
            raise UserError(f"{args.scen}:{s.line}: scenario is for a {s.width}x{s.height} map, "
                            f"{args.map} is {width}x{height}")
    figures = run(blocked, spread(scenarios, args.limit))
    emit(figures, args.json, text=f"{table(figures)}\n({RATIO_NOTE})")
    return 0
