"""Localization against a map the localizer keeps itself: the scan matcher
(:mod:`perception.scan_matcher`), its likelihood field, and the map they read, for the pose
estimator online and ``optctl map --localize`` offline.

Who owns the map: the localizer. It integrates each scan at the pose the estimate gives
after the match (the prediction when the match is rejected: a bad match is gated, never
written at a jumped pose) with survey log-odds (``SURVEY_MISS``: a return outweighs ~28
free passes, so surfaces seen a few times stay while people walking through fade), and it
never forgets. The LIDAR mapper keeps mapping at ``pose_actual`` for the planner with its
live settings (clear at once, forget): what moves must leave the planner's map, not the
walls the matcher reads.

A known building (``--map``): the localizer's map is the prior map's walls
(:func:`prior_localization_mapper`) and nothing is written into it, as AMCL keeps its map:
a scan matched before the estimate has converged (a start told wrong, a corridor that
does not say where along it the robot is) must not draw a second building into the first.
(Writing only at settled poses was tried: on the Intel building it held a start told 1 m
wrong at its along-corridor error longer, RMS 0.153 m against 0.108 m.)

Lost in a known building (no match for a while: a start told wrong, a robot carried
away), :meth:`ScanLocalizer.relocalize` searches the whole prior map for the scan: every
laser pose of a lattice over the map's free space is scored (a correlative search, as the
matcher's first level, in numba; a return counts only if its beam reaches it through the
map's free space, so a scan put where the map has solid or unknown before its walls does
not explain itself), the best distinct few are refined by the matcher and scored again, and
the best is the answer only if nothing elsewhere explains the scan nearly as well
(``RELOCALIZE_AMBIGUITY``). The pose estimator then tracks the answer over the next scans
before it restarts there.

The search window grows with the prediction's uncertainty (three sigmas, at most
``MAX_WINDOW_M`` and ``MAX_WINDOW_RAD``): a start given a metre off, or a long stretch
without a match, is searched wide enough to be found again.

Poses in and out are the robot's (``base_link``); the matcher works on the laser's, so the
mount enters here, covariances and information carried through its Jacobian.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from scipy import ndimage

from optctl.core.geometry import compose_poses, relative_pose, sensor_pose, wrap_angle
from optctl.core.messages import LaserScan
from optctl.core.robot import RobotProfile
from perception.lidar_mapper import LidarMapper, LidarMapperParams
from perception.scan_matcher import (
    LEVELS,
    LikelihoodField,
    MatchResult,
    ScanMatcher,
    ScanMatcherParams,
    score_poses,
    thin_points,
)
from perception.static_map import prior_walls

#: survey maps: a return outweighs ~28 free passes, so people walking through a log fade
#: while every surface seen a few times stays (ACES: 0.953 of held-back endpoints
#: explained, against 0.863 with the live mapper's -0.4 that clears people at once)
SURVEY_MISS = -0.03
#: the widest search an uncertain prediction gets (the matcher's own window is the least)
MAX_WINDOW_M = 2.0
MAX_WINDOW_RAD = 1.0
#: global relocalization in a prior map: the lattice of laser poses scored (positions this
#: far apart and at least this far from a wall, headings this far apart: at 10 m a step
#: of 0.03 rad moves a return 0.3 m, within the likelihood's reach of the step), then the
#: best distinct ones refined by the matcher
RELOCALIZE_STEP_M = 0.2
RELOCALIZE_STEP_RAD = 0.03
RELOCALIZE_CANDIDATES = 16
RELOCALIZE_POINTS = 100  # returns scored per lattice pose, spread over the scan
RELOCALIZE_DISTINCT_M = 1.0
#: a runner-up elsewhere that explains the scan this nearly as well makes the place
#: ambiguous (a corridor of identical doors): no answer rather than a guess
RELOCALIZE_AMBIGUITY = 0.9


def survey_params(params: LidarMapperParams, **changes) -> LidarMapperParams:
    """``params`` as a survey maps (the localizer's, loop closure's, ``optctl map``'s):
    survey log-odds (see the module's notes), and every return marked where it lies (no
    ``return_depth_m``): a survey is matched against, and judged by, the returns as they
    are."""
    return dataclasses.replace(params, **{"log_odds_miss": SURVEY_MISS,
                                          "return_depth_m": 0.0, **changes})


def localization_mapper(params: LidarMapperParams, robot: RobotProfile,
                        center: tuple[float, float] = (0.0, 0.0)) -> LidarMapper:
    """The localizer's own mapper: the LIDAR mapper's grid and beam model as a survey
    maps."""
    return LidarMapper(survey_params(params), robot, center)


def prior_localization_mapper(params: LidarMapperParams, robot: RobotProfile,
                              prior, occupied_from: int = 65,
                              unknown_is_obstacle: bool = True) -> LidarMapper:
    """The localizer's map of a known building: the walls of ``prior`` (a map_server map as
    read, ``robot_io.formats.map_server.MapImage``: cells at least ``occupied_from`` percent
    occupied, and its unknown cells if ``unknown_is_obstacle``, as the static map takes
    them) where they face free space, and its free cells, in the LIDAR mapper's grid."""
    walls = prior_walls(prior.cells, occupied_from, unknown_is_obstacle)
    # only the walls' surfaces, the cells beside free space: a beam ends there, and an
    # estimate inside a solid block (a map's unknown taken as walls) must not find every
    # return "on a wall"
    free = ~walls & (prior.cells >= 0)
    surfaces = walls & ndimage.binary_dilation(free, np.ones((3, 3), bool))
    res = prior.resolution_m
    height, width = prior.cells.shape
    mapper = localization_mapper(params, robot, (prior.origin_x + width * res / 2,
                                                 prior.origin_y + height * res / 2))
    grid = mapper.grid
    # the free cells too, as free: where a relocalization may put the robot
    for cells, value in ((free, grid.model.lo), (surfaces, grid.model.hi)):
        rows, cols = np.nonzero(cells)
        if not len(rows):
            continue
        x = prior.origin_x + (cols + 0.5) * res
        y = prior.origin_y + (rows + 0.5) * res
        grid.ensure_contains(float(x.min()), float(y.min()), float(x.max()), float(y.max()))
        col, row = grid.to_cells(x, y)
        grid.apply(np.floor(row).astype(np.int64), np.floor(col).astype(np.int64),
                   np.full(len(x), value, dtype=np.float32))
    return mapper


