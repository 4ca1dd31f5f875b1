"""Scan-to-map matching: rate and accuracy of the scan matcher against point-to-point ICP.

Two sets of scans, each matched against a map built from other scans, from a prediction
off by a known random offset (uniform within ±0.25 m per axis and ±0.15 rad, about what
raw odometry does in one step between scans on the CSAIL log):

- simulated: the mapping benchmark's 60 x 60 m world (``bench_mapping.bench_world``), 181
  beams over 180° and 1081 over 270°, 30 m range; the map from the even scans, the odd
  ones matched; the truth is exact;
- real: the GMapping-corrected Intel Research Lab log (180 beams), the map from every scan
  but every 10th, the held-back ones matched; the truth is GMapping's pose.

The peer, in the same run on the same scans, maps and offsets: point-to-point ICP on a
scipy ``cKDTree`` of the map's occupied cell centres (correspondences within 0.5 m, the
closed-form rigid fit of ``optctl.core.geometry``, up to 30 iterations). Errors are the
median and the 95th percentile of the position error, and the share of matches within
5 cm and 1° of the truth. The correlative search is numba; ``numba_gain`` is its speed over
the same search in vectorised numpy on the same inputs. Run it 2-3 times on a loaded
machine and take the best.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy.spatial import cKDTree

from benchmarks.bench_mapping import bench_world, make_scans, mapper
from benchmarks.data import DATA
from optctl.app.commands import map_cmd
from optctl.core.geometry import compose_poses, fit_rigid_2d, points_to_world, wrap_angle
from optctl.core.output import emit
from perception.scan_matcher import (
    LEVELS,
    LikelihoodField,
    ScanMatcher,
    correlate,
    thin_points,
)

OFFSET_M = 0.25
OFFSET_RAD = 0.15
ICP_MAX_ITERATIONS = 30
ICP_MATCH_DISTANCE_M = 0.5
INTEL_LOG = DATA / "carmen" / "intel-corrected.log.gz"


def icp(tree: cKDTree, cells: np.ndarray, points: np.ndarray, pose):
    """Point-to-point ICP of ``points`` (sensor frame) onto the map cells, from ``pose``."""
    for _ in range(ICP_MAX_ITERATIONS):
        world = points_to_world(points, pose)
        distance, nearest = tree.query(world, distance_upper_bound=ICP_MATCH_DISTANCE_M)
        close = np.isfinite(distance)
        if close.sum() < 3:
            break
        step = fit_rigid_2d(world[close], cells[nearest[close]])
        pose = compose_poses(step, pose)
        if math.hypot(step[0], step[1]) < 1e-4 and abs(step[2]) < 1e-5:
            break
    return pose


def offsets(count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-OFFSET_M, OFFSET_M, (count, 2)),
                            rng.uniform(-OFFSET_RAD, OFFSET_RAD, count)])


def errors(found: list, truth: list) -> dict:
    found, truth = np.array(found), np.array(truth)
    position = np.hypot(*(found[:, :2] - truth[:, :2]).T)
    yaw = np.abs(wrap_angle(found[:, 2] - truth[:, 2]))
    return {"median_error_m": float(np.median(position)),
            "p95_error_m": float(np.percentile(position, 95)),
            "median_error_rad": float(np.median(yaw)),
            "within_5cm_1deg": float(np.mean((position < 0.05) & (yaw < math.radians(1))))}


def compare(grid_mapper, tests: list, seed: int) -> dict:
    """Ours and ICP on ``tests`` [(scan, true pose)] against the mapper's map."""
    matcher = ScanMatcher()
    field = LikelihoodField(grid_mapper.grid, matcher.params.max_distance_m)
    prior = np.diag([OFFSET_M, OFFSET_M, OFFSET_RAD]) ** 2
    g = grid_mapper.grid
    rows, cols = np.nonzero(g.occupied())
    cells = np.column_stack([g.origin_x + (cols + 0.5) * g.resolution_m,
                             g.origin_y + (rows + 0.5) * g.resolution_m])
    start = time.perf_counter()
    tree = cKDTree(cells)
    tree_ms = (time.perf_counter() - start) * 1e3
    predictions = [compose_poses(true, tuple(off)) for (_, true), off in
                   zip(tests, offsets(len(tests), seed), strict=True)]
    truth = [true for _, true in tests]
    figures = {}
    for name, locate in (
            ("ours", lambda scan, guess: matcher.match(matcher.points(scan), guess, field,
                                                        prior).pose),
            ("icp", lambda scan, guess: icp(tree, cells, matcher.points(scan), guess))):
        locate(*tests[0][:1], predictions[0])  # numba: load the compiled kernel first
        start = time.perf_counter()
        found = [locate(scan, guess) for (scan, _), guess in zip(tests, predictions,
                                                                 strict=True)]
        rate = len(tests) / (time.perf_counter() - start)
        figures[name] = {"matches_per_s": rate, **errors(found, truth)}
    figures["icp"]["tree_build_ms"] = tree_ms
    figures["matches"] = len(tests)
    return figures, field


