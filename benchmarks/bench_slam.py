"""Maps from raw odometry: the log's odometry, scan-to-map localization, and loop closure.

The two shared logs whose poses are raw odometry, each mapped in one run four ways with
``optctl map``'s own code (every scan but every 10th integrated; the held-back ones judged
at their poses, ``endpoint_hit_ratio``):

- ``odometry``: the log's poses as they are;
- ``localize``: ``--localize``, each scan matched against the map built before it;
- ``close_loops``: ``--close-loops``, the localized poses put through the pose graph;
- ``gmapping`` (CSAIL only): the same scans at the poses GMapping gave them
  (``csail.corrected.log``), the peer a user would otherwise run.

``ate_rms_m`` / ``ate_max_m`` compare a trajectory with GMapping's after the rigid
alignment (CSAIL; the URG-04LX run has no reference), ``seconds`` is the whole mapping.
"""

from __future__ import annotations

import argparse
import time
import types

import numpy as np

from benchmarks.data import DATA
from optctl.app.commands import map_cmd
from optctl.core.output import emit
from perception.loop_closure import LoopClosureParams
from perception.scan_matcher import ScanMatcherParams

CSAIL = DATA / "carmen" / "csail_raw_odometry"
LOGS = {"csail": (CSAIL / "csail.corrected.gfs", "carmen", CSAIL / "csail.corrected.log"),
        "urg04lx_exp1": (DATA / "urg04lx" / "exp1.dat", "urg04lx", None)}
MODES = {"odometry": (None, None), "localize": (ScanMatcherParams(), None),
         "close_loops": (ScanMatcherParams(), LoopClosureParams())}


def map_figures(scans: list, modes: dict, reference: np.ndarray | None) -> dict:
    """One row per mode: the map's endpoint_hit_ratio, ATE against ``reference``, time."""
    rows = {}
    for mode, (matcher, loops) in modes.items():
        start = time.perf_counter()
        built = map_cmd.build_map(scans, 0.05, map_cmd.SURVEY_MISS, matcher, loops)
        row = {"endpoint_hit_ratio": map_cmd.endpoint_hit_ratio(built.mapper, built.held)[0],
               "seconds": time.perf_counter() - start}
        if reference is not None:
            row.update(map_cmd.trajectory_error(np.array(built.trajectory), reference))
        if built.closer:
            row.update(loop_closures=built.closer.loops, snaps_undone=built.closer.snaps)
        rows[mode] = row
    return rows


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    options = types.SimpleNamespace(max_range=None)
    figures, lines = {}, []
    for name, (path, log_format, reference_path) in LOGS.items():
        if not path.is_file():
            lines.append(f"{name}: {path} not found, skipped")
            continue
        scans = list(map_cmd.FORMATS[log_format](str(path), options, []))
        reference = None
        if reference_path is not None:
            reference = map_cmd.read_poses(str(reference_path), options, [])
        rows = map_figures(scans, MODES, reference)
        if reference is not None:
            rows["gmapping"] = map_figures([(scan, tuple(pose)) for (scan, _), pose in
                                            zip(scans, reference, strict=True)],
                                           {"gmapping": (None, None)}, reference)["gmapping"]
        figures[name] = rows
        for mode, row in rows.items():
            ate = (f"ATE rms {row['ate_rms_m']:.3f} m  max {row['ate_max_m']:.3f} m"
                   if "ate_rms_m" in row else "")
            lines.append(f"{name:<13} {mode:<12} endpoint_hit_ratio "
                         f"{row['endpoint_hit_ratio']:.4f}  {ate:<34} {row['seconds']:5.1f} s")
    emit(figures, args.json, text="\n".join(lines))
    return figures


if __name__ == "__main__":
    main()
