"""The ``optctl`` command line: one module per command in :mod:`optctl.commands`.

Each command module has ``add_arguments(parser)`` and ``main(args) -> int`` and is imported
only when it is the one asked for, so ``optctl --help`` and quick commands start fast. A
:class:`~optctl.errors.UserError` becomes one line on stderr and exit status 2. A reader
that stops early (``optctl config | head -3``) ends the command quietly with status 141,
as ``cat`` and other tools killed by SIGPIPE do (128 + 13), so ``set -o pipefail`` sees
what it sees for them.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import logging
import os
import sys

from optctl.core.errors import UserError

#: exit status when the reader of standard output has gone (128 + SIGPIPE, as a shell
#: reports a tool that SIGPIPE ended)
BROKEN_PIPE_STATUS = 141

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
    "warmup": ("warmup", "compile the numba kernels now (~1 min, once) rather than in the "
               "first run"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own exit status is already 2; keep its message
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="optctl", description="optctl: an optimization-centric "
                     "mobile-robot navigation stack")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (module, summary) in COMMANDS.items():
        command = sub.add_parser(name, help=summary, description=summary)
        command.set_defaults(_module=module)
        _load(module).add_arguments(command)
    return parser


def _version() -> str:
    try:
        return importlib.metadata.version("optctl")
    except importlib.metadata.PackageNotFoundError:  # a source tree that is not installed
        return "unknown (not installed)"


def _stdout_gone() -> int:
    """The reader of stdout closed it: point stdout at devnull so the interpreter's final
    flush cannot raise again, and exit quietly (the standard recipe in Python's docs)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout has no file descriptor (captured by a test)
        pass
    return BROKEN_PIPE_STATUS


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
        status = int(_load(args._module).main(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, not in the interpreter's exit
        return status
    except BrokenPipeError:
        return _stdout_gone()
    except UserError as problem:
        print(f"optctl {args.command}: {problem}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"optctl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
