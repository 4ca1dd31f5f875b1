"""Run every benchmark: ``python -m benchmarks [--json] [NAME ...]``.

Each ``benchmarks/bench_<area>.py`` module's ``main(argv) -> dict`` prints its own table;
with ``--json`` the last line is one JSON object keyed by bench name (``sim``, ...). Names
given on the command line run only those benchmarks.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from pathlib import Path

from optctl.core.output import emit


def discover() -> list[str]:
    here = Path(__file__).resolve().parent
    return sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules([str(here)])
                  if m.name.startswith("bench_"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("--json", action="store_true", help="print one JSON line last")
    parser.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    args = parser.parse_args(argv)
    names = discover()
    unknown = sorted(set(args.names) - set(names))
    if unknown:
        parser.error(f"unknown benchmark(s) {', '.join(unknown)}; known: {', '.join(names)}")
    results: dict[str, dict] = {}
    for name in args.names or names:
        print(f"== bench_{name}", flush=True)
        module = importlib.import_module(f"benchmarks.bench_{name}")
        results[name] = module.main([])
        print(flush=True)
    emit(results, args.json, text="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
