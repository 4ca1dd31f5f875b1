"""``optctl map LOG``: build an occupancy map offline from a laser log and write a PNG.

The map is built from every scan except every 10th; over the held-back scans,
``endpoint_hit_ratio`` is the fraction of beam endpoints (returns only) that fall within
one cell (8-neighbourhood) of an occupied cell: a map that explains scans it never saw.
``scans_per_s`` is the integration rate (parsing excluded).

With ``--localize`` the log's poses are odometry only: every scan is matched against the
map built so far (:class:`~perception.scan_matcher.ScanMatcher`) around the pose predicted
by the last localized pose and the odometry increment, ``localized_prev ⊕ (odom_prev⁻¹ ⊕
odom_now)``, and integrated at the matched pose (at the prediction when the match is
rejected); the held-back scans are localized the same way but not integrated, and judged
at their localized poses. The readers give the laser's poses; as the laser is rigidly
mounted, the increment of laser poses moves a localized laser pose exactly as the robot's
increment moves the robot's, so no mount offset enters. ``--reference`` pairs the
trajectory scan by scan with another log's poses and reports the absolute trajectory error
(ATE) after the least-squares rigid alignment of the two.

``--close-loops`` localizes the same way, then solves a pose graph over the localized poses
(:mod:`perception.loop_closure`: running-map and loop constraints) and draws the map again
at the solved poses; the held-back scans follow the node before them and are judged there.

A log format is one function in ``FORMATS``: ``reader(path, args, problems)`` yields
``(LaserScan, (x, y, theta))`` with the laser's world pose, and appends one line per
problem (skipped lines, with line numbers) to ``problems``.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage

from optctl.core.errors import FormatError, UserError
from optctl.core.geometry import compose_poses, fit_rigid_2d, points_to_world, relative_pose
from optctl.core.output import emit, output_file
from optctl.core.robot import MountPose, RobotProfile
from perception.grid import GridParams
from perception.lidar_mapper import LidarMapper, LidarMapperParams
from perception.loop_closure import LoopCloser, LoopClosureParams
from perception.scan_localizer import SURVEY_MISS, ScanLocalizer, survey_params
from perception.scan_matcher import ScanMatcherParams
from robot_io.drivers import laser_log_format
from robot_io.formats import urg
from robot_io.formats.carmen import CarmenLog
from robot_io.formats.map_server import write_map_yaml

HOLD_OUT_EVERY = 10
#: the largest range of a log is its "no return" code when at least this share of beams
#: reads it (SICK logs: 81.83 or 81.91 m; ACES: 50 m)
NO_RETURN_SHARE = 0.001
#: a written map's unknown patches up to this many cells (3 x 3) with free cells all
#: round are free (see ``fill_free_holes``)
HOLE_MAX_CELLS = 9


def carmen_scans(path: str, args, problems: list[str]) -> Iterator:
    """CARMEN ``FLASER``/``ROBOTLASER1``/``LASER_READING`` scans with their logged poses."""
    log = CarmenLog(path, kinds=("FLASER", "ROBOTLASER1", "LASER_READING"))
    records = list(log.scans())
    if log.report():
        problems.append(log.report())
    if not records:
        raise FormatError("no laser scans (FLASER, ROBOTLASER1, LASER_READING) found", path)
    range_max = args.max_range
    if range_max is None:
        ranges = np.concatenate([r.ranges for r in records])
        top = float(ranges.max())
        share = np.count_nonzero(ranges >= top - 1e-3) / len(ranges)
        range_max = top - 0.01 if share >= NO_RETURN_SHARE else top
    for index, record in enumerate(records):
        yield record.to_message(stamp=float(index), range_max=range_max), (
            record.x, record.y, record.theta)


def urg04lx_scans(path: str, args, problems: list[str]) -> Iterator:
    """BreezySLAM's Hokuyo URG-04LX logs, posed by the wheel encoders alone (raw odometry)."""
    log = urg.read_urg(path)
    if log.skipped_lines:
        problems.append(f"{Path(path).name}: skipped {len(log.skipped_lines)} malformed "
                        f"line(s) (first: line {log.skipped_lines[0]})")
    for scan, pose in urg.scans_with_poses(log):
        if args.max_range is not None:
            scan = dataclasses.replace(scan, range_max=args.max_range)
        yield scan, pose


FORMATS: dict[str, Callable] = {"carmen": carmen_scans, "urg04lx": urg04lx_scans}