class ScanLocalizer:
    """Scan-to-map matching of the robot's pose; the map is the localizer's (see the
    module's notes). ``prior``: the map is a prior one, never written."""

    def __init__(self, mapper: LidarMapper, params: ScanMatcherParams | None = None, *,
                 prior: bool = False):
        self.mapper = mapper
        self.prior = prior
        self.matcher = ScanMatcher(params)
        self.field = LikelihoodField(mapper.grid, self.matcher.params.max_distance_m)
        self.matches = 0
        self.rejected: dict[str, int] = {}
        self.match_s = self.field_s = self.relocalize_s = 0.0
        self._search: tuple[np.ndarray, np.ndarray] | None = None  # see _search_space

    def _mount_jacobian(self, psi: float) -> np.ndarray:
        """d(laser pose) / d(robot pose) at heading ``psi``."""
        m = self.mapper.mount
        c, s = math.cos(psi), math.sin(psi)
        return np.array([[1.0, 0.0, -s * m.x - c * m.y], [0.0, 1.0, c * m.x - s * m.y],
                         [0.0, 0.0, 1.0]])

    def match(self, scan: LaserScan, predicted: tuple[float, float, float],
              prior_covariance: np.ndarray) -> MatchResult:
        """The robot's pose from ``scan``, searched around ``predicted`` (robot pose) whose
        covariance (3x3, x y psi) is ``prior_covariance``; rejected: the prediction."""
        m = self.mapper.mount
        jacobian = self._mount_jacobian(predicted[2])
        start = time.perf_counter()
        result = self._matcher_for(prior_covariance).match(
            self.matcher.points(scan), sensor_pose(*predicted, m), self.field,
            jacobian @ prior_covariance @ jacobian.T)
        self.match_s += time.perf_counter() - start
        self.matches += 1
        if not result.accepted:
            self.rejected[result.reason] = self.rejected.get(result.reason, 0) + 1
            return dataclasses.replace(result, pose=tuple(predicted),
                                       covariance=np.asarray(prior_covariance))
        return self._robot_result(result, jacobian)

    def _robot_result(self, result: MatchResult, jacobian: np.ndarray) -> MatchResult:
        """An accepted laser-pose ``result`` as the robot's, the information through the
        mount's ``jacobian`` (d laser / d robot)."""
        m = self.mapper.mount
        robot = compose_poses(result.pose, relative_pose((m.x, m.y, m.yaw), (0.0, 0.0, 0.0)))
        back = np.linalg.inv(self._mount_jacobian(robot[2]))
        return dataclasses.replace(result, pose=robot,
                                   covariance=back @ result.covariance @ back.T,
                                   information=jacobian.T @ result.information @ jacobian)

    def relocalize(self, scan: LaserScan) -> MatchResult | None:
        """The robot's pose from ``scan`` alone, searched over the whole prior map (see the
        module's notes); None when no pose explains the scan, or two places do alike."""
        if not self.prior or not self.field.has_walls:
            return None
        points = self.matcher.points(scan)
        if len(points) < self.matcher.params.min_points:
            return None
        start = time.perf_counter()
        positions = self._search_space()[1]
        coarse = thin_points(points, RELOCALIZE_STEP_M)
        coarse = coarse[np.linspace(0, len(coarse) - 1, min(len(coarse),
                                                           RELOCALIZE_POINTS)).astype(int)]
        yaws = np.arange(0.0, 2 * math.pi, RELOCALIZE_STEP_RAD)
        scores = self._free_space_scores(coarse, positions, yaws)
        best = scores.max(axis=0)
        spread = np.diag([RELOCALIZE_STEP_M ** 2, RELOCALIZE_STEP_M ** 2,
                          RELOCALIZE_STEP_RAD ** 2])
        found: list[tuple[float, MatchResult]] = []
        for n in np.argsort(best)[::-1]:
            if len(found) == RELOCALIZE_CANDIDATES:
                break
            if any(math.dist(positions[n], r.pose[:2]) < RELOCALIZE_DISTINCT_M
                   for _, r in found):
                continue
            laser = (float(positions[n][0]), float(positions[n][1]),
                     float(yaws[np.argmax(scores[:, n])]))
            result = self.matcher.match(points, laser, self.field, spread)
            if result.accepted:  # scored again at the refined pose, the same way
                fit = self._free_space_scores(coarse, np.array([result.pose[:2]]),
                                              np.array([result.pose[2]]))[0, 0]
                found.append((float(fit), result))
        self.relocalize_s += time.perf_counter() - start
        found.sort(key=lambda f: -f[0])
        if not found or found[0][0] < self.matcher.params.min_score or (
                len(found) > 1 and found[1][0] >= RELOCALIZE_AMBIGUITY * found[0][0]):
            return None
        laser = found[0][1]
        heading = wrap_angle(laser.pose[2] - self.mapper.mount.yaw)
        return self._robot_result(laser, self._mount_jacobian(heading))

    def _free_space_scores(self, points: np.ndarray, positions: np.ndarray,
                           yaws: np.ndarray) -> np.ndarray:
        """(yaws, positions) scores of ``points`` (sensor frame) by
        :func:`~perception.scan_matcher.score_poses`, with a likelihood
        ``RELOCALIZE_STEP_M`` wide and each beam checked ``RELOCALIZE_STEP_M`` short of
        its return (in the prior map's free cells)."""
        field, grid = self.field, self.mapper.grid
        ranges = np.hypot(points[:, 0], points[:, 1])
        short = points * (np.maximum(ranges - RELOCALIZE_STEP_M, 0.0) /
                          np.maximum(ranges, 1e-9))[:, None]
        lut = np.exp(-0.5 * (np.arange(LEVELS) * field.level_m / RELOCALIZE_STEP_M) ** 2)
        scores = np.empty((len(yaws), len(positions)))
        score_poses(field.levels, self._search_space()[0], 1.0 / grid.resolution_m,
                    points[:, 0], points[:, 1], short[:, 0], short[:, 1],
                    positions[:, 0] - grid.origin_x, positions[:, 1] - grid.origin_y, yaws,
                    lut, scores)
        return scores

    def _search_space(self) -> tuple[np.ndarray, np.ndarray]:
        """The prior map's free cells (the grid's shape), and the laser positions (N, 2)
        the global search scores: a lattice over them, clear of walls (cached: a prior map
        does not change)."""
        if self._search is None:
            grid, field = self.mapper.grid, self.field
            free = grid.free()
            step = max(1, int(round(RELOCALIZE_STEP_M / grid.resolution_m)))
            lattice = np.zeros(grid.shape, dtype=bool)
            lattice[::step, ::step] = True
            rows, cols = np.nonzero(lattice & free & (field.distance >= RELOCALIZE_STEP_M))
            res = grid.resolution_m
            self._search = (free, np.column_stack([grid.origin_x + (cols + 0.5) * res,
                                                   grid.origin_y + (rows + 0.5) * res]))
        return self._search

    def _matcher_for(self, prior_covariance: np.ndarray) -> ScanMatcher:
        """The matcher whose window holds three sigmas of ``prior_covariance`` (within
        ``MAX_WINDOW_M`` / ``MAX_WINDOW_RAD``; never less than the params' own)."""
        p = self.matcher.params
        sigma_m = math.sqrt(max(float(np.linalg.eigvalsh(prior_covariance[:2, :2])[-1]), 0.0))
        sigma_rad = math.sqrt(max(float(prior_covariance[2, 2]), 0.0))
        window_m = min(max(p.window_m, 3.0 * sigma_m), MAX_WINDOW_M)
        window_rad = min(max(p.window_rad, 3.0 * sigma_rad), MAX_WINDOW_RAD)
        if window_m <= p.window_m and window_rad <= p.window_rad:
            return self.matcher
        return ScanMatcher(dataclasses.replace(p, window_m=window_m, window_rad=window_rad))

    def integrate(self, scan: LaserScan, pose: tuple[float, float, float]) -> str | None:
        """Integrate ``scan`` at the robot's ``pose``, then bring the field up to date
        where it reached; the mapper's rejection reason or None. A prior map is left as
        it is ("prior_map")."""
        if self.prior:
            return "prior_map"
        reason = self.mapper.integrate(scan, pose)
        start = time.perf_counter()
        if self.mapper.changed_box is not None:
            self.field.update(*self.mapper.changed_box)
        self.field_s += time.perf_counter() - start
        return reason

    def figures(self) -> dict:
        return {"matches": self.matches, "matches_rejected": sum(self.rejected.values()),
                "matches_rejected_by_reason": dict(sorted(self.rejected.items())),
                "matches_per_s": (self.matches / self.match_s if self.match_s > 0
                                  else float("inf")),
                "field_update_ms": 1e3 * self.field_s / max(1, self.mapper.scans)}
