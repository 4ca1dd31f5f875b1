"""BARN: the BARN Challenge's cylinder fields (Benchmark Autonomous Robot Navigation, ICRA),
the whole stack with the challenge's robot, scored with the challenge's formula.

A Jackal (``configs/jackal.yaml``) starts inside a 4.5 m wide pen of touching cylinders and
must cross a cylinder field to a goal 10 m ahead within 100 s, with no map and no GPS. Each
world is run once per seed in simulated time, exactly as ``optctl run`` runs it. A run's
score is the challenge's

    success * optimal_time / clip(time, 2 * optimal_time, 8 * optimal_time)

(0 for a collision or a timeout; 0.5 the best possible), ``optimal_time`` the world's
reference path length at 2 m/s. Beside it, in the same run, the plain stack a user would
otherwise reach for: the same robot and maps, centre paths only (``planner.lattice_fallback``
off) and pure pursuit, so what the footprint-exact planning and the MPC buy is measured,
not asserted.

    python -m benchmarks.bench_barn [--json] [--only N[,N...]] [--seeds K] [--no-baseline]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from benchmarks.data import DATA
from optctl.app.registry import Config, load_config
from optctl.app.stack import StackOptions, run_stack
from optctl.core.messages import Goal
from optctl.core.output import emit
from robot_io.sim.scene import Circle, Pose2D
from robot_io.sim.world import World

FOLDER = DATA / "barn"
CONFIG = Path(__file__).resolve().parent.parent / "configs" / "jackal.yaml"
#: the challenge's own limit (run.py); a stricter goal tolerance than its 1 m is ours
TIME_LIMIT_S = 100.0


@dataclass(frozen=True)
class BarnWorld:
    index: int
    world: World
    start: Pose2D
    goal: Goal
    optimal_time_s: float


def load_worlds(folder: Path = FOLDER) -> list[BarnWorld]:
    """Every world of ``barn_worlds.json``: its cylinders as barrels, start, goal, optimum."""
    meta = json.loads((folder / "barn_worlds.json").read_text())
    sx, sy, spsi = meta["start"]
    start, goal = Pose2D(sx, sy, spsi), Goal(*meta["goal"])
    radius = float(meta["cylinder_radius_m"])
    out = []
    for key, info in sorted(meta["worlds"].items(), key=lambda kv: int(kv[0])):
        centres = np.loadtxt(folder / f"cylinders_{key}.csv", delimiter=",", comments="#",
                             ndmin=2)
        circles = [Circle(x=float(x), y=float(y), radius_m=radius, color="gray")
                   for x, y in centres]
        world = World(name=f"barn_{key}", circles=circles, start=start, goals=(goal,))
        out.append(BarnWorld(int(key), world, start, goal, float(info["optimal_time_s"])))
    return out


def score(reached: bool, collided: bool, time_s: float, optimal_time_s: float) -> float:
    """The challenge's score of one run (0.5 at best)."""
    if not reached or collided:
        return 0.0
    return optimal_time_s / min(max(time_s, 2 * optimal_time_s), 8 * optimal_time_s)


def baseline_config(config: Config) -> Config:
    """The plain stack: centre paths only (no footprint-exact lattice search where the
    centre path's footprint collides), steered by pure pursuit."""
    return replace(config, planner=replace(config.planner, lattice_fallback=False),
                   steering=replace(config.steering, controller="pure_pursuit"))


def run_one(barn: BarnWorld, config: Config, seed: int) -> dict:
    summary = run_stack(config, barn.world, [barn.goal], barn.start,
                        StackOptions(seed=seed, duration_s=TIME_LIMIT_S, progress=None))
    reached = summary["reached"] == summary["goals"]
    collided = bool(summary["collisions"])
    time_s = summary["sim_time_s"]
    return {"world": barn.index, "seed": seed, "result": summary["result"],
            "reached": reached, "collision": collided,
            "timeout": summary["result"] == "timeout",
            "time_s": time_s, "optimal_time_s": barn.optimal_time_s,
            "score": round(score(reached, collided, time_s, barn.optimal_time_s), 4),
            "plans": summary["plans"], "planner_state": summary["planner_state"],
            "real_time_factor": summary["real_time_factor"]}


def figures(rows: list[dict]) -> dict:
    n = len(rows)
    return {"runs": n,
            "success": round(sum(r["reached"] for r in rows) / n, 3),
            "collision_rate": round(sum(r["collision"] for r in rows) / n, 3),
            "timeout_rate": round(sum(r["timeout"] for r in rows) / n, 3),
            "mean_score": round(statistics.fmean(r["score"] for r in rows), 4),
            "median_time_s": statistics.median(r["time_s"] for r in rows if r["reached"])
            if any(r["reached"] for r in rows) else None,
            "median_real_time_factor": statistics.median(r["real_time_factor"]
                                                         for r in rows)}


def _cell(value) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="bench_barn", description=__doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--only", help="world numbers to run, comma-separated")
    parser.add_argument("--seeds", type=int, default=1, help="runs per world (default 1)")
    parser.add_argument("--no-baseline", action="store_true",
                        help="run only the stack, not the baseline beside it")
    args = parser.parse_args(argv)
    if not (FOLDER / "barn_worlds.json").is_file():
        raise SystemExit(f"bench_barn: BARN worlds not found under {FOLDER} "
                         "(set OPTCTL_DATA to the shared data folder)")
    worlds = load_worlds()
    if args.only:
        wanted = {int(k) for k in args.only.split(",")}
        worlds = [w for w in worlds if w.index in wanted]
    config = load_config(CONFIG)
    variants = {"optctl": config}
    if not args.no_baseline:
        variants["baseline"] = baseline_config(config)
    started = time.perf_counter()
    rows: dict[str, list[dict]] = {name: [] for name in variants}
    for barn in worlds:
        for seed in range(args.seeds):
            for name, cfg in variants.items():
                row = run_one(barn, cfg, seed)
                rows[name].append(row)
                print(f"{name:9s} world {barn.index:3d} seed {seed}: {row['result']:11s} "
                      f"time {row['time_s']:6.1f} s  score {row['score']:.3f}  plans "
                      f"{row['plans']}  {row['planner_state']}", file=sys.stderr, flush=True)
    out = {name: figures(r) for name, r in rows.items()}
    out["wall_time_s"] = round(time.perf_counter() - started, 1)
    out["per_world"] = rows
    title = "BARN (the BARN Challenge's worlds, simulated time)"
    lines = [title, "-" * len(title),
             f"{'':24s}" + "".join(f"{name:>12s}" for name in variants)]
    for key in out[next(iter(variants))]:
        lines.append(f"{key:24s}" + "".join(f"{_cell(out[name][key]):>12s}"
                                             for name in variants))
    header = "world  optimal_s " + "".join(f"{name + ' result':>24s}{'time_s':>8s}"
                                           f"{'score':>7s}" for name in variants)
    lines.append(header)
    for k, barn_row in enumerate(rows["optctl"]):
        line = f"{barn_row['world']:5d} {barn_row['optimal_time_s']:10.2f} "
        for name in variants:
            r = rows[name][k]
            line += f"{r['result']:>24s}{r['time_s']:8.1f}{r['score']:7.3f}"
        lines.append(line)
    emit(out, args.json, text="\n".join(lines))
    return out


if __name__ == "__main__":
    main()