def add_arguments(parser) -> None:
    parser.add_argument("log", help="laser log (CARMEN text, plain or .gz; URG-04LX .dat)")
    parser.add_argument("--format", choices=("auto", *FORMATS), default="auto",
                        help="log format (default: from the extension, .dat = urg04lx, "
                             ".log/.gz/.gfs/.clf/.carmen = carmen)")
    parser.add_argument("--out", help="PNG picture, or a ROS map_server map: FILE.yaml and "
                        "FILE.pgm beside it (default: LOG's name + .map.png here)")
    parser.add_argument("--resolution", type=float, default=0.05, help="metres per cell")
    parser.add_argument("--max-range", type=float, default=None,
                        help="ranges above this are no return (default: detect the log's "
                             "no-return code)")
    parser.add_argument("--log-odds-miss", type=float, default=SURVEY_MISS,
                        help="free-space update per beam (default %(default)s: a survey "
                             "map keeps what was seen; the live mapper's default is "
                             "lidar_mapper.log_odds_miss)")
    parser.add_argument("--localize", action="store_true",
                        help="the log's poses are odometry: correct each by matching its "
                             "scan against the map built so far")
    parser.add_argument("--close-loops", action="store_true",
                        help="--localize with loop closure: a pose graph over the scans, "
                             "loops found by matching older parts of the map")
    parser.add_argument("--reference", metavar="LOG2",
                        help="compare the trajectory with LOG2's poses, scan by scan (same "
                             "scans in the same order, e.g. a SLAM-corrected log): ate_rms_m")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")


class Localizer(ScanLocalizer):
    """Scan-to-map localization along a log's odometry (see the module's notes); the
    mapper is the localizer's map and is fed the poses this returns."""

    def __init__(self, mapper: LidarMapper, params: ScanMatcherParams):
        super().__init__(mapper, params)
        self.last: tuple | None = None  # (odometry pose, localized pose) of the last scan

    def locate(self, scan, odometry_pose) -> tuple[float, float, float]:
        """The scan's localized pose (the prediction when the match is rejected)."""
        increment = (0.0, 0.0, 0.0) if self.last is None else \
            relative_pose(self.last[0], odometry_pose)
        predicted = odometry_pose if self.last is None else compose_poses(self.last[1],
                                                                          increment)
        pose = self.match(scan, predicted, self.matcher.prior_covariance(increment)).pose
        self.last = (odometry_pose, pose)
        return pose


def survey_mapper(scans: list, resolution_m: float,
                  log_odds_miss: float = SURVEY_MISS) -> LidarMapper:
    """The offline mapper, its grid sized to the log's poses."""
    poses = np.array([pose for _, pose in scans])
    lo, hi = poses[:, :2].min(axis=0), poses[:, :2].max(axis=0)
    # sized to the trajectory plus 10 m: the grid rarely has to grow while timed; every
    # return of the log is used (and judged), however far
    params = survey_params(LidarMapperParams(), log_odds_miss=log_odds_miss,
                           grid=GridParams(resolution_m=resolution_m,
                                           initial_size_m=float((hi - lo).max()) + 20.0),
                           max_range_m=max(float(s.range_max) for s, _ in scans))
    robot = dataclasses.replace(RobotProfile(), lidar_mount=MountPose())
    return LidarMapper(params, robot, center=tuple((lo + hi) / 2))


def held_back(index: int) -> bool:
    return index % HOLD_OUT_EVERY == HOLD_OUT_EVERY - 1


@dataclasses.dataclass
class BuiltMap:
    """A map from a log (:func:`build_map`)."""

    mapper: LidarMapper
    held: list  # the held-back scans with their (localized) poses
    integrated: int  # scans integrated
    integrate_s: float  # integration time, matching excluded
    localizer: Localizer | None
    trajectory: list  # every scan's pose
    closer: LoopCloser | None


def build_map(scans: list, resolution_m: float, log_odds_miss: float = SURVEY_MISS,
              localizer_params: ScanMatcherParams | None = None,
              loop_closure: LoopClosureParams | None = None) -> BuiltMap:
    """Map from every scan but every 10th, at the logged poses, or localized with
    ``localizer_params``; with ``loop_closure`` too (which needs ``localizer_params``) the
    localized poses go through the pose graph and the map is drawn again at its poses."""
    mapper = survey_mapper(scans, resolution_m, log_odds_miss)
    localizer = Localizer(mapper, localizer_params) if localizer_params else None
    held, used, trajectory, elapsed = draw(mapper, scans, localizer)
    if localizer:
        elapsed -= localizer.match_s + localizer.field_s
    closer = None
    if loop_closure is not None:
        closer = LoopCloser(mapper.params, localizer_params, loop_closure)
        trajectory = closer.close([scan for scan, _ in scans], np.array(trajectory),
                                  np.array([pose for _, pose in scans]),
                                  ~np.array([held_back(i) for i in range(len(scans))]))
        mapper = survey_mapper(scans, resolution_m, log_odds_miss)
        held, used, _, elapsed = draw(mapper, [(scan, tuple(pose)) for (scan, _), pose in
                                               zip(scans, trajectory, strict=True)], None)
    return BuiltMap(mapper, held, used, elapsed, localizer,
                    [tuple(pose) for pose in trajectory], closer)


