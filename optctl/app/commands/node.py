"""``optctl node NAME... [--listen EP] [--connect EP] [--config FILE] [--json]``: run chosen
nodes in this process; their topics travel over Zenoh as ROS 2 CDR.

``sim`` runs the simulator (``--world``). Endpoints default to the config's ``transport``
section (listen on 127.0.0.1:7447, multicast scouting off); ``--listen none`` listens
nowhere. Stops on Ctrl-C, SIGTERM or after ``--duration`` seconds.
"""

from __future__ import annotations

import math

from optctl.app.distributed import run_nodes
from optctl.app.registry import STACK_NODES, load_config
from optctl.core.output import emit
from robot_io.sim.world import load_world


def _endpoints(values):
    if values is None:
        return None
    if values == ["none"]:
        return ()
    return tuple(values)


def add_arguments(parser) -> None:
    parser.add_argument("names", nargs="+", metavar="NAME",
                        help=f"nodes: sim, {', '.join(STACK_NODES)}")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 "
                        "(repeatable; 'none' for no listener)")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="Zenoh endpoint to connect to (repeatable)")
    parser.add_argument("--config", help="YAML configuration")
    parser.add_argument("--world", help="world of the `sim` node")
    parser.add_argument("--resolution", type=float)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--epoch", type=float, help="shared clock origin (time.time())")
    parser.add_argument("--duration", type=float, default=math.inf,
                        help="stop after this many seconds (default: run until stopped)")
    parser.add_argument("--json", action="store_true")


def main(args) -> int:
    config = load_config(args.config)
    world = None
    if "sim" in args.names:
        world = load_world(args.world, args.resolution, config.sim.map_unknown_solid)
    figures = run_nodes(config, args.names, listen=_endpoints(args.listen),
                        connect=_endpoints(args.connect), epoch_s=args.epoch,
                        duration_s=args.duration, world=world, seed=args.seed)
    emit(figures, args.json)
    return 0
