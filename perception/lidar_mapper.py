"""The LIDAR mapper: ``scan`` + ``pose_actual`` -> ``cspace/lidar`` (and ``/updates``).

``LidarMapper`` is the algorithm without the bus: a log-odds grid in world coordinates
(free along each beam, occupied at the return, clamped), grown when a scan reaches past
its edge, and its incremental C-space. Beams are sorted into three kinds:

- a return in [range_min, min(range_max, max_range_m)]: free along the beam, hit at the end;
- no return (+inf or beyond range_max, or a return beyond ``max_range_m``): free up to
  ``no_return_clear_m``, nothing marked;
- unusable (NaN, negative, -inf, below range_min): skipped and counted in ``bad_beams``.

A scan with an impossible geometry (no beams, a non-finite or zero increment, a span over
a full turn, or a beam count other than ``expected_beams`` when that is set) or a NaN pose
is rejected whole, so bad input never reaches the grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from optctl.core.config import param
from optctl.core.geometry import sensor_pose
from optctl.core.messages import LaserScan
from optctl.core.robot import RobotProfile
from perception.grid import GridParams, LogOddsModel
from perception.mapper_base import GridMapperNode, build_grid
from perception.static_map import WallMask

#: neighbouring returns further apart than this, or a return further off their chord, do
#: not tell the surface it lies on (see ``into_surfaces``)
SURFACE_CHORD_M = 1.0
SURFACE_BEND_M = 0.03
#: a beam this close to a surface's normal meets it face-on (see ``into_surfaces``)
FACE_ON_RAD = math.radians(30.0)


@dataclass(frozen=True)
class LidarMapperParams:
    grid: GridParams = param(default_factory=GridParams)
    log_odds_hit: float = param(0.85, lo=0.0, hi=10.0)
    log_odds_miss: float = param(-0.4, lo=-10.0, hi=0.0)
    log_odds_min: float = param(-2.0, lo=-50.0, hi=0.0)
    log_odds_max: float = param(3.5, lo=0.0, hi=50.0)
    no_return_clear_m: float = param(8.0, lo=0.0, hi=1000.0)
    decay_per_s: float = param(0.05, lo=0.0, hi=100.0, doc="forgetting toward unknown")
    max_range_m: float = param(20.0, lo=0.1, hi=1000.0,
                               doc="returns further away clear only, like no-return: a "
                                   "heading error of 1 degree puts a return 20 m out 0.35 m "
                                   "off (about the padding), one 40 m out across a corridor")
    expected_beams: int = param(0, lo=0, hi=100000, doc="0: any beam count")
    hit_margin_m: float = param(0.1, lo=0.0, hi=10.0,
                                doc="a return's ray clears nothing this close to its end "
                                    "(keeps walls seen at grazing angles); with "
                                    "return_depth_m, a ray that meets its surface face-on "
                                    "keeps none")
    return_depth_m: float = param(0.02, lo=0.0, hi=0.5,
                                  doc="a return marks the cell this much into the surface "
                                      "it lies on (along the surface's normal, from the "
                                      "neighbouring returns): a return marks the cell its "
                                      "point lies in, which draws every face half a cell "
                                      "in front of the surface on average, a whole one "
                                      "where range noise spreads returns over a cell edge "
                                      "(doors narrow by two cells), and a ray that meets "
                                      "the surface within 30 degrees of face-on clears "
                                      "the cell in front again (no hit margin); a return "
                                      "at an object's silhouette stays where it is; 0: "
                                      "every return where it lies")
    prior_snap_m: float = param(0.05, lo=0.0, hi=1.0,
                                doc="with a prior map: a return this close to one of its "
                                    "walls is that wall, marked in it (range noise and the "
                                    "pose's error put returns a cell before a wall: marked "
                                    "there, the wall thickens, doors narrow)")


def lidar_model(params: LidarMapperParams) -> LogOddsModel:
    g = params.grid
    return LogOddsModel(params.log_odds_hit, params.log_odds_miss, params.log_odds_min,
                        params.log_odds_max, g.occupied_above, g.free_below,
                        int(round(params.hit_margin_m / g.resolution_m)))


def check_geometry(scan: LaserScan, expected_beams: int = 0) -> str | None:
    """Why the scan's beams cannot be placed, or None."""
    n = len(scan.ranges)
    if n == 0:
        return "no_beams"
    if expected_beams and n != expected_beams:
        return "beam_count"
    inc, a0 = scan.angle_increment, scan.angle_min
    if not (math.isfinite(inc) and math.isfinite(a0) and inc != 0.0):
        return "bad_geometry"
    if abs(inc) * (n - 1) > 2 * math.pi + 1e-6:
        return "beam_count"  # more beams than the angles can hold
    if not (math.isfinite(scan.range_max) and scan.range_max > 0 and scan.range_min >= 0):
        return "bad_geometry"
    return None