def draw(mapper: LidarMapper, scans: list, localizer: Localizer | None):
    """Integrate every scan but the held-back ones, at its pose (localized first with a
    ``localizer``); the held-back scans with their poses, the scans integrated, every
    scan's pose, and the seconds it took."""
    held, used, trajectory = [], 0, []
    start = time.perf_counter()
    for index, (scan, logged_pose) in enumerate(scans):
        pose = localizer.locate(scan, logged_pose) if localizer else logged_pose
        trajectory.append(pose)
        if held_back(index):
            held.append((scan, pose))
        elif (localizer or mapper).integrate(scan, pose) is None:
            used += 1
    return held, used, trajectory, time.perf_counter() - start


def trajectory_error(poses: np.ndarray, reference: np.ndarray) -> dict:
    """ATE: position errors of ``poses`` (N, 3) against ``reference`` (N, 3) after the
    least-squares rigid alignment of the first onto the second."""
    aligned = points_to_world(poses[:, :2], fit_rigid_2d(poses[:, :2], reference[:, :2]))
    error = np.hypot(*(aligned - reference[:, :2]).T)
    return {"ate_rms_m": float(np.sqrt(np.mean(error ** 2))), "ate_max_m": float(error.max())}


def read_poses(path: str, args, problems: list[str]) -> np.ndarray:
    """The poses (N, 3) of a log's scans, in order, its format told by its extension."""
    reader = FORMATS[laser_log_format(path, "auto", setting="--reference")]
    return np.array([pose for _, pose in reader(path, args, problems)])


def endpoint_hit_ratio(mapper, scans: list) -> tuple[float, int]:
    """Share of the returns' endpoints within one cell of an occupied cell, and their count."""
    grid = mapper.grid
    near = ndimage.binary_dilation(grid.occupied(), np.ones((3, 3), dtype=bool))
    h, w = near.shape
    hits = total = 0
    for scan, (x, y, theta) in scans:
        r = scan.ranges.astype(np.float64)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(r) & (r >= scan.range_min) & (r <= scan.range_max) & (
                r <= mapper.params.max_range_m)
        a = theta + scan.angles()[ok]
        col, row = grid.to_cells(x + r[ok] * np.cos(a), y + r[ok] * np.sin(a))
        col, row = np.floor(col).astype(np.int64), np.floor(row).astype(np.int64)
        inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        hits += int(np.count_nonzero(near[row[inside], col[inside]]))
        total += int(ok.sum())
    return (hits / total if total else float("nan")), total


def fill_free_holes(cells: np.ndarray, max_cells: int = HOLE_MAX_CELLS) -> np.ndarray:
    """``cells`` with every unknown patch of at most ``max_cells`` cells (4-connected) that
    only free cells surround (no occupied one beside it) made free: the specks no beam
    happened to cross, or that people walking through left undecided, in the middle of a
    floor the beams crossed all round. Kept unknown, a map_server user's robot (and a
    simulator that takes unknown as solid) would find pillars there."""
    unknown = cells < 0
    labels, count = ndimage.label(unknown)
    if not count:
        return cells
    index = np.arange(1, count + 1)
    sizes = ndimage.sum(unknown, labels, index)
    beside_wall = ndimage.maximum(ndimage.binary_dilation(cells == 100, np.ones((3, 3), bool)),
                                  labels, index)
    hole = np.concatenate([[False], (sizes <= max_cells) & (beside_wall == 0)])
    return np.where(hole[labels], np.int8(0), cells)


