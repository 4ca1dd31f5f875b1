"""``optctl warmup``: compile numba's kernels now (about a minute, once), not in the first
``optctl run``: a short quiet simulated run of the default world compiles and caches every
kernel a run needs. For an image or CI step after ``pip install``; nothing to do (and a
second or two) when the cache is warm already."""

from __future__ import annotations

import sys
import time

from optctl.app.kernels import NOTICE, cold_kernels
from optctl.app.registry import Config
from optctl.app.stack import StackOptions, run_stack
from optctl.core.output import emit
from robot_io.sim.world import default_world

#: simulated seconds of the warm-up run: long enough for every kernel's first call
WARMUP_S = 3.0


def add_arguments(parser) -> None:
    parser.add_argument("--json", action="store_true",
                        help="print the result as one JSON object on the last line")


def main(args) -> int:
    cold = cold_kernels()
    wall0 = time.perf_counter()
    if cold:
        print(NOTICE, file=sys.stderr, flush=True)
        world = default_world()
        run_stack(Config(), world, list(world.goals), None,
                  StackOptions(duration_s=WARMUP_S, progress=None))
    still = cold_kernels()
    figures = {"compiled": len(cold) - len(still), "still_cold": still,
               "wall_time_s": round(time.perf_counter() - wall0, 1)}
    emit(figures, args.json, text=f"optctl warmup: {len(cold) - len(still)} kernel(s) "
         f"compiled, {len(still)} still cold ({figures['wall_time_s']} s)")
    return 0
