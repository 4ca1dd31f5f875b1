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

from optctl.core.geometry import compose_poses, relative_pose, sensor_pose
from optctl.core.messages import LaserScan
from optctl.core.robot import RobotProfile
from perception.lidar_mapper import LidarMapper, LidarMapperParams
from perception.scan_matcher import LikelihoodField, MatchResult, ScanMatcher, ScanMatcherParams
from perception.static_map import prior_walls

#: survey maps: a return outweighs ~28 free passes, so people walking through a log fade
#: while every surface seen a few times stays (ACES: 0.953 of held-back endpoints
#: explained, against 0.863 with the live mapper's -0.4 that clears people at once)
SURVEY_MISS = -0.03
#: the widest search an uncertain prediction gets (the matcher's own window is the least)
MAX_WINDOW_M = 2.0
MAX_WINDOW_RAD = 1.0


def localization_mapper(params: LidarMapperParams, robot: RobotProfile,
                        center: tuple[float, float] = (0.0, 0.0)) -> LidarMapper:
    """The localizer's own mapper: the LIDAR mapper's grid and beam model with survey
    log-odds (see the module's notes)."""
    return LidarMapper(dataclasses.replace(params, log_odds_miss=SURVEY_MISS), robot,
                       center)


def prior_localization_mapper(params: LidarMapperParams, robot: RobotProfile,
                              prior, occupied_from: int = 65,
                              unknown_is_obstacle: bool = True) -> LidarMapper:
    """The localizer's map of a known building: the walls of ``prior`` (a map_server map as
    read, ``robot_io.formats.map_server.MapImage``: cells at least ``occupied_from`` percent
    occupied, and its unknown cells if ``unknown_is_obstacle``, as the static map takes
    them), in the LIDAR mapper's grid."""
    rows, cols = np.nonzero(prior_walls(prior.cells, occupied_from, unknown_is_obstacle))
    res = prior.resolution_m
    x = prior.origin_x + (cols + 0.5) * res
    y = prior.origin_y + (rows + 0.5) * res
    height, width = prior.cells.shape
    mapper = localization_mapper(params, robot, (prior.origin_x + width * res / 2,
                                                 prior.origin_y + height * res / 2))
    grid = mapper.grid
    if len(x):
        grid.ensure_contains(float(x.min()), float(y.min()), float(x.max()), float(y.max()))
        col, row = grid.to_cells(x, y)
        grid.apply(np.floor(row).astype(np.int64), np.floor(col).astype(np.int64),
                   np.full(len(x), grid.model.hi, dtype=np.float32))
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
        self.match_s = self.field_s = 0.0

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
        robot = compose_poses(result.pose, relative_pose((m.x, m.y, m.yaw), (0.0, 0.0, 0.0)))
        back = np.linalg.inv(self._mount_jacobian(robot[2]))
        return dataclasses.replace(result, pose=robot,
                                   covariance=back @ result.covariance @ back.T,
                                   information=jacobian.T @ result.information @ jacobian)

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