def seen_cells(mapper, margin: int = 10) -> tuple[np.ndarray, float, float]:
    """The map as int8 cells (100 occupied, 0 free, -1 unknown; row 0 the bottom) cropped
    to what was seen, ``margin`` cells wider (all of it if nothing was), and the crop's
    origin (x, y) in metres; small unknown holes in the free space are free
    (:func:`fill_free_holes`)."""
    grid = mapper.grid
    cells = np.full(grid.shape, -1, dtype=np.int8)
    cells[grid.free()] = 0
    cells[grid.occupied()] = 100
    cells = fill_free_holes(cells)
    seen = np.nonzero(cells >= 0)
    r0 = c0 = 0
    if len(seen[0]):
        r0, c0 = max(0, seen[0].min() - margin), max(0, seen[1].min() - margin)
        cells = cells[r0:seen[0].max() + 1 + margin, c0:seen[1].max() + 1 + margin]
    res = grid.resolution_m
    return cells, grid.origin_x + c0 * res, grid.origin_y + r0 * res


def write_png(mapper, path: str) -> tuple[int, int]:
    """The occupancy picture as the reference maps draw it (occupied black, free white,
    unknown grey) cropped to what was seen, +y up; returns its size."""
    cells, _, _ = seen_cells(mapper)
    image = np.full(cells.shape, 128, dtype=np.uint8)
    image[cells == 0] = 255
    image[cells == 100] = 0
    if not cv2.imwrite(path, image[::-1]):
        raise UserError(f"cannot write {path}")
    return image.shape[1], image.shape[0]


def write_map_server(mapper, path: str) -> tuple[int, int]:
    """The map as map_server loads it (occupied, free, unknown), cropped to what was seen;
    returns the image's size."""
    cells, origin_x, origin_y = seen_cells(mapper)
    write_map_yaml(path, cells, mapper.grid.resolution_m, origin_x, origin_y)
    return cells.shape[1], cells.shape[0]


def main(args) -> int:
    if not args.resolution > 0:
        raise UserError(f"--resolution must be > 0, got {args.resolution}")
    out = str(output_file(args.out, "--out", (".png", ".yaml"))) if args.out else \
        f"{Path(args.log).name.split('.')[0]}.map.png"
    map_server = out.lower().endswith(".yaml")
    log_format = laser_log_format(args.log, getattr(args, "format", None) or "auto",
                                  setting="--format")
    reader = FORMATS[log_format]
    problems: list[str] = []
    start = time.perf_counter()
    scans = list(reader(args.log, args, problems))
    parse_s = time.perf_counter() - start
    if not args.log_odds_miss <= 0:
        raise UserError(f"--log-odds-miss must be <= 0, got {args.log_odds_miss}")
    reference = None
    if getattr(args, "reference", None):
        reference = read_poses(args.reference, args, problems)
        if len(reference) != len(scans):
            raise UserError(f"--reference: {Path(args.reference).name} has {len(reference)} "
                            f"scans, {Path(args.log).name} {len(scans)}: the trajectories "
                            "are paired scan by scan, so they must hold the same scans")
    close_loops = getattr(args, "close_loops", False)
    built = build_map(
        scans, args.resolution, args.log_odds_miss,
        ScanMatcherParams() if close_loops or getattr(args, "localize", False) else None,
        LoopClosureParams() if close_loops else None)
    mapper = built.mapper
    ratio, endpoints = endpoint_hit_ratio(mapper, built.held)
    extra = {**(built.localizer.figures() if built.localizer else {}),
             **(built.closer.figures() if built.closer else {})}
    if reference is not None:
        extra.update(reference=args.reference,
                     **trajectory_error(np.array(built.trajectory), reference))
    start = time.perf_counter()
    mapper.cspace.full_refresh()
    inflate_ms = (time.perf_counter() - start) * 1e3
    width, height = (write_map_server if map_server else write_png)(mapper, out)
    for problem in problems:
        print(f"warning: {problem}")
    figures = {
        "log": args.log,
        "scans": len(scans),
        "scans_integrated": built.integrated,
        "scans_held_back": len(built.held),
        "endpoints_checked": endpoints,
        "endpoint_hit_ratio": ratio,
        "scans_per_s": built.integrated / built.integrate_s if built.integrate_s > 0
        else float("inf"),
        "parse_s": parse_s,
        "inflate_ms": inflate_ms,
        "range_max_m": scans[0][0].range_max,
        "resolution_m": args.resolution,
        "log_odds_miss": args.log_odds_miss,
        "grid_cells": list(mapper.grid.shape),
        "bad_beams": mapper.bad_beams,
        "problems": problems,
        **extra,
        **({"map_yaml": out, "map_image": str(Path(out).with_suffix(".pgm")),
            "map_size": [width, height]} if map_server
           else {"png": out, "png_size": [width, height]}),
    }
    emit(figures, args.json)
    return 0
