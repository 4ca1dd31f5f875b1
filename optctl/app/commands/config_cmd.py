"""``optctl config [FILE]``: print the defaults, or check a file and print what it yields."""

from __future__ import annotations

from optctl.app.registry import load_config
from optctl.core.config import dump, to_plain
from optctl.core.output import emit


def add_arguments(parser) -> None:
    parser.add_argument("file", nargs="?", help="a YAML config to validate (default: none)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def main(args) -> int:
    config = load_config(args.file)
    emit(to_plain(config), args.json, text="" if args.json else dump(config).rstrip())
    return 0
