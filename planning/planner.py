"""The path planner: fused C-space maps + goal + start pose -> a line/arc/spin path list.

:class:`GridPlanner` is the algorithm without the bus (search, string pulling, segment
fitting, footprint checks, partial solutions); :class:`PathPlanner` is the node that feeds
it, replans when the remaining path gets blocked or the goal changes, and reports a status.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from optctl.core.config import param
from optctl.core.messages import (
    CrawlerState,
    CSpaceGrid,
    Goal,
    PathList,
    PathSegment,
    PoseEstimate,
    PoseGoal,
    SegType,
    Status,
)
from optctl.core.node import Node
from optctl.core.robot import RobotProfile
from perception.cspace_input import CSPACE_TOPICS, CSpaceInput
from planning import segments as sg
from planning.bug import follow_boundary
from planning.fitting import arc_limits, fit_segments
from planning.footprint import FootprintPolicy
from planning.grid_search import GridSearch, line_cost, straighten
from planning.lattice import LatticeSearch, corners, shortcut

#: the heading lattice searches the centre path's bounding box this much wider each side
LATTICE_WINDOW_M = 3.0
WINDOW_BLOCK = 32
#: a robot whose footprint cannot turn where it stands (midway along a tight way, between
#: the places the lattice turned it) drives on along its heading up to this far, in steps
#: of this, to where the lattice can take over
AHEAD_M = 1.0
AHEAD_STEP_M = 0.1
#: nor there: it backs out the way it faces, up to this far in steps of this (m), to where
#: a way forwards fits (braked facing a gap the map has just closed, it cannot turn)
BACK_OUT_M = 1.0
BACK_OUT_STEP_M = 0.25
#: a waypoint this close (cells) to the free chord between its neighbours is dropped
JOG_CELLS = 1.0
#: a way kept off the C-space obstacles is taken over the tightest way only while it
#: takes at most this much longer (a margin is comfort, not worth a tour of the building)
MARGIN_DETOUR = 1.25
#: places where the body does not fit on the centre's way, blocked one by one, before the
#: planner says there is no way
TIGHT_TRIES = 5
#: a way round a tight place that keeps a margin the long way is taken only while at most
#: this much of it lies in unseen space, m
UNSEEN_TOUR_M = 1.0


@dataclass(frozen=True)
class PlannerParams:
    rate_hz: float = param(10.0, lo=0.0, hi=1000.0, open_lo=True)
    goal_tolerance_m: float = param(0.0, lo=0.0, hi=100.0,
                                    doc="move a blocked goal to the nearest free pose "
                                        "within this distance (0: report it instead)")
    min_turn_radius_m: float = param(0.5, lo=0.0, hi=100.0)
    max_turn_radius_m: float = param(0.0, lo=0.0, hi=1000.0,
                                     doc="a corner takes the widest arc up to this radius "
                                         "that its lines and the footprint check allow (a "
                                         "wider arc is driven faster); 0: up to where the "
                                         "lateral acceleration no longer limits the speed "
                                         "(max_speed²/max_lateral_accel); at or below "
                                         "min_turn_radius_m every arc has the minimum radius")
    cost_weight: float = param(1.0, lo=0.0, hi=100.0,
                               doc="step cost = length * (1 + cost_weight * cost / 100)")
    heuristic_weight: float = param(2.0, lo=1.0, hi=10.0,
                                    doc="weighted A* (path at most this factor longer "
                                        "than the cost-optimal one)")
    slow_cost: int = param(50, lo=0, hi=100, doc="segments touching this cost get "
                                                 "slow_speed_factor")
    slow_speed_factor: float = param(0.5, lo=0.05, hi=1.0)
    bug_follow_m: float = param(5.0, lo=0.0, hi=1000.0,
                                doc="boundary following appended to a partial path")
    coarse_above_cells: int = param(250_000, lo=0, hi=10**9,
                                    doc="maps with more cells are searched at half "
                                        "resolution first (string pulled at full)")
    behind_replan_s: float = param(2.0, lo=0.0, hi=1000.0,
                                   doc="the robot fallen behind the desired pose (further "
                                       "than robot.max_following_error_m) this long: plan "
                                       "again from where it is")
    lattice_resolution_m: float = param(0.1, lo=0.005, hi=1.0,
                                        doc="cell of the heading lattice searched where "
                                            "the footprint must turn in a tight place")
    lattice_fallback: bool = param(True, doc="where the footprint collides on every centre "
                                             "path, search the heading lattice (off: "
                                             "report partial instead)")
    blocked_patience_s: float = param(1.0, lo=0.0, hi=60.0,
                                      doc="a map that blocks a path planned less than 5 s "
                                          "ago further ahead than the robot needs to brake "
                                          "and clear it replans only once the path has "
                                          "stayed blocked this long (two full maps): a door "
                                          "that one map shows a cell narrower must not "
                                          "send the robot round the building; nearer, or "
                                          "an older path, at once (the profiler brakes for "
                                          "it meanwhile)")
    reverse_speed_mps: float = param(0.3, lo=0.01, hi=20.0,
                                     doc="fastest the robot backs out of a place where "
                                         "its body cannot turn and no way forwards fits")
    give_up_s: float = param(30.0, lo=0.1, hi=86400.0,
                             doc="the goal (or the start) off the map or inside an "
                                 "obstacle this long with no new goal and no path found "
                                 "meanwhile: report gave_up (optctl run then ends, "
                                 "exit status 3)")


@dataclass
class _Ladder:
    """What the margin ladder found: a way the body fits on, or what is left to go on."""

    found: PlanResult | None = None
    tried: list[float] = field(default_factory=list)  # the margins searched, m
    centre: np.ndarray | None = None  # the centre's last way found (cells)
    tight: tuple[PathSegment, ...] | None = None  # the last margin-0 way the body hit
    last: object = None  # the last search's result, reached or not
    tour: bool = False  # found keeps a margin the long way round; the tightest way collided


@dataclass(frozen=True)
class PlanResult:
    """What one planning call produced; ``segments`` is empty unless a path was found."""

    state: str  # ok, goal_moved, partial, goal_blocked, goal_off_map, start_blocked,
    # start_off_map, invalid_goal, invalid_start, no_map
    segments: tuple[PathSegment, ...] = ()
    detail: str = ""
    goal: Goal | None = None
    estimated_time_s: float = math.inf

    @property
    def has_path(self) -> bool:
        return bool(self.segments)


def estimated_time_s(segments: Sequence[PathSegment]) -> float:
    """Drive time at each segment's limits plus a stop-and-go allowance for every spin."""
    total = 0.0
    for seg in segments:
        if seg.seg_type == SegType.SPIN_IN_PLACE:
            total += seg.length / seg.max_spin + (seg.max_speed / seg.max_decel if seg.length
                                                  else 0.0)
        else:
            total += seg.length / seg.max_speed
    return total


