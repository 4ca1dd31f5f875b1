"""Simulator speed and in-process bus latency.

``sim_rtf``: simulated seconds per wall second of the simulator alone (physics at 100 Hz,
LIDAR at 75 Hz, odometry at 50 Hz, GPS; no stack nodes; the robot weaving under a changing
command), the worse of the IGVC world and a MovingAI map (den312d at 0.1 m). Its peer is the
same run with the numpy reference ray caster instead of the numba kernel. ``raycast_us``:
one 181-beam scan, numba vs numpy. ``bus_delivery_median_us``: publish-to-callback latency
of :class:`optctl.bus.Bus`, median over many publishes, against a bare function call.

    python -m benchmarks.bench_sim [--json] [--sim-seconds S]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

from benchmarks.data import DATA as SHARED
from optctl.app.registry import Config
from optctl.core.bus import Bus
from optctl.core.executors import SimExecutor
from optctl.core.messages import VelocityCommand
from optctl.core.output import emit
from robot_io.sim import raycast as rc
from robot_io.sim.simulation import build_simulation
from robot_io.sim.world import World, load_world

DATA = SHARED
MOVINGAI = DATA / "movingai" / "maps" / "den312d.map"
SENSORS = ("odometry", "lidar", "gps")


def _roomiest_pose(world: World, resolution: float = 0.1) -> tuple[float, float, float]:
    """The free cell farthest from any obstacle (a start the footprint fits at)."""
    from scipy import ndimage

    grid = world.occupancy(resolution)
    clearance = ndimage.distance_transform_edt(grid.cells != 100)
    row, col = np.unravel_index(int(np.argmax(clearance)), clearance.shape)
    x, y = grid.cell_center(col, row)
    return float(x), float(y), 0.0


def sim_rtf(world: World, sim_seconds: float, kernel=None, start=None) -> float:
    config = Config()
    sim = build_simulation(world, config.robot, config.sim, seed=0, start=start,
                           sensors=SENSORS)
    if kernel is not None:
        world.raycast_kernel = kernel
    try:
        executor = SimExecutor(sim.nodes)
        executor.run_for(0.1)  # warm up (numba is compiled and cached on first use)
        commands = int(sim_seconds * 10)
        t0 = time.perf_counter()
        for k in range(commands):
            spin = 0.6 * math.sin(0.05 * k)
            executor.bus.publish("cmd_vel", VelocityCommand(executor.now, 0.6, spin))
            executor.run_for(0.1)
        wall = time.perf_counter() - t0
    finally:
        world.raycast_kernel = rc.raycast_kernel
    return commands * 0.1 / wall


def raycast_us(world: World, pose, kernel, repeats: int) -> float:
    angles = np.linspace(-math.pi / 2, math.pi / 2, 181) + pose[2]
    args = (pose[0], pose[1], angles, 80.0, world.grid, *world.grid_origin,
            world.grid_resolution_m, world._segments, world._circles)
    kernel(*args)
    t0 = time.perf_counter()
    for _ in range(repeats):
        kernel(*args)
    return (time.perf_counter() - t0) / repeats * 1e6


def bus_delivery_us(publishes: int = 20000) -> tuple[float, float, float]:
    """Median publish-to-callback, publish-to-inbox and bare-call latencies in µs."""
    bus = Bus()
    arrived = [0]

    def callback(message):
        arrived[0] = time.perf_counter_ns()

    bus.on("scan", callback)
    inbox = bus.subscribe("odom_raw", depth=10)
    message = VelocityCommand(0.0, 0.5, 0.1)
    to_callback, to_inbox, bare = [], [], []
    for _ in range(publishes):
        t0 = time.perf_counter_ns()
        bus.publish("scan", message)
        to_callback.append(arrived[0] - t0)
        t0 = time.perf_counter_ns()
        bus.publish("odom_raw", message)
        inbox.take()
        to_inbox.append(time.perf_counter_ns() - t0)
        t0 = time.perf_counter_ns()
        callback(message)
        bare.append(arrived[0] - t0)
    return (statistics.median(to_callback) / 1e3, statistics.median(to_inbox) / 1e3,
            statistics.median(bare) / 1e3)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_sim",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON line last")
    parser.add_argument("--sim-seconds", type=float, default=30.0,
                        help="simulated seconds per timed run (default 30)")
    args = parser.parse_args(argv)

    worlds = {"igvc": (load_world("igvc"), None)}
    if MOVINGAI.is_file():
        grid_world = World.from_movingai(MOVINGAI, 0.1)
        worlds["den312d@0.1m"] = (grid_world, _roomiest_pose(grid_world))
    figures: dict = {}
    rows: list[str] = []
    header = f"{'world':<14} {'sim_rtf numba':>14} {'sim_rtf numpy':>14} " \
             f"{'scan µs numba':>14} {'scan µs numpy':>14}"
    rtfs = []
    for name, (world, start) in worlds.items():
        pose = start or (world.start.x, world.start.y, world.start.psi)
        fast = sim_rtf(world, args.sim_seconds, start=start)
        slow = sim_rtf(world, args.sim_seconds / 5, kernel=rc.raycast_numpy, start=start)
        scan_fast = raycast_us(world, pose, rc.raycast_kernel, 2000)
        scan_slow = raycast_us(world, pose, rc.raycast_numpy, 100)
        rtfs.append(fast)
        key = name.split("@")[0]
        figures.update({f"sim_rtf_{key}": fast, f"sim_rtf_{key}_numpy": slow,
                        f"raycast_us_{key}": scan_fast, f"raycast_us_{key}_numpy": scan_slow})
        rows.append(f"{name:<14} {fast:>14.1f} {slow:>14.1f} {scan_fast:>14.1f} "
                    f"{scan_slow:>14.1f}")
    figures["sim_rtf"] = min(rtfs)
    callback_us, inbox_us, bare_us = bus_delivery_us()
    figures.update({"bus_delivery_median_us": callback_us, "bus_inbox_median_us": inbox_us,
                    "function_call_median_us": bare_us})
    if not MOVINGAI.is_file():
        rows.append(f"(MovingAI map not found at {MOVINGAI}: grid world skipped)")
    text = "\n".join([
        "simulator alone (physics 100 Hz + LIDAR 75 Hz + odometry 50 Hz + GPS), "
        f"{args.sim_seconds:g} s simulated per run; bar: sim_rtf >= 50",
        header, *rows,
        f"sim_rtf (worst world)           {figures['sim_rtf']:.1f}",
        "",
        "in-process bus, median over 20000 publishes; bar: delivery <= 20 µs",
        f"{'publish -> callback':<28} {callback_us:8.2f} µs",
        f"{'publish -> inbox + take':<28} {inbox_us:8.2f} µs",
        f"{'bare function call (peer)':<28} {bare_us:8.2f} µs",
    ])
    emit(figures, args.json, text=text)
    return figures


if __name__ == "__main__":
    main()
