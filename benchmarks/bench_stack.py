"""Scenario suite: the whole stack on seeded worlds, to completion.

Corridors, rooms joined by doors, the IGVC-like course, random clutter, an obstacle that
pops up on the path, one that moves away, and goals that cannot be reached. Every world is
generated from its seed here (nothing hand-placed to suit the planner), run with
``optctl.stack.run_stack`` exactly as ``optctl run`` does, and judged from the run's own
summary: goals reached, collisions, whether an unreachable goal was reported as partial,
the time taken from the start against the time-optimal traversal of the way the planner
finds with the whole world known (``optctl.app.optimum``: detours, waits and replans count),
and the real-time factor. Each scenario's run seed comes from its name (``seed_of``), so
``--only NAME`` reproduces what the whole suite saw.

``--suite buildings`` runs the real buildings instead (``benchmarks.buildings``: maps made
from the CARMEN logs, trips the logging robot drove, the small indoor robot), each trip
twice: explored (no map) and known (the map as ``--map`` gives it); ``all`` runs both. A
trip for which the planner finds no way even on the true world counts as an unreachable
goal (``unreachable_goals``; ``unreachable_reported``: those it said ``partial`` for).

``--no-gps`` runs every scenario indoors: no GPS receiver (``sim.gps.enabled: false``) and
odometry that drifts as an uncalibrated base's does (``INDOOR_ODOMETRY``), so the pose
estimator's scan matching is all that corrects the odometry. Every run reports how far the
estimate strayed from the truth (``max_estimate_error_m``, and the RMS).

    python -m benchmarks.bench_stack [--json] [--only NAME] [--seeds N] [--suite S]
                                     [--mode explore|known] [--no-gps]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

from benchmarks import buildings
from optctl.app.optimum import optimal_time_s
from optctl.app.registry import Config, load_config
from optctl.app.stack import StackOptions, run_stack
from optctl.core.messages import Goal, PoseGoal
from optctl.core.output import emit, table
from robot_io.sim.scene import Box, Circle, MovingObstacle, Pose2D, Wall
from robot_io.sim.world import World, load_world

#: the robot's circumscribed diameter (1.0 x 0.6 m footprint about the axle) plus slack:
#: the narrowest gap a generated world leaves between two solid things
MIN_GAP_M = 1.6
#: the free width beside each box in a corridor: the robot slaloms, so it needs room to turn
CORRIDOR_GAP_M = 2.0
#: ``--no-gps``: encoders 1 % long and the right one 0.4 % longer than the left (a heading
#: drift of about half a degree per metre on the default base): what an uncalibrated
#: differential drive shows in UMBmark-style tests (Borenstein and Feng, 1996)
INDOOR_ODOMETRY = {"scale_error": 0.01, "wheel_difference": 0.004}


@dataclass(frozen=True)
class Scenario:
    name: str
    world: World
    goals: tuple[Goal, ...]
    reachable: bool = True
    duration_s: float = 240.0
    start: Pose2D | None = None  # None: the world's
    config: Config = field(default_factory=Config)
    mode: str = "generated"  # or a building's: "explore" (no map), "known" (--map)


def _box_walls(xmin, ymin, xmax, ymax, thickness=0.2) -> list[Wall]:
    corners = [(xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax)]
    return [Wall(start=a, end=b, thickness_m=thickness)
            for a, b in zip(corners, corners[1:] + corners[:1], strict=True)]


def corridor(seed: int) -> Scenario:
    rng = np.random.default_rng(seed)
    length = float(rng.uniform(14.0, 18.0))
    width = float(rng.uniform(3.0, 3.6))
    walls = _box_walls(0.0, 0.0, length, width)
    boxes = []
    for k, x in enumerate(np.linspace(4.0, length - 4.0, 3)):
        side = k % 2
        depth = width - CORRIDOR_GAP_M - 0.2
        y = 0.1 + depth / 2 if side == 0 else width - 0.1 - depth / 2
        boxes.append(Box(x=float(x + rng.uniform(-0.5, 0.5)), y=y, size=(0.6, depth)))
    world = World(name=f"corridor_{seed}", walls=walls, boxes=boxes,
                  start=Pose2D(x=1.2, y=width / 2, psi=0.0),
                  bounds=(0.0, 0.0, length, width))
    return Scenario(world.name, world, (Goal(length - 1.2, width / 2, 0.0),))


def rooms(seed: int) -> Scenario:
    rng = np.random.default_rng(100 + seed)
    n = 3
    room_w, height = 6.0, 7.0
    walls = _box_walls(0.0, 0.0, n * room_w, height)
    for k in range(1, n):
        x = k * room_w
        door = float(rng.uniform(1.5, height - 1.5))
        half = 0.75
        walls.append(Wall(start=(x, 0.0), end=(x, door - half), thickness_m=0.2))
        walls.append(Wall(start=(x, door + half), end=(x, height), thickness_m=0.2))
    world = World(name=f"rooms_{seed}", walls=walls, start=Pose2D(x=1.5, y=1.5, psi=0.0),
                  bounds=(0.0, 0.0, n * room_w, height))
    return Scenario(world.name, world, (Goal(n * room_w - 1.5, height - 1.5),))


def _scatter(rng, count, area, keep_clear, radius=0.3):
    """Barrel centres at least MIN_GAP_M apart (edge to edge) and off ``keep_clear``."""
    xmin, ymin, xmax, ymax = area
    placed: list[tuple[float, float]] = []
    for _ in range(2000):
        if len(placed) == count:
            break
        x, y = float(rng.uniform(xmin, xmax)), float(rng.uniform(ymin, ymax))
        if any(math.hypot(x - px, y - py) < 2 * radius + MIN_GAP_M for px, py in placed):
            continue
        if any(math.hypot(x - cx, y - cy) < radius + 1.5 for cx, cy in keep_clear):
            continue
        placed.append((x, y))
    return placed


def clutter(seed: int) -> Scenario:
    rng = np.random.default_rng(200 + seed)
    w, h = 20.0, 14.0
    start, goal = (1.5, 1.5), (w - 1.5, h - 1.5)
    centres = _scatter(rng, int(rng.integers(14, 20)), (1.0, 1.0, w - 1.0, h - 1.0),
                       (start, goal))
    world = World(name=f"clutter_{seed}", walls=_box_walls(0.0, 0.0, w, h),
                  circles=[Circle(x=x, y=y, color="orange") for x, y in centres],
                  start=Pose2D(x=start[0], y=start[1], psi=0.0), bounds=(0.0, 0.0, w, h))
    return Scenario(world.name, world, (Goal(*goal),))


def popup(seed: int) -> Scenario:
    """A box appears across the straight path well beyond the braking distance."""
    rng = np.random.default_rng(300 + seed)
    w, h = 18.0, 8.0
    appear = float(rng.uniform(3.0, 5.0))
    x = float(rng.uniform(9.0, 11.0))
    dyn = (MovingObstacle(x=x, y=h / 2, shape="box", size=(0.6, 2.4), appear_s=appear),)
    world = World(name=f"popup_{seed}", walls=_box_walls(0.0, 0.0, w, h), dynamic=dyn,
                  start=Pose2D(x=1.5, y=h / 2, psi=0.0), bounds=(0.0, 0.0, w, h))
    return Scenario(world.name, world, (Goal(w - 1.5, h / 2),))


def moves_away(seed: int) -> Scenario:
    """A barrel stands on the straight line to the goal, then rolls out of the way."""
    rng = np.random.default_rng(400 + seed)
    w, h = 16.0, 8.0
    leave = float(rng.uniform(2.0, 6.0))
    dyn = (MovingObstacle(x=8.0, y=h / 2, radius_m=0.4, move_start_s=leave,
                          move_end_s=leave + 3.0, velocity=(0.0, 0.9)),)
    world = World(name=f"moves_away_{seed}", walls=_box_walls(0.0, 0.0, w, h), dynamic=dyn,
                  start=Pose2D(x=1.5, y=h / 2, psi=0.0), bounds=(0.0, 0.0, w, h))
    return Scenario(world.name, world, (Goal(w - 1.5, h / 2),))


def unreachable(seed: int) -> Scenario:
    """The goal is inside a closed pen: the planner must say "partial", not crash or lie."""
    rng = np.random.default_rng(500 + seed)
    w, h = 16.0, 10.0
    gx, gy = float(rng.uniform(10.0, 13.0)), float(rng.uniform(3.5, 6.5))
    walls = _box_walls(0.0, 0.0, w, h) + _box_walls(gx - 1.5, gy - 1.5, gx + 1.5, gy + 1.5)
    world = World(name=f"unreachable_{seed}", walls=walls,
                  start=Pose2D(x=1.5, y=h / 2, psi=0.0), bounds=(0.0, 0.0, w, h))
    return Scenario(world.name, world, (Goal(gx, gy),), reachable=False, duration_s=120.0)


def igvc() -> Scenario:
    world = load_world("igvc")
    return Scenario("igvc", world, tuple(world.goals), duration_s=400.0)


def scenarios(seeds: int = 3) -> list[Scenario]:
    out = [igvc()]
    for make, count in ((corridor, seeds), (rooms, seeds), (clutter, 2 * seeds),
                        (popup, seeds), (moves_away, 2), (unreachable, 2)):
        out += [make(s) for s in range(count)]
    return out


def building_scenarios(folder: Path) -> list[Scenario]:
    """Every building's trips (``benchmarks.buildings``), each explored (no map) and known
    (the map as ``--map`` gives it: the static layer)."""
    base = load_config(buildings.CONFIG)
    out = []
    for building in buildings.BUILDINGS:
        map_yaml = buildings.make_map(building, folder)
        world = buildings.building_world(map_yaml, building)
        for k, (start, goal) in enumerate(buildings.trip_pairs(building, map_yaml)):
            # a trip the planner finds no way for even on the true world (a door the map
            # draws narrower than the padded body) is counted apart, as an unreachable goal
            feasible = optimal_time_s(world, base, PoseGoal(0.0, 1, (goal,)),
                                      (start.x, start.y, start.psi), 0.0) is not None
            known = replace(base, static_map=replace(base.static_map, file=str(map_yaml)))
            for mode, config in (("explore", base), ("known", known)):
                out.append(Scenario(f"{building}_{k}_{mode}", world, (goal,),
                                    reachable=feasible, duration_s=300.0, start=start,
                                    config=config, mode=mode))
    return out


def indoors(config: Config) -> Config:
    """``config`` without GPS (``sim.gps.enabled: false``) on a base whose odometry drifts
    as an uncalibrated real one does (``INDOOR_ODOMETRY``)."""
    sim = config.sim
    return replace(config, sim=replace(sim, gps=replace(sim.gps, enabled=False),
                                       odometry=replace(sim.odometry, **INDOOR_ODOMETRY)))


def seed_of(name: str) -> int:
    """A scenario's run seed, from its name alone: ``--only`` and ``--suite`` run it as the
    whole suite does, so a failure seen there can be reproduced on its own."""
    return zlib.crc32(name.encode()) % 10_000


def run_one(s: Scenario, seed: int, indoor: bool = False) -> dict:
    config = indoors(s.config) if indoor else s.config
    summary = run_stack(config, s.world, list(s.goals), s.start,
                        StackOptions(seed=seed, duration_s=s.duration_s, progress=None))
    partial = summary["partial_reported"]
    return {"name": s.name, "mode": s.mode, "reachable": s.reachable,
            "goals": summary["goals"],
            "reached": summary["reached"], "collisions": summary["collisions"],
            "partial": partial, "optimal_time_ratio": summary["optimal_time_ratio"],
            "real_time_factor": summary["real_time_factor"],
            "sim_time_s": summary["sim_time_s"], "wall_time_s": summary["wall_time_s"],
            "replans": summary["replans"], "fallbacks": summary["fallbacks"],
            "max_lateral_error_m": summary["max_lateral_error_m"],
            "max_estimate_error_m": summary["max_estimate_error_m"],
            "rms_estimate_error_m": summary["rms_estimate_error_m"],
            "plans": summary["plans"], "node_failures": summary["node_failures"],
            "node_cpu_s": summary["node_cpu_s"]}


def suite_figures(rows: list[dict]) -> dict:
    """One suite's totals: goals reached, collisions, the time ratio, the real-time factor."""
    reachable = [r for r in rows if r["reachable"]]
    ratios = [r["optimal_time_ratio"] for r in reachable if r["optimal_time_ratio"] is not None]
    return {
        "scenarios": len(rows),
        "goals": sum(r["goals"] for r in rows),
        "reachable_goals": sum(r["goals"] for r in reachable),
        "reached": sum(r["reached"] for r in reachable),
        "unreachable_goals": sum(r["goals"] for r in rows if not r["reachable"]),
        "unreachable_reported": sum(1 for r in rows if not r["reachable"] and r["partial"]),
        "collisions": sum(r["collisions"] or 0 for r in rows),
        "max_optimal_time_ratio": max(ratios) if ratios else None,
        "median_optimal_time_ratio": statistics.median(ratios) if ratios else None,
        "median_plans": statistics.median(r["plans"] for r in rows),
        "max_estimate_error_m": max(r["max_estimate_error_m"] for r in rows),
        "rms_estimate_error_m": round(math.sqrt(statistics.fmean(
            r["rms_estimate_error_m"] ** 2 for r in rows)), 4),
        "median_real_time_factor": statistics.median(r["real_time_factor"] for r in rows),
        "node_failures": sum(sum(r["node_failures"].values()) for r in rows),
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="bench_stack", description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--only", help="run the scenarios whose name starts with this")
    parser.add_argument("--seeds", type=int, default=3,
                        help="worlds per generated family (default 3: 20 scenarios)")
    parser.add_argument("--suite", choices=("generated", "buildings", "all"),
                        default="generated",
                        help="the generated worlds (default), the real buildings (CARMEN "
                             "logs' maps, explored and known: needs the shared data), or both")
    parser.add_argument("--mode", choices=("explore", "known"),
                        help="the buildings in one way only: explored (no map) or known "
                             "(--map)")
    parser.add_argument("--no-gps", action="store_true",
                        help="indoors: no GPS receiver, and odometry that drifts (a scale "
                             "error and unequal wheels); the estimator matches scans")
    args = parser.parse_args(argv)
    with TemporaryDirectory(prefix="bench_buildings_") as folder:
        suite = scenarios(args.seeds) if args.suite != "buildings" else []
        if args.suite != "generated":
            if not buildings.log_path(buildings.BUILDINGS[0]).is_file():
                raise SystemExit(f"bench_stack: CARMEN logs not found under {buildings.DATA} "
                                 "(set OPTCTL_DATA to the shared data folder)")
            suite += building_scenarios(Path(folder))
        chosen = [s for s in suite if (not args.only or s.name.startswith(args.only))
                  and (not args.mode or s.mode in (args.mode, "generated"))]
        rows = []
        started = time.perf_counter()
        for s in chosen:
            row = run_one(s, seed=seed_of(s.name), indoor=args.no_gps)
            rows.append(row)
            print(f"{s.name:20s} reached {row['reached']}/{row['goals']}  collisions "
                  f"{row['collisions']}  partial {row['partial']!s:5s}  ratio "
                  f"{row['optimal_time_ratio']}  plans {row['plans']}  rtf "
                  f"{row['real_time_factor']}", file=sys.stderr)
    generated = [r for r in rows if r["mode"] == "generated"]
    figures = suite_figures(generated) if generated else {}
    for mode in ("explore", "known"):
        of_mode = [r for r in rows if r["mode"] == mode]
        if of_mode:
            figures[f"buildings_{mode}"] = suite_figures(of_mode)
    figures["wall_time_s"] = round(time.perf_counter() - started, 1)
    figures["runs"] = rows
    lines = [table({k: v for k, v in figures.items() if k != "runs"
                    and not k.startswith("buildings_")},
                   title="scenario suite (whole stack, simulated time)")]
    for mode in ("explore", "known"):
        if f"buildings_{mode}" in figures:
            lines.append(table(figures[f"buildings_{mode}"],
                               title=f"real buildings, {mode}"))
    for r in rows:
        lines.append(f"  {r['name']:20s} {r['reached']}/{r['goals']} reached, "
                     f"{r['collisions']} collisions, ratio {r['optimal_time_ratio']}, "
                     f"rtf {r['real_time_factor']}, {r['replans']} replans"
                     + ("" if r["reachable"] else f", partial reported: {r['partial']}"))
    emit(figures, args.json, text="\n".join(lines))
    return figures


if __name__ == "__main__":
    main()