class GridPlanner:
    """Plans on one fused C-space grid; keeps its search workspace between calls."""

    def __init__(self, params: PlannerParams, profile: RobotProfile,
                 policy: FootprintPolicy | None = None, shortest: bool = False):
        self.params = params
        #: try the clearance margins narrowest first (see :meth:`shortest_way`)
        self.shortest = shortest
        self.profile = profile
        self.limits = sg.SegmentLimits.from_profile(profile)
        self._search: GridSearch | None = None
        #: whether the body fits (default: the shipped footprint policy)
        self.policy = policy if policy is not None else FootprintPolicy(profile)
        self._clear: tuple[CSpaceGrid, np.ndarray] | None = None
        self._window: tuple | None = None  # the lattice's window of the last map
        #: the widest arc a corner may take
        self._max_turn_radius_m = params.max_turn_radius_m or (
            profile.max_speed_mps ** 2 / profile.max_lateral_accel_mps2)
        self.lattice = LatticeSearch(self.policy, profile.max_speed_mps,
                                     profile.max_spin_radps,
                                     resolution_m=params.lattice_resolution_m)

    @classmethod
    def shortest_way(cls, params: PlannerParams, profile: RobotProfile,
                     policy: FootprintPolicy | None = None) -> GridPlanner:
        """A planner for the shortest way the footprint fits, not the roomiest a robot
        drives (the yardstick of ``optimal_time_ratio``): no cost for clearance (so no
        slowing near obstacles either), the clearance margins narrowest first, an exact
        (unweighted, single-scale) search."""
        return cls(replace(params, cost_weight=0.0, heuristic_weight=1.0,
                           coarse_above_cells=10 ** 9), profile, policy, shortest=True)

    # -- maps ---------------------------------------------------------------------------
    def weights(self, grid: CSpaceGrid) -> np.ndarray:
        """Step-cost multipliers of the map's cells (float32, inf blocked): the policy's
        lethal and unknown cells, ``cost_weight`` below."""
        return self.policy.cost_weights(grid, self.params.cost_weight)

    def _clearance(self, grid: CSpaceGrid, w: np.ndarray) -> np.ndarray:
        """Metres from every cell centre to the nearest blocked cell; cached per map."""
        if self._clear is None or self._clear[0] is not grid:
            self._clear = (grid, _distance_to_blocked(w) * grid.resolution_m)
        return self._clear[1]

    def _with_margin(self, grid: CSpaceGrid, w: np.ndarray, margin_m: float, start_xy,
                     goal_xy) -> np.ndarray:
        """``w`` with cells within ``margin_m`` of a blocked one blocked too, except around
        the start and the goal (so a robot beside a wall can still leave and arrive)."""
        res = grid.resolution_m
        k = margin_m / res
        if k <= 3:  # a small disk: a dilation is far cheaper than a distance transform
            dr, dc = np.mgrid[-3:4, -3:4]
            kernel = (np.hypot(dr, dc) <= k).astype(np.uint8)
            near = cv2.dilate(np.ascontiguousarray((~(w < np.inf)).view(np.uint8)), kernel,
                              borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
        else:
            near = self._clearance(grid, w) <= margin_m
        out = np.where(near, np.float32(np.inf), w)
        rows, cols = w.shape
        n = int(math.ceil(k)) + 1
        for x, y in (start_xy, goal_xy):
            c, r = int(x), int(y)
            r0, r1 = max(0, r - n), min(rows, r + n + 1)
            c0, c1 = max(0, c - n), min(cols, c + n + 1)
            out[r0:r1, c0:c1] = w[r0:r1, c0:c1]
        return out

    def first_blocked_m(self, grid: CSpaceGrid, segments: Sequence[PathSegment]) -> float:
        """Metres along the path to the first place where the footprint collides."""
        return self.policy.first_blocked_m(grid, segments)

    # -- planning -----------------------------------------------------------------------
    def plan(self, grid: CSpaceGrid | None, start: tuple[float, float, float],
             goals: Sequence[Goal], prefix: Sequence[PathSegment] = ()) -> PlanResult:
        """Path from ``start`` (or the end of ``prefix``, kept as it is) to the quickest goal.

        Never raises on bad input: every failure is a state of the result.
        """
        if grid is None or grid.cells.size == 0:
            return PlanResult("no_map", detail="no C-space map received yet")
        if not all(math.isfinite(v) for v in start):
            return PlanResult("invalid_start", detail=f"start pose is not finite: {start}")
        prefix = tuple(prefix)
        if prefix:
            start = sg.end_pose(prefix[-1])
        valid = [g for g in goals if math.isfinite(g.x) and math.isfinite(g.y) and (
            g.psi is None or math.isfinite(g.psi))]
        if not valid:
            return PlanResult("invalid_goal", detail="goal coordinates are not finite")
        w = self.weights(grid)
        res = grid.resolution_m
        sx, sy = (start[0] - grid.origin_x) / res, (start[1] - grid.origin_y) / res
        rows, cols = w.shape
        if not (0 <= sx < cols and 0 <= sy < rows):
            return PlanResult("start_off_map", detail=f"start ({start[0]:.2f}, {start[1]:.2f})"
                              " is outside the map")
        if not w[int(sy), int(sx)] < np.inf:
            return PlanResult("start_blocked", detail=f"start ({start[0]:.2f}, {start[1]:.2f})"
                              " is inside an obstacle")
        if self._search is None or self._search.shape != w.shape:
            self._search = GridSearch(w.shape)
        failures: list[PlanResult] = []
        best: PlanResult | None = None
        for goal in valid:
            result = self._plan_one(grid, w, start, (sx, sy), goal, prefix)
            if result.has_path and result.state != "partial":
                if best is None or result.estimated_time_s < best.estimated_time_s:
                    best = result
            else:
                failures.append(result)
        if best is not None:
            return best
        partial = [f for f in failures if f.has_path]
        if partial:
            return partial[0]
        return failures[0]

    def _goal_cell(self, grid, w, goal: Goal):
        """(gx, gy) in cell units, or a failing result. A blocked goal is moved, if the
        tolerance allows, to the nearest cell where the footprint fits at any heading."""
        res = grid.resolution_m
        gx, gy = (goal.x - grid.origin_x) / res, (goal.y - grid.origin_y) / res
        rows, cols = w.shape
        if not (0 <= gx < cols and 0 <= gy < rows):
            return None, PlanResult("goal_off_map", detail=f"goal ({goal.x:.2f}, {goal.y:.2f}) "
                                    "is outside the map", goal=goal)
        if w[int(gy), int(gx)] < np.inf:
            return (gx, gy), None
        tol = self.params.goal_tolerance_m / res
        if tol > 0:
            r0, r1 = max(0, int(gy - tol)), min(rows, int(gy + tol) + 1)
            c0, c1 = max(0, int(gx - tol)), min(cols, int(gx + tol) + 1)
            rr, cc = np.mgrid[r0:r1, c0:c1]
            d = np.hypot(cc + 0.5 - gx, rr + 0.5 - gy)
            spin_margin = self.margins(grid)[-1]
            ok = (self._clearance(grid, w)[r0:r1, c0:c1] > spin_margin) & (d <= tol)
            if ok.any():
                i = np.argmin(np.where(ok, d, np.inf))
                return (float(cc.flat[i] + 0.5), float(rr.flat[i] + 0.5)), None
        return None, PlanResult("goal_blocked", detail=f"goal ({goal.x:.2f}, {goal.y:.2f}) is "
                                "inside an obstacle", goal=goal)

    def _around_tight_places(self, grid, w, ladder: _Ladder, start, start_xy, target,
                             goal: Goal, prefix, moved: float) -> PlanResult | None:
        """The margins tried again with the place where the body first collides on the
        tightest way blocked, up to ``TIGHT_TRIES`` places: another way round may fit where
        the body does not fit through this gap (nor the lattice turn it through). Said to
        have no way, the robot followed the boundary and wandered the dead end before it."""
        res = grid.resolution_m
        radius = self.policy.circumscribed_radius_m / res
        keep = radius + 2.0  # cells: a place this near the start or goal cannot be avoided
        blocked, tour = w.copy(), None
        n = int(math.ceil(radius))
        dr, dc = np.mgrid[-n:n + 1, -n:n + 1]
        disk = np.hypot(dr, dc) <= radius
        for _ in range(TIGHT_TRIES):
            if ladder.tight is None:
                break
            bad, poses = self.policy.blocked_at(grid, ladder.tight, first_only=True,
                                                from_robot=True)
            x, y = poses[int(np.argmax(bad)), :2]
            col, row = (x - grid.origin_x) / res, (y - grid.origin_y) / res
            if min(math.hypot(col - start_xy[0], row - start_xy[1]),
                   math.hypot(col - target[0], row - target[1])) < keep:
                break
            c, r = int(col), int(row)
            r0, r1 = max(r - n, 0), min(r + n + 1, w.shape[0])
            c0, c1 = max(c - n, 0), min(c + n + 1, w.shape[1])
            patch = disk[r0 - (r - n):r1 - (r - n), c0 - (c - n):c1 - (c - n)]
            blocked[r0:r1, c0:c1][patch] = np.inf
            ladder = self._margin_ladder(grid, blocked, start, start_xy, target, goal, prefix,
                                         moved)
            if ladder.found is not None:
                found = replace(ladder.found, detail=f"{ladder.found.detail}, round a gap the "
                                "body does not fit")
                if not ladder.tour:
                    return found
                if tour is None and self._unseen_m(grid, found.segments) <= UNSEEN_TOUR_M:
                    tour = found  # a shorter way may fit past the next tight place
        return tour

    @staticmethod
    def _unseen_m(grid, segs) -> float:
        """Metres of a way over cells no sensor has seen (a way round them is a guess: a
        gap seen too narrow, once near, is often a smeared map that the next scans open)."""
        poses, _ = sg.sample_path(segs, grid.resolution_m)
        res = grid.resolution_m
        cols = np.clip(((poses[:, 0] - grid.origin_x) / res).astype(int), 0,
                       grid.cells.shape[1] - 1)
        rows = np.clip(((poses[:, 1] - grid.origin_y) / res).astype(int), 0,
                       grid.cells.shape[0] - 1)
        return float(np.count_nonzero(grid.cells[rows, cols] < 0)) * res

    def _margin_ladder(self, grid, w, start, start_xy, target, goal: Goal, prefix,
                       moved: float) -> _Ladder:
        """The centre's way searched with room for the footprint's sides, then to spin
        anywhere, then without (shortest: the other way round), until the body fits on one;
        a search that finds no way leaves only the narrower margins to try."""
        _, side, spin = self.margins(grid)
        plan_margins = [0.0, side, spin] if self.shortest else [side, spin, 0.0]
        ladder, kept = _Ladder(), None
        while plan_margins:
            margin = plan_margins.pop(0)
            ladder.tried.append(margin)
            wm = w if margin == 0 else self._with_margin(grid, w, margin, start_xy, target)
            # the weighted search's way can cut a corner the body cannot round where the
            # exact search's (hugging nothing it need not) fits: that one before narrower
            for weight in dict.fromkeys((self.params.heuristic_weight, 1.0)):
                ladder.last = self._search.search(
                    wm, start_xy, target, uniform=False, heuristic_weight=weight,
                    coarse=w.size > self.params.coarse_above_cells)
                if not ladder.last.reached:
                    break
                ladder.centre = ladder.last.waypoints
                segs, fits = self._fit_way(grid, wm, ladder.centre, start[2], goal.psi, prefix)
                if not fits:
                    ladder.tight = segs if margin == 0 else ladder.tight
                    continue
                how = f"kept {margin:.2f} m off the C-space obstacles" if margin > 0 else ""
                found = _found(segs, how, goal, moved)
                if kept is not None and (found.estimated_time_s * MARGIN_DETOUR
                                         >= kept.estimated_time_s):
                    found = kept  # the tight way saves too little for its tightness
                if (found is kept or margin == 0 or self.shortest
                        or not self._detour(segs, start_xy, target, grid.resolution_m)):
                    ladder.found = found
                    return ladder
                # a margin's way that goes the long way round: against the tightest way
                kept, plan_margins = found, [0.0]
                break
            if not ladder.last.reached:
                plan_margins = [m for m in plan_margins if m < margin]
        ladder.found, ladder.tour = kept, kept is not None
        return ladder

    def _fit_way(self, grid, w, centre, start_psi, goal_psi, prefix
                 ) -> tuple[tuple[PathSegment, ...], bool]:
        """Segments along the centre's way (cells) straightened, or where the body collides
        on that (a chord free for the centre can leave a narrow way's middle, which the
        body needs) along the way as searched; and whether the body fits on them."""
        origin = (grid.origin_x, grid.origin_y)
        segs, straight = (), straighten(w, centre, JOG_CELLS)
        for points in (straight, centre) if len(straight) < len(centre) else (centre,):
            segs = sg.concatenate(prefix, self._fit(grid, w, points * grid.resolution_m
                                                    + origin, start_psi, goal_psi))
            if not math.isfinite(self.first_blocked_m(grid, segs)):
                return segs, True
        return segs, False

    @staticmethod
    def _detour(segs, start_xy, target, res: float) -> bool:
        """Is a way longer than ``MARGIN_DETOUR`` times the straight line (a tighter way may
        be much shorter; any shorter way cannot save enough to be worth searching for)?"""
        straight_m = math.hypot(target[0] - start_xy[0], target[1] - start_xy[1]) * res
        return sg.path_length_m(segs) > MARGIN_DETOUR * straight_m

    def _plan_one(self, grid, w, start, start_xy, goal: Goal, prefix) -> PlanResult:
        target, failure = self._goal_cell(grid, w, goal)
        if failure is not None:
            return failure  # off the map or inside an obstacle: said, never moved silently
        res = grid.resolution_m
        search_goal = target
        moved = math.hypot(target[0] * res + grid.origin_x - goal.x,
                           target[1] * res + grid.origin_y - goal.y)
        ladder = self._margin_ladder(grid, w, start, start_xy, target, goal, prefix, moved)
        if ladder.found is not None:
            return ladder.found
        centre, result, tried = ladder.centre, ladder.last, ladder.tried
        reached_any = centre is not None
        if reached_any and self.params.lattice_fallback:
            # the centre fits through: find where the footprint can turn, from here or, if
            # it cannot turn here, a little further along its heading
            around = np.vstack([centre, (start_xy, target)])
            found = self._lattice_plan(grid, w, start, target, goal, prefix, around)
            if found is None:
                found, _ = self._along(
                    grid, prefix, lambda m: sg.line(*start, m, self.limits), AHEAD_M,
                    AHEAD_STEP_M, lambda pose, leg: self._lattice_plan(
                        grid, w, pose, target, goal, leg, around))
            if found is None:
                found = self._back_out(grid, w, start, target, goal, prefix, moved, around)
            if found is not None:
                return found
        found = self._around_tight_places(grid, w, ladder, start, start_xy, target, goal,
                                          prefix, moved)
        if found is not None:
            return found
        why = ("the footprint collides on every way the robot's centre could take (margins "
               f"{', '.join(f'{m:.2f}' for m in tried)} m"
               + (", and the heading lattice)" if self.params.lattice_fallback else ")")
               ) if reached_any else "no path to the goal in the map"
        points = result.waypoints * res + (grid.origin_x, grid.origin_y)
        # no path: go to the reachable pose nearest the goal, then follow the boundary, both
        # kept far enough from it that the footprint can spin anywhere on the way
        reach = self.margins(grid)[-1]
        free = self._clearance(grid, w) > reach
        if free[int(start_xy[1]), int(start_xy[0])]:
            result = self._search.search(np.where(free, w, np.float32(np.inf)), start_xy,
                                         search_goal, heuristic_weight=self.params.heuristic_weight)
            points = result.waypoints * res + (grid.origin_x, grid.origin_y)
            if result.reached:  # the goal itself is roomy: this way the footprint may fit
                segs = sg.concatenate(prefix, self._fit(grid, w, points, start[2], goal.psi))
                if not math.isfinite(self.first_blocked_m(grid, segs)):
                    return PlanResult("ok", segs, f"{len(segs)} segments, "
                                      f"{sg.path_length_m(segs):.2f} m, kept {reach:.2f} m "
                                      "off the C-space obstacles", goal, estimated_time_s(segs))
        else:
            free = w < np.inf
        end_cell = (int(result.waypoints[-1][0]), int(result.waypoints[-1][1]))
        steps = int(self.params.bug_follow_m / res)
        walk = follow_boundary(free, end_cell, search_goal, start_xy, steps)
        walk_pts = _simplify(np.where(free, w, np.float32(np.inf)), walk + 0.5) * res + (
            grid.origin_x, grid.origin_y)
        all_pts = np.vstack([points, walk_pts[1:]])
        segs = sg.concatenate(prefix, self._fit(grid, w, all_pts, start[2], None))
        blocked = self.first_blocked_m(grid, segs)
        if math.isfinite(blocked):  # tight spot: drive only as far as the footprint fits
            segs = _prefix_by_distance(segs, max(blocked - res, 0.0))
            if not segs or math.isfinite(self.first_blocked_m(grid, segs)):
                segs = (sg.spin(*start, 0.0, self.limits),)  # not even the first turn: stay
        near = math.hypot(points[-1][0] - goal.x, points[-1][1] - goal.y)
        return PlanResult("partial", segs, f"{why}; partial path to {near:.2f} m from the "
                          f"goal then {len(walk) - 1} cells of boundary following", goal,
                          estimated_time_s(segs))

    def _along(self, grid, prefix, leg_of, reach_m: float, step_m: float, plan_from
               ) -> tuple[PlanResult | None, float]:
        """``plan_from(pose, path)`` from points ``step_m`` apart along ``leg_of(metres)``
        (a leg from the start), up to ``reach_m`` while the body fits on the leg: the first
        path found and how far along it starts (m), or None."""
        along_m = 0.0
        while along_m < reach_m - 1e-9:
            along_m += step_m
            leg = (*prefix, leg_of(along_m))
            if math.isfinite(self.first_blocked_m(grid, leg)):
                break
            found = plan_from(sg.end_pose(leg[-1]), leg)
            if found is not None:
                return found, along_m
        return None, along_m

    def _back_out(self, grid, w, start, target, goal: Goal, prefix, moved: float,
                  around: np.ndarray) -> PlanResult | None:
        """Backwards along the heading, ``BACK_OUT_STEP_M`` at a time while the body fits,
        then the margins and the lattice from there: a way out of a place the body cannot
        turn in (Nav2's back-up recovery, planned rather than tried blind)."""
        res = grid.resolution_m
        limits = replace(self.limits, max_speed=min(self.limits.max_speed,
                                                    self.params.reverse_speed_mps))

        def plan_from(there, leg):
            there_xy = ((there[0] - grid.origin_x) / res, (there[1] - grid.origin_y) / res)
            found = self._margin_ladder(grid, w, there, there_xy, target, goal, leg,
                                        moved).found
            if found is None:
                found = self._lattice_plan(grid, w, there, target, goal, leg, around)
            return found

        found, back_m = self._along(grid, prefix,
                                    lambda m: sg.reverse_line(*start, m, limits),
                                    BACK_OUT_M, BACK_OUT_STEP_M, plan_from)
        if found is None:
            return None
        return replace(found, detail=f"{found.detail}, after backing out {back_m:.2f} m")

    def _lattice_window(self, grid: CSpaceGrid, w: np.ndarray, cells: np.ndarray
                        ) -> tuple[CSpaceGrid, np.ndarray]:
        """The map and step weights around ``cells`` (a centre path, cell units), with
        ``LATTICE_WINDOW_M`` to spare on every side: the lattice's masks and search cost in
        proportion to the area around the way, not the whole map. The window snaps to
        blocks of ``WINDOW_BLOCK`` cells, so the replans of one map share it (and its
        masks)."""
        rows, cols = w.shape
        pad = LATTICE_WINDOW_M / grid.resolution_m
        (c0, r0), (c1, r1) = cells.min(axis=0) - pad, cells.max(axis=0) + pad
        r0, c0 = (max(0, int(v) // WINDOW_BLOCK * WINDOW_BLOCK) for v in (r0, c0))
        r1 = min(rows, -(-int(r1 + 1) // WINDOW_BLOCK) * WINDOW_BLOCK)
        c1 = min(cols, -(-int(c1 + 1) // WINDOW_BLOCK) * WINDOW_BLOCK)
        key = (r0, r1, c0, c1)
        if self._window is None or self._window[0] is not grid or self._window[1] != key:
            res = grid.resolution_m
            crop = CSpaceGrid(grid.stamp, res, grid.origin_x + c0 * res,
                              grid.origin_y + r0 * res, grid.cells[r0:r1, c0:c1], grid.source)
            self._window = (grid, key, crop, w[r0:r1, c0:c1])
        return self._window[2], self._window[3]

    def _lattice_plan(self, grid, w, start, target, goal: Goal, prefix, around: np.ndarray
                      ) -> PlanResult | None:
        """A path found on the heading lattice near the cells ``around`` (the centre path
        with its ends), pulled straight with the footprint check."""
        res = grid.resolution_m
        goal_xy = (target[0] * res + grid.origin_x, target[1] * res + grid.origin_y)
        poses = self.lattice.search(*self._lattice_window(grid, w, around), start, goal_xy)
        if poses is None:
            return None

        def fits(pose, point, from_start: bool) -> bool:
            leg = fit_segments(np.array([pose[:2], point]), pose[2], None, self.limits, 0.0)
            return not self.policy.blocked_at(grid, leg, first_only=True,
                                               from_robot=from_start)[0].any()

        points = shortcut(corners(poses), start[2], fits)
        if points is None:
            return None
        # spins, not arcs, at the corners: a tight place leaves no room for the tracking
        # error of an arc driven at speed, and a spin is where the lattice checked the sweep
        segs = sg.concatenate(prefix, self._fit(grid, w, points, start[2], goal.psi,
                                                arcs=False))
        if math.isfinite(self.first_blocked_m(grid, segs)):
            return None
        return _found(segs, "turning where the footprint fits (heading lattice)", goal,
                      math.hypot(goal_xy[0] - goal.x, goal_xy[1] - goal.y))

    def margins(self, grid: CSpaceGrid) -> tuple[float, ...]:
        """Extra clearances (m) to search with when a path's footprint check fails: none,
        enough for the footprint's sides on lines, enough to spin anywhere."""
        res = grid.resolution_m
        r = self.profile.inscribed_radius_m  # what the maps are inflated by
        footprint = self.policy.footprint  # as checked (padded for pose error)
        # + 2 cells: the obstacles recovered behind the maps may be a cell too big
        side = max(float(np.max(np.abs(footprint[:, 1]))) - r, 0.0) + 2 * res
        spin = max(self.policy.circumscribed_radius_m - r, 0.0) + 2 * res
        return (0.0, side, spin)

    def _fit(self, grid, w, points, start_psi, goal_psi, arcs: bool = True
             ) -> tuple[PathSegment, ...]:
        """Segments along ``points``; without ``arcs`` every corner is a spin in place."""
        p = self.profile
        res = grid.resolution_m

        def arc_ok(seg):
            return not self.policy.blocked_at(grid, [seg], first_only=True)[0].any()

        def arc_lim(radius):
            return arc_limits(self.limits, radius, p.max_lateral_accel_mps2,
                              p.max_wheel_speed_mps, p.track_width_m)

        segs = fit_segments(points, start_psi, goal_psi, self.limits,
                            self.params.min_turn_radius_m if arcs else 0.0, arc_ok, arc_lim,
                            max_turn_radius_m=self._max_turn_radius_m)
        if self.params.cost_weight <= 0 or self.params.slow_speed_factor >= 1.0:
            return segs
        out = []
        for seg in segs:  # slow down on segments that pass near obstacles
            if seg.seg_type == SegType.LINE and seg.length > 0:
                x0, y0, _ = sg.start_pose(seg)
                x1, y1, _ = sg.end_pose(seg)
                hi = line_cost(w, (x0 - grid.origin_x) / res, (y0 - grid.origin_y) / res,
                               (x1 - grid.origin_x) / res, (y1 - grid.origin_y) / res)
                near = (hi - 1.0) * 100.0 / self.params.cost_weight >= self.params.slow_cost
                if near:
                    f = self.params.slow_speed_factor
                    seg = PathSegment(seg.seg_type, seg.ref_x, seg.ref_y, seg.init_tan_angle,
                                      seg.length, seg.curvature, seg.max_speed * f,
                                      seg.max_spin, seg.max_accel, seg.max_decel)
            out.append(seg)
        return tuple(out)


def _found(segs: tuple[PathSegment, ...], how: str, goal: Goal, moved_m: float) -> PlanResult:
    """A full path's result: "ok", or "goal_moved" when the goal had to be moved."""
    detail = f"{len(segs)} segments, {sg.path_length_m(segs):.2f} m" + (f", {how}" if how
                                                                        else "")
    if moved_m > 1e-9:
        return PlanResult("goal_moved", segs, f"goal moved {moved_m:.3f} m to the nearest "
                          f"free pose; {detail}", goal, estimated_time_s(segs))
    return PlanResult("ok", segs, detail, goal, estimated_time_s(segs))


def _distance_to_blocked(w: np.ndarray) -> np.ndarray:
    """Cells from every cell centre to the nearest blocked one (exact Euclidean, OpenCV)."""
    free = np.ascontiguousarray((w < np.inf).view(np.uint8))
    return cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def _simplify(w: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Greedy line-of-sight reduction of a cell-centre walk (cell units)."""
    if len(points) <= 2:
        return points
    out = [points[0]]
    anchor = 0
    for i in range(1, len(points) - 1):
        if not line_cost(w, *points[anchor], *points[i + 1]) < np.inf:
            out.append(points[i])
            anchor = i
    out.append(points[-1])
    return np.array(out)


class PathPlanner(Node):
    """``cspace/*`` + ``pose_goal`` + ``crawler_des_state`` -> ``path_list``, ``planner/status``.

    Replans when the goal changes, and after a map update when the remaining path (sampled
    at half a cell, footprint-aware) is blocked; the part being executed is kept up to the
    braking distance v²/(2·decel) so the desired pose never jumps. The start is the
    crawler's desired pose; until a crawler reports, ``pose_actual``.
    """

    def __init__(self, params: PlannerParams, profile: RobotProfile,
                 map_topics: Sequence[str] = CSPACE_TOPICS,
                 goal_topic: str = "pose_goal", crawler_topic: str = "crawler_des_state",
                 pose_topic: str = "pose_actual", path_topic: str = "path_list",
                 status_topic: str = "planner/status", name: str = "planner",
                 policy: FootprintPolicy | None = None):
        super().__init__(name, params.rate_hz)
        self.params = params
        self.profile = profile
        self.core = GridPlanner(params, profile, policy)
        self.rejected: Counter = Counter()  # topic -> messages refused
        #: full maps only: the planner acts on whole maps at their rate (the speed profiler
        #: and the collision guard react to the tiles between them)
        self.cspace = CSpaceInput(self, map_topics, tiles=False, rejected=self.rejected)
        self.goal_in = self.subscribe(goal_topic, PoseGoal, 4)
        self.crawler_in = self.subscribe(crawler_topic, CrawlerState, 1)
        self.pose_in = self.subscribe(pose_topic, PoseEstimate, 1)
        self.path_out = self.advertise(path_topic, PathList, latched=True)
        self.status_out = self.advertise(status_topic, Status, latched=True)
        self.goal: PoseGoal | None = None
        self.crawler: CrawlerState | None = None
        self.pose: PoseEstimate | None = None
        self.path: tuple[PathSegment, ...] = ()
        self.path_id = 0
        self.state = "idle"
        self.plans: Counter = Counter()  # reason -> number of plans
        self.last_result: PlanResult | None = None
        self._behind_since: float | None = None
        self._failing_since: float | None = None  # since when no path could be planned
        self._blocked_since: float | None = None  # since when the path has been blocked
        self._path_since = -math.inf  # when the path was planned
        #: braking from full speed, then the body and its padding: a blockage this near is
        #: replanned for at once
        self._near_m = (profile.max_speed_mps ** 2 / (2 * profile.max_decel_mps2)
                        + profile.circumscribed_radius_m + profile.footprint_padding_m)

    # -- inputs ---------------------------------------------------------------------------
    def _take_inputs(self) -> tuple[bool, bool]:
        map_changed = self.cspace.update()
        goal_changed = False
        for goal in self.goal_in.take():
            if self.goal is None or goal.goal_id != self.goal.goal_id or (
                    goal.alternatives != self.goal.alternatives):
                goal_changed = True
            self.goal = goal
        for state in self.crawler_in.take():
            if all(math.isfinite(v) for v in (
                    state.x_des, state.y_des, state.psi_des, state.speed_des, state.lseg_des)):
                self.crawler = state
            else:
                self.rejected["crawler_des_state"] += 1
        for pose in self.pose_in.take():
            if pose.is_finite:
                self.pose = pose
            else:
                self.rejected["pose_actual"] += 1
        return map_changed, goal_changed

    def fused_map(self) -> CSpaceGrid | None:
        return self.cspace.fused()

    def _crawler_on_path(self) -> bool:
        return (self.crawler is not None and self.path_id > 0
                and self.crawler.path_id == self.path_id and bool(self.path))

    def _start_and_prefix(self, grid: CSpaceGrid | None):
        """The start pose and the kept part of the current path (up to braking distance).

        The start is the crawler's desired pose whenever there is one (on an older path
        too: the crawler has not switched yet), else the pose estimate.
        """
        if self._crawler_on_path():
            c = self.crawler
            index = min(max(c.seg_index, 0), len(self.path) - 1)
            rest = sg.remainder(self.path, index, c.lseg_des)
            start = (c.x_des, c.y_des, c.psi_des)
            braking = c.speed_des ** 2 / (2 * self.profile.max_decel_mps2)
            if braking > 1e-3 and rest and rest[0].seg_type != SegType.SPIN_IN_PLACE:
                keep = _prefix_by_distance(rest, braking)
                if grid is None or not math.isfinite(self.core.first_blocked_m(grid, keep)):
                    return start, keep
            return start, ()
        if self.crawler is not None:
            return (self.crawler.x_des, self.crawler.y_des, self.crawler.psi_des), ()
        if self.pose is not None:
            return (self.pose.x, self.pose.y, self.pose.psi), ()
        return None, ()

    # -- behaviour ------------------------------------------------------------------------
    def step(self, now: float) -> None:
        try:
            self._step(now)
        except Exception as problem:  # noqa: BLE001 - a planner bug must not kill the stack
            self.rejected["internal_error"] += 1
            self._status(now, "error", f"{type(problem).__name__}: {problem}")

    def _step(self, now: float) -> None:
        map_changed, goal_changed = self._take_inputs()
        if self.goal is None:
            return
        if goal_changed:
            self._failing_since = None
        elif self._give_up(now):
            return
        reason = None
        grid = None
        if goal_changed:
            reason = "goal"
        elif map_changed:
            grid = self.fused_map()
            if not self.path:
                reason = "map"  # retry: the new map may open a way
            else:
                start = self._remaining_start()
                rest = sg.remainder(self.path, *start) if start else self.path
                if self._blocked(now, self.core.first_blocked_m(grid, rest)):
                    reason = "blocked"
                elif self.state == "partial":
                    reason = "map"  # look for a full path; keep following meanwhile
        elif self.state == "partial" and self._crawler_on_path() and self.crawler.done:
            reason = "partial"  # the boundary walk is done: follow on from here
        if self._robot_left_behind(now) and reason is None:
            reason = "behind"
        if reason is None:
            return
        grid = grid if grid is not None else self.fused_map()
        from_robot = reason == "behind"
        if from_robot:  # the desired pose is out of the robot's reach: from the robot
            start, prefix = (self.pose.x, self.pose.y, self.pose.psi), ()
        else:
            start, prefix = self._start_and_prefix(grid)
        if start is None:
            self._status(now, "no_start", "no crawler state or pose estimate yet")
            return
        result = self.core.plan(grid, start, self.goal.alternatives, prefix)
        if result.state == "start_blocked" and self._far_from_robot(start):
            # the desired pose ahead of a robot left behind is now inside an obstacle: that
            # start will not come free by waiting, the robot's own pose may do
            start, prefix, from_robot = (self.pose.x, self.pose.y, self.pose.psi), (), True
            result = self.core.plan(grid, start, self.goal.alternatives, prefix)
        self.last_result = result
        if reason == "map" and self.path and result.state == "partial":
            return  # still no way through: the boundary following goes on undisturbed
        if reason == "partial" and result.state == "partial" and \
                sg.path_length_m(result.segments) < grid.resolution_m:
            return  # nowhere further to follow: hold until the map changes
        self.plans[reason] += 1
        if result.has_path:
            self._blocked_since = None
            self._path_since = now
            self.path = result.segments
            self.path_id += 1
            self.path_out.publish(sg.to_path_list(self.path, now, self.path_id,
                                                  self.goal.goal_id, from_robot))
        elif reason != "map" and self.path:
            # no way to the goal: stop (brake along what is being executed, then hold),
            # rather than keep driving the old path; retries follow on map updates
            x, y, psi = sg.end_pose(prefix[-1]) if prefix else start
            limits = sg.SegmentLimits.from_profile(self.profile)
            self.path_id += 1
            self.path_out.publish(sg.to_path_list((*prefix, sg.spin(x, y, psi, 0.0, limits)),
                                                  now, self.path_id, self.goal.goal_id,
                                                  from_robot))
            self.path = ()
        self._status(now, result.state, result.detail)

    def _blocked(self, now: float, blocked_m: float) -> bool:
        """Replan for a blockage ``blocked_m`` ahead on the path? At once within the
        distance the robot needs to brake from full speed and clear it with its body, or
        when the path is older than ``FRESH_PATH_S``; a fresh path blocked further ahead,
        once the blockage has stayed for ``blocked_patience_s`` (the replans that flip
        between two ways as a door's edges move a cell from map to map come fast)."""
        if not math.isfinite(blocked_m):
            self._blocked_since = None
            return False
        if self._blocked_since is None:
            self._blocked_since = now
        return (blocked_m <= self._near_m or now - self._path_since >= FRESH_PATH_S
                or now - self._blocked_since >= self.params.blocked_patience_s)

    def _give_up(self, now: float) -> bool:
        """Report ``gave_up`` once the goal (or the start) has been off the map or inside an
        obstacle for ``give_up_s`` with no path found meanwhile (a new goal starts over).
        True while given up: nothing to plan until the goal or the map changes."""
        if self.state == GAVE_UP:
            return False  # map changes are still tried; a path found clears it
        if self.state not in NO_WAY or self._failing_since is None:
            return False
        if now - self._failing_since < self.params.give_up_s:
            return False
        detail = self.last_result.detail if self.last_result is not None else self.state
        self._status(now, GAVE_UP, f"{detail} (for {self.params.give_up_s:g} s: "
                                   "gave up)")
        return True

    def _robot_left_behind(self, now: float) -> bool:
        """Has the robot been further than ``robot.max_following_error_m`` from the desired
        pose for ``behind_replan_s``? (Held by the collision guard where the path's turn does not
        fit the robot's actual pose: a new path from where it is gets it going.)"""
        c = self.crawler
        if c is None or not self.path or c.done or not self._far_from_robot((c.x_des, c.y_des)):
            self._behind_since = None
            return False
        if self._behind_since is None:
            self._behind_since = now
        if now - self._behind_since < self.params.behind_replan_s:
            return False
        self._behind_since = now  # and again after as long, if that did not help
        return True

    def _far_from_robot(self, point) -> bool:
        """Is ``point`` (x, y) further than ``robot.max_following_error_m`` from the pose
        estimate (held only when finite)? False with no estimate yet."""
        pose = self.pose
        return pose is not None and math.hypot(
            pose.x - point[0], pose.y - point[1]) > self.profile.max_following_error_m

    def _remaining_start(self):
        if not self._crawler_on_path():
            return None
        c = self.crawler
        return min(max(c.seg_index, 0), len(self.path) - 1), c.lseg_des

    def _status(self, now: float, state: str, detail: str) -> None:
        if state not in NO_WAY and state != GAVE_UP:
            self._failing_since = None
        elif self._failing_since is None:
            self._failing_since = now
        self.state = state
        counters = tuple(sorted({**{f"plans_{k}": v for k, v in self.plans.items()},
                                 **{f"rejected_{k}": v for k, v in self.rejected.items()},
                                 "paths": self.path_id}.items()))
        self.status_out.publish(Status(now, self.name, state, detail, counters))


#: a path planned this recently (s) is kept through a far blockage for
#: ``blocked_patience_s``; an older one is replanned at once, as it always was
FRESH_PATH_S = 5.0
#: planner states in which no path can be planned until the goal or the map changes
NO_WAY = frozenset({"goal_off_map", "goal_blocked", "start_off_map", "start_blocked",
                    "invalid_goal", "invalid_start"})
#: reported after ``give_up_s`` in one of ``NO_WAY``
GAVE_UP = "gave_up"


def _prefix_by_distance(segments: Sequence[PathSegment], distance_m: float):
    """The first ``distance_m`` metres of driving (spins included whole on the way)."""
    left = distance_m
    for i, seg in enumerate(segments):
        travel = sg.travel_m(seg)
        if seg.seg_type != SegType.SPIN_IN_PLACE and travel >= left:
            return sg.truncate(segments, i, left)
        left -= travel
    return tuple(segments)
