"""Mapping throughput: scan integration and C-space inflation, each against its peer.

Scans are cast in a 60 x 60 m simulated world of walls and boxes (``robot_io.sim``):
181 beams over 180° (SICK LMS291-like) and 1081 over 270°, 30 m range, 0.05 m grid. Peers
measured in the same run: the same integration as a plain per-beam Bresenham loop in
Python (same update rule: returns pushed into their surfaces, hits first, each cell once
per scan), and scipy's exact EDT against OpenCV's for the full C-space.
``inflate_incremental_ms`` is the median time to bring the C-space up to date after one
scan on a mapped area. Run it 2-3 times on a loaded machine and take the best.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from optctl.core.messages import LaserScan
from optctl.core.output import emit
from optctl.core.robot import MountPose, RobotProfile
from perception.grid import GridParams, LogOddsGrid
from perception.inflation import inflate
from perception.lidar_mapper import LidarMapper, LidarMapperParams, into_surfaces
from perception.raycast import bresenham_cells
from robot_io.sim.scene import Box, Wall
from robot_io.sim.world import World

RANGE_M = 30.0
RESOLUTION_M = 0.05


def bench_world(seed: int = 0) -> World:
    rng = np.random.default_rng(seed)
    walls = [Wall(start=a, end=b, thickness_m=0.2) for a, b in (
        ((-30, -30), (30, -30)), ((30, -30), (30, 30)), ((30, 30), (-30, 30)),
        ((-30, 30), (-30, -30)), ((-10, -30), (-10, 5)), ((12, 30), (12, -8)))]
    boxes = [Box(x=float(x), y=float(y), size=(float(s), float(s)), yaw=float(a))
             for x, y, s, a in zip(rng.uniform(-27, 27, 40), rng.uniform(-27, 27, 40),
                                   rng.uniform(0.3, 2.0, 40), rng.uniform(0, 3, 40),
                                   strict=True)]
    return World(name="bench", walls=walls, boxes=boxes)


def make_scans(world: World, beams: int, fov: float, count: int, seed: int = 1):
    """``count`` scans along a loop through the world, with their poses."""
    rng = np.random.default_rng(seed)
    increment = fov / (beams - 1)
    local = -fov / 2 + increment * np.arange(beams)
    scans = []
    for k in range(count):
        a = 2 * math.pi * k / count
        x, y = 20 * math.cos(a) + rng.normal(0, 0.5), 18 * math.sin(a) + rng.normal(0, 0.5)
        psi = a + math.pi / 2
        r = world.raycast(x, y, local + psi, RANGE_M) + rng.normal(0, 0.01, beams)
        scans.append((LaserScan(k / 75.0, -fov / 2, increment, r.astype(np.float32), 0.05,
                                RANGE_M), (x, y, psi)))
    return scans


def mapper() -> LidarMapper:
    params = LidarMapperParams(grid=GridParams(resolution_m=RESOLUTION_M, initial_size_m=64.0),
                               max_range_m=RANGE_M)
    robot = RobotProfile(lidar_mount=MountPose())
    return LidarMapper(params, robot)


def scans_per_s(scans) -> tuple[float, LidarMapper]:
    m = mapper()
    m.integrate(*scans[0])  # numba: load the compiled kernel before timing
    start = time.perf_counter()
    for scan, pose in scans:
        m.integrate(scan, pose)
    return len(scans) / (time.perf_counter() - start), m


def naive_integrate(grid: LogOddsGrid, scan: LaserScan, pose, stamp: int,
                    mark: dict, return_depth_m: float = LidarMapperParams().return_depth_m
                    ) -> None:
    """The same update as the kernel, in plain Python: per beam, Bresenham, per cell (the
    returns pushed into their surfaces as the mapper does, ``return_depth_m``)."""
    model = grid.model
    x, y, psi = pose
    sc, sr = grid.to_cells(x, y)
    c0, r0 = int(math.floor(sc)), int(math.floor(sr))
    world = []
    for i, r in enumerate(scan.ranges.tolist()):
        if math.isnan(r) or r < scan.range_min:
            continue
        hit = r <= scan.range_max
        length = r if hit else 8.0
        a = psi + scan.angle_min + i * scan.angle_increment
        world.append((x + length * math.cos(a), y + length * math.sin(a), hit))
    ex, ey, hits = (np.array(v) for v in zip(*world, strict=True))
    margins = np.full(len(ex), model.hit_margin_cells)
    if return_depth_m > 0:
        ex, ey, margins = into_surfaces(ex, ey, x, y, hits.astype(bool), return_depth_m,
                                        model.hit_margin_cells)
    ends = []
    for wx, wy, hit, margin in zip(ex, ey, hits, margins, strict=True):
        ec, er = grid.to_cells(wx, wy)
        ends.append((int(math.floor(ec)), int(math.floor(er)), bool(hit), int(margin)))
    h, w = grid.shape
    lo = grid.logodds
    for c, r, hit, _ in ends:
        if hit and 0 <= r < h and 0 <= c < w and mark.get((r, c)) != stamp:
            mark[(r, c)] = stamp
            lo[r, c] = min(model.hi, max(model.lo, lo[r, c] + model.hit))
    for c, r, hit, margin in ends:
        cells = bresenham_cells(c0, r0, c, r)
        if hit:
            cells = cells[:max(0, len(cells) - 1 - margin)]
        for cc, rr in cells:
            if not (0 <= rr < h and 0 <= cc < w):
                break
            if mark.get((rr, cc)) != stamp:
                mark[(rr, cc)] = stamp
                lo[rr, cc] = min(model.hi, max(model.lo, lo[rr, cc] + model.miss))


def naive_scans_per_s(scans) -> float:
    m = mapper()
    mark: dict = {}
    start = time.perf_counter()
    for k, (scan, pose) in enumerate(scans, start=1):
        naive_integrate(m.grid, scan, pose, k, mark)
    return len(scans) / (time.perf_counter() - start)


def best_ms(fn, repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best * 1e3


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--scans", type=int, default=1500, help="181-beam scans to time")
    args = parser.parse_args(argv)
    world = bench_world()
    scans_181 = make_scans(world, 181, math.pi, args.scans)
    scans_1081 = make_scans(world, 1081, 1.5 * math.pi, max(100, args.scans // 4))
    rate_181, m = scans_per_s(scans_181)
    rate_1081, _ = scans_per_s(scans_1081)
    naive = naive_scans_per_s(scans_181[:max(5, args.scans // 100)])

    # full C-space of exactly 1000 x 1000 cells of the mapped world
    g = m.grid
    r0 = (g.shape[0] - 1000) // 2
    c0 = (g.shape[1] - 1000) // 2
    logodds = np.ascontiguousarray(g.logodds[r0:r0 + 1000, c0:c0 + 1000])
    model = m.cspace.model
    thr_occ, thr_free = g.model.occupied_above, g.model.free_below

    def full():
        return inflate(logodds > thr_occ, (logodds > thr_occ) | (logodds < thr_free), model)

    inflate_ms = best_ms(full, 7)
    occupied = logodds > thr_occ
    scipy_ms = best_ms(lambda: model.costs_scipy(occupied), 3)

    # incremental: one more scan on the mapped area, then refresh the C-space
    m.cspace.full_refresh()
    times = []
    for scan, pose in make_scans(world, 181, math.pi, 60, seed=7):
        m.integrate(scan, pose)
        start = time.perf_counter()
        m.cspace.refresh()
        times.append((time.perf_counter() - start) * 1e3)
    full_grid_ms = best_ms(m.cspace.full_refresh, 3)

    figures = {
        "scans_per_s_181": rate_181,
        "scans_per_s_1081": rate_1081,
        "naive_scans_per_s_181": naive,
        "speedup_vs_naive": rate_181 / naive,
        "inflate_1000_ms": inflate_ms,
        "inflate_1000_scipy_ms": scipy_ms,
        "inflate_incremental_ms": float(np.median(times)),
        "inflate_incremental_max_ms": float(np.max(times)),
        "full_refresh_same_grid_ms": full_grid_ms,
        "grid_cells": list(g.shape),
        "occupied_share_1000": float(occupied.mean()),
    }
    rows = [
        ("integrate 181 beams, 30 m", f"{rate_181:9.0f} scans/s",
         f"naive Python Bresenham {naive:7.1f} scans/s  (x{rate_181 / naive:.0f})"),
        ("integrate 1081 beams, 270°", f"{rate_1081:9.0f} scans/s", "bar >= 200"),
        ("full C-space 1000x1000", f"{inflate_ms:9.2f} ms",
         f"scipy EDT {scipy_ms:.1f} ms  (x{scipy_ms / inflate_ms:.1f})"),
        ("C-space after one scan", f"{figures['inflate_incremental_ms']:9.2f} ms",
         f"full refresh of the same {g.shape[0]}x{g.shape[1]} grid {full_grid_ms:.1f} ms"),
    ]
    text = "\n".join(f"{a:<28} {b:>18}   {c}" for a, b, c in rows)
    emit(figures, args.json, text=text)
    return figures


if __name__ == "__main__":
    main()
