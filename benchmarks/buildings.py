"""Real buildings for the scenario suite: maps made from the shared CARMEN logs with
``optctl map LOG --out NAME.yaml`` (as a user makes them), start/goal pairs from the logged
trajectory.

A pair is two poses the logging robot was at, at least ``MIN_TRIP_M`` apart and both at
least ``MIN_CLEARANCE_M`` from anything the map does not show free; starts are spread
evenly along the log, each goal is the middle one of the later poses far enough away (so
the robot that made the log drove between them, and trips are of every length). The world
is the map with its unknown cells solid (``sim.map_unknown_solid``), the robot
``configs/indoor_small.yaml``. Nothing here is tuned to a building: the same rule picks
every pair.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from benchmarks.data import DATA
from optctl.core.messages import Goal
from robot_io.formats.carmen import read_scans
from robot_io.formats.map_server import read_map_yaml
from robot_io.sim.scene import Pose2D
from robot_io.sim.world import World

BUILDINGS = ("intel", "aces", "freiburg-079")
PAIRS_PER_BUILDING = 10
MIN_TRIP_M = 8.0
MIN_CLEARANCE_M = 0.45
CONFIG = Path(__file__).resolve().parent.parent / "configs" / "indoor_small.yaml"


def log_path(building: str) -> Path:
    return DATA / "carmen" / f"{building}-corrected.log.gz"


def make_map(building: str, folder: Path) -> Path:
    """``optctl map`` of the building's log into ``folder`` (kept if already there)."""
    out = folder / f"{building}.yaml"
    if not out.is_file():
        subprocess.run([sys.executable, "-m", "optctl", "map", str(log_path(building)),
                        "--out", str(out)], check=True, stdout=subprocess.DEVNULL)
    return out


def trip_pairs(building: str, map_yaml: Path, count: int = PAIRS_PER_BUILDING
               ) -> list[tuple[Pose2D, Goal]]:
    """``count`` (start, goal) pairs from the log's trajectory (see the module doc)."""
    m = read_map_yaml(map_yaml)
    free = np.ascontiguousarray((m.cells == 0).astype(np.uint8))
    clearance = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * m.resolution_m
    poses = np.array([(s.x, s.y, s.theta) for s in read_scans(log_path(building))])
    cols = ((poses[:, 0] - m.origin_x) / m.resolution_m).astype(int)
    rows = ((poses[:, 1] - m.origin_y) / m.resolution_m).astype(int)
    inside = (rows >= 0) & (rows < free.shape[0]) & (cols >= 0) & (cols < free.shape[1])
    clear = np.zeros(len(poses), dtype=bool)
    clear[inside] = clearance[rows[inside], cols[inside]] >= MIN_CLEARANCE_M
    usable = poses[clear]
    pairs: list[tuple[Pose2D, Goal]] = []
    for i in np.linspace(0, len(usable) - 1, 4 * count).astype(int):
        x, y, psi = usable[i]
        later = usable[i + 1:]
        far = np.nonzero(np.hypot(later[:, 0] - x, later[:, 1] - y) >= MIN_TRIP_M)[0]
        if len(far) == 0:
            continue
        gx, gy, _ = later[far[len(far) // 2]]
        pairs.append((Pose2D(float(x), float(y), float(psi)), Goal(float(gx), float(gy))))
        if len(pairs) == count:
            break
    return pairs


def building_world(map_yaml: Path, name: str) -> World:
    return World.from_map_server(map_yaml, unknown_solid=True, name=name)