def into_surfaces(ex: np.ndarray, ey: np.ndarray, sx: float, sy: float, hit: np.ndarray,
                  depth_m: float, margin_cells: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Returns pushed ``depth_m`` into the surface they lie on, along its normal, and each
    ray's hit margin (cells): 0 where the surface faces the beam within ``FACE_ON_RAD``,
    ``margin_cells`` elsewhere.

    The surface is the chord between the neighbouring returns (beams in scan order), where
    both return within ``SURFACE_CHORD_M`` of each other and the return lies on their chord
    within ``SURFACE_BEND_M``. At a silhouette or a depth step there is none: the return
    stays where it is (a grazing beam must not grow an object sideways) and keeps the
    margin. A beam that meets its surface face-on runs through none of the surface's cells
    before its end, so it may clear the cell in front: a stray return that marked it (range
    noise over a cell edge) is cleared again, instead of narrowing a door for good.
    """
    x, y = ex.copy(), ey.copy()
    margins = np.full(len(ex), margin_cells, dtype=np.int64)
    if len(ex) < 3:
        return x, y, margins
    tx, ty = ex[2:] - ex[:-2], ey[2:] - ey[:-2]
    chord = np.hypot(tx, ty)
    with np.errstate(invalid="ignore", divide="ignore"):
        nx, ny = -ty / chord, tx / chord
        bend = (ex[1:-1] - ex[:-2]) * nx + (ey[1:-1] - ey[:-2]) * ny
        on = (hit[:-2] & hit[1:-1] & hit[2:] & (chord <= SURFACE_CHORD_M)
              & (chord > 0) & (np.abs(bend) <= SURFACE_BEND_M))
        bx, by = ex[1:-1] - sx, ey[1:-1] - sy
        facing = (bx * nx + by * ny) / np.hypot(bx, by)  # cos of the beam to the normal
    push = np.where(on, depth_m * np.sign(facing), 0.0)  # away from the sensor
    x[1:-1] += np.where(on, push * nx, 0.0)
    y[1:-1] += np.where(on, push * ny, 0.0)
    margins[1:-1][on & (np.abs(facing) >= math.cos(FACE_ON_RAD))] = 0
    return x, y, margins


class LidarMapper:
    """Log-odds grid + C-space built from laser scans with known sensor poses."""

    def __init__(self, params: LidarMapperParams, robot: RobotProfile,
                 center: tuple[float, float] = (0.0, 0.0), prior: WallMask | None = None):
        self.params = params
        self.prior = prior
        self.mount = robot.lidar_mount
        self.grid, self.cspace = build_grid(params.grid, lidar_model(params), robot, center)
        self.bad_beams = 0
        self.scans = 0
        #: world box (x_min, y_min, x_max, y_max) the last integrated scan could change, for
        #: whatever derives from the grid (the scan matcher's likelihood field)
        self.changed_box: tuple[float, float, float, float] | None = None

    def integrate(self, scan: LaserScan, pose: tuple[float, float, float]) -> str | None:
        """Add one scan taken with the robot at ``pose``; returns a rejection reason or None.
        (A log that gives the laser's own pose goes with a zero ``lidar_mount``.)"""
        self.changed_box = None
        reason = check_geometry(scan, self.params.expected_beams)
        if reason:
            return reason
        if not all(math.isfinite(v) for v in pose):
            return "bad_pose"
        sx, sy, syaw = sensor_pose(*pose, self.mount)
        p = self.params
        r = scan.ranges.astype(np.float64)
        with np.errstate(invalid="ignore"):
            bad = np.isnan(r) | (r < max(scan.range_min, 0.0))
            no_return = ~bad & ((r > scan.range_max) | (r > p.max_range_m))
        hit = ~(bad | no_return)
        self.bad_beams += int(np.count_nonzero(bad))
        use = ~bad
        if not use.any():
            self.scans += 1
            return None
        length = np.where(no_return, min(p.no_return_clear_m, p.max_range_m), r)[use]
        angles = syaw + scan.angle_min + scan.angle_increment * np.nonzero(use)[0]
        ex = sx + length * np.cos(angles)
        ey = sy + length * np.sin(angles)
        returns = hit[use]
        margins = None
        if p.return_depth_m > 0:
            ex, ey, margins = into_surfaces(ex, ey, sx, sy, returns, p.return_depth_m,
                                            self.grid.model.hit_margin_cells)
        if self.prior is not None:
            ex[returns], ey[returns] = self.prior.snap(ex[returns], ey[returns],
                                                       p.prior_snap_m)
        self.changed_box = (min(ex.min(), sx), min(ey.min(), sy), max(ex.max(), sx),
                            max(ey.max(), sy))
        self.grid.ensure_contains(*self.changed_box, p.grid.growth_margin_m)
        self.grid.integrate(sx, sy, ex, ey, returns, margins)
        self.scans += 1
        return None


class LidarMapperNode(GridMapperNode):
    """Seed node "LIDAR mapper": integrates every scan, publishes the C-space."""

    reading_type = LaserScan

    def __init__(self, params: LidarMapperParams, robot: RobotProfile, *,
                 scan_topic: str = "scan", pose_topic: str = "pose_actual",
                 map_topic: str = "cspace/lidar", name: str = "lidar_mapper",
                 prior: WallMask | None = None):
        super().__init__(name, params.grid, params.decay_per_s, scan_topic, 20, pose_topic,
                         map_topic)
        self.mapper = LidarMapper(params, robot, prior=prior)
        self.grid = self.mapper.grid
        self.cspace = self.mapper.cspace

    def integrate(self, scan: LaserScan, pose) -> str | None:
        return self.mapper.integrate(scan, pose)

    @property
    def bad_beams(self) -> int:
        return self.mapper.bad_beams