def correlate_numpy(levels, inv_res, px, py, x0, y0, yaws, offsets_cells, lut, out):
    """The correlative search in vectorised numpy: ``perception.scan_matcher.correlate``'s
    peer (same inputs, same scores)."""
    h, w = levels.shape
    for k, yaw in enumerate(yaws):
        c, s = math.cos(yaw), math.sin(yaw)
        col = np.floor((x0 + c * px - s * py) * inv_res).astype(np.int64)
        row = np.floor((y0 + s * px + c * py) * inv_res).astype(np.int64)
        rr = row[None, None, :] + offsets_cells[:, None, None]
        cc = col[None, None, :] + offsets_cells[None, :, None]
        inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        values = lut[levels[np.where(inside, rr, 0), np.where(inside, cc, 0)]]
        out[k] = np.where(inside, values, 0.0).sum(axis=2) / max(len(px), 1)


def numba_gain(field: LikelihoodField, scan, pose) -> tuple[float, float]:
    """Time (ms) of one coarse correlative search, numba and numpy, on the same inputs."""
    p = ScanMatcher().params
    points = thin_points(ScanMatcher().points(scan), p.coarse_sigma_m)  # as match() does
    g = field.grid
    step = int(round(p.coarse_step_m / g.resolution_m))
    k = int(round(p.window_m / g.resolution_m / step))
    offs = np.arange(-k, k + 1, dtype=np.int64) * step
    turns = round(p.window_rad / p.coarse_step_rad)
    yaws = pose[2] + p.coarse_step_rad * np.arange(-turns, turns + 1)
    lut = np.exp(-0.5 * (np.arange(LEVELS) * field.level_m / p.coarse_sigma_m) ** 2)
    args = (field.levels, 1.0 / g.resolution_m, points[:, 0].copy(), points[:, 1].copy(),
            pose[0] - g.origin_x, pose[1] - g.origin_y, yaws, offs, lut)
    times = []
    outputs = []
    for kernel, repeat in ((correlate, 20), (correlate_numpy, 3)):
        out = np.empty((len(yaws), len(offs), len(offs)))
        kernel(*args, out)
        start = time.perf_counter()
        for _ in range(repeat):
            kernel(*args, out)
        times.append((time.perf_counter() - start) / repeat * 1e3)
        outputs.append(out)
    np.testing.assert_allclose(outputs[0], outputs[1], atol=1e-9)
    return times[0], times[1]


def simulated(beams: int, fov: float, count: int, seed: int):
    world = bench_world()
    scans = make_scans(world, beams, fov, count, seed=seed)
    m = mapper()
    for scan, pose in scans[::2]:
        m.integrate(scan, pose)
    return compare(m, scans[1::2], seed)


def intel(count: int | None):
    scans = list(map_cmd.carmen_scans(str(INTEL_LOG), argparse.Namespace(max_range=None), []))
    survey = map_cmd.build_map(scans, 0.05)
    return compare(survey.mapper, survey.held[:count], seed=3)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--scans", type=int, default=400, help="simulated scans per set")
    args = parser.parse_args(argv)
    sets = {"sim_181": simulated(181, math.pi, args.scans, seed=1),
            "sim_1081": simulated(1081, 1.5 * math.pi, args.scans // 2, seed=2)}
    if INTEL_LOG.is_file():
        sets["intel_180"] = intel(None)
    figures = {name: result for name, (result, _) in sets.items()}
    field = sets["sim_1081"][1]
    scan, pose = make_scans(bench_world(), 1081, 1.5 * math.pi, 3, seed=5)[1]
    fast_ms, numpy_ms = numba_gain(field, scan, pose)
    figures["correlate_1081_ms"] = fast_ms
    figures["correlate_1081_numpy_ms"] = numpy_ms
    figures["numba_gain"] = numpy_ms / fast_ms
    rows = []
    for name, result in figures.items():
        if not isinstance(result, dict):
            continue
        for peer in ("ours", "icp"):
            r = result[peer]
            rows.append(f"{name:<10} {peer:<5} {r['matches_per_s']:8.0f} /s   median "
                        f"{100 * r['median_error_m']:5.1f} cm  p95 {100 * r['p95_error_m']:6.1f}"
                        f" cm  {math.degrees(r['median_error_rad']):5.2f}°  within 5 cm & 1° "
                        f"{100 * r['within_5cm_1deg']:5.1f} %")
    rows.append(f"coarse correlative search, 1081 beams: numba {fast_ms:.2f} ms, numpy "
                f"{numpy_ms:.1f} ms (x{numpy_ms / fast_ms:.0f})")
    emit(figures, args.json, text="\n".join(rows))
    return figures


if __name__ == "__main__":
    main()
