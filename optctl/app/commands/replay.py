"""``optctl replay BAG --nodes NAME[,NAME] [--record OUT] [--json]``: re-run chosen nodes on
the inputs recorded in a bag, in simulated time, and compare their outputs with the bag's.

The nodes' inputs that the chosen nodes do not produce themselves are played from the bag
at their recorded stamps; for every output topic also in the bag the summary gives both
message counts, and for C-space maps the share of cells of the last map that agree. The
recorded side is what the recorded run published (:func:`robot_io.recording.live_messages`:
a map kept as keyframes and tiles is rebuilt into the full grid of every keyframe).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from optctl.app.registry import load_config
from optctl.app.stack import STACK_NODES, build_node
from optctl.core.config import dump
from optctl.core.errors import UserError
from optctl.core.executors import SimExecutor
from optctl.core.messages import CSpaceGrid
from optctl.core.output import emit
from robot_io.bag_player import BagPlayer
from robot_io.recording import BagRecorder, bag_summary, live_messages


def add_arguments(parser) -> None:
    parser.add_argument("bag", help="a rosbag2 folder written by `optctl run --record`")
    parser.add_argument("--nodes", required=True,
                        help="comma-separated node names, e.g. lidar_mapper,planner")
    parser.add_argument("--config", help="YAML configuration for the re-run nodes")
    parser.add_argument("--record", metavar="OUT", help="record the replay to a new bag")
    parser.add_argument("--json", action="store_true")


def _recorded(bag: str, topics) -> tuple[dict, dict]:
    """(messages per topic, last full grid per map topic) as the recorded run published
    them (a map kept as keyframes: its rebuilt grids)."""
    counts: dict[str, int] = {}
    last = {}
    for topic, _, message in live_messages(bag, topics):
        counts[topic] = counts.get(topic, 0) + 1
        if isinstance(message, CSpaceGrid):
            last[topic] = message
    return counts, last


def main(args) -> int:
    if not Path(args.bag).exists():
        raise UserError(f"bag {args.bag} does not exist")
    config = load_config(args.config)
    names = [n.strip() for n in args.nodes.split(",") if n.strip()]
    unknown = [n for n in names if n not in STACK_NODES]
    if unknown or not names:
        raise UserError(f"unknown node(s) {', '.join(unknown) or '(none)'}; "
                        f"nodes: {', '.join(STACK_NODES)}")
    nodes = [build_node(n, config) for n in names]
    produced = {t for node in nodes for t in node.outputs}
    consumed = {t for node in nodes for t in node.inputs} - produced
    recorded = bag_summary(args.bag)
    inputs = sorted(t for t in consumed if t in recorded["topics"])
    executor = SimExecutor(start_s=recorded["start_s"])
    player = executor.add(BagPlayer(args.bag, inputs))
    for node in nodes:
        executor.add(node)
    outputs = sorted(produced & set(recorded["topics"]))
    recorded_counts, recorded_grids = _recorded(args.bag, outputs)
    last: dict[str, CSpaceGrid] = {}
    counts: dict[str, int] = {}

    def keep(topic, message):
        """Counts every output; of the maps, the one published when the recorded run
        published its last (a later one has forgotten more)."""
        counts[topic] = counts.get(topic, 0) + 1
        if isinstance(message, CSpaceGrid) and topic in recorded_grids and (
                message.stamp <= recorded_grids[topic].stamp + 1e-9):
            last[topic] = message

    executor.bus.tap(keep)
    recorder = (BagRecorder(args.record, config_yaml=dump(config)).attach(executor.bus)
                if args.record else None)
    try:
        executor.run_until(recorded["end_s"] + 1.0, until=lambda: player.done)
        executor.run_for(1.0)  # let the nodes finish the last inputs (maps publish late)
    finally:
        executor.close()
        if recorder is not None:
            recorder.close()
    comparison = {}
    for topic in outputs:
        row = {"recorded": recorded_counts.get(topic, 0), "replayed": counts.get(topic, 0)}
        if topic in recorded_grids and topic in last:
            a, b = recorded_grids[topic], last[topic]
            same_frame = a.cells.shape == b.cells.shape and (a.origin_x, a.origin_y) == (
                b.origin_x, b.origin_y)
            row["map_agreement"] = (float(np.mean(a.cells == b.cells)) if same_frame
                                    else 0.0)
        comparison[topic] = row
    figures = {"bag": args.bag, "nodes": names, "inputs": {t: player.played.get(t, 0)
                                                           for t in inputs},
               "outputs": comparison, "node_failures": dict(executor.failures.counts)}
    lines = [f"replayed {sum(player.played.values())} messages on {len(inputs)} topics "
             f"into {', '.join(names)}"]
    for topic, row in comparison.items():
        agree = (f", last map agrees on {100 * row['map_agreement']:.2f} % of cells"
                 if "map_agreement" in row else "")
        lines.append(f"  {topic}: recorded {row['recorded']}, replayed {row['replayed']}{agree}")
    emit(figures, args.json, text="\n".join(lines))
    return 0
