"""The ``optctl`` command line: one module per command in :mod:`optctl.commands`.

Each command module has ``add_arguments(parser)`` and ``main(args) -> int`` and is imported
only when it is the one asked for, so ``optctl --help`` and quick commands start fast. A
:class:`~optctl.errors.UserError` becomes one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from optctl.core.errors import UserError

#: command name -> (module under optctl.commands, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("run", "run the navigation stack (simulation by default)"),
    "config": ("config_cmd", "print the default configuration or check a file"),
    "profile": ("profile", "time-optimal speed profile of a segment list or a bag"),
    "plan": ("plan", "plan MovingAI benchmark queries and compare with the optimum"),
    "map": ("map_cmd", "build an occupancy map from a laser log, write a PNG"),
    "calibrate": ("calibrate", "calibrate a camera from chessboard images (OpenCV YAML)"),
    "vision": ("vision", "find orange objects and white lines in still images"),
    "node": ("node", "run chosen nodes in this process, topics over Zenoh"),
    "replay": ("replay", "re-run chosen nodes on the inputs recorded in a bag"),
    "report": ("report", "draw a recorded run (map, paths, trajectory, speeds) as PNG"),
    "bag": ("bag", "inspect a recorded bag, or repair one whose recorder was killed"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own exit status is already 2; keep its message
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="optctl", description="optctl: an optimization-centric "
                     "mobile-robot navigation stack")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (module, summary) in COMMANDS.items():
        command = sub.add_parser(name, help=summary, description=summary)
        command.set_defaults(_module=module)
        _load(module).add_arguments(command)
    return parser


def _load(module: str):
    return importlib.import_module(f"optctl.app.commands.{module}")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(_load(args._module).main(args) or 0)
    except UserError as problem:
        print(f"optctl {args.command}: {problem}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"optctl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
