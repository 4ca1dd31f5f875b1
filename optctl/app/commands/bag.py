"""``optctl bag info BAG`` and ``optctl bag repair BAG [--out DIR]``: inspect and recover bags.

``info`` reads the bag's index when it was closed properly; when it was not (the recorder
was killed: no ``metadata.yaml``, no MCAP summary) it scans the file and says how much a
repair would recover. ``repair`` writes the complete part of a damaged bag to a new bag
folder that rosbags, ``ros2 bag`` and MCAP readers open; the damaged bag is left as it is.
"""

from __future__ import annotations

from pathlib import Path

from optctl.core.errors import FormatError
from optctl.core.output import emit, table
from robot_io.bag_repair import repair_bag, scan_mcap
from robot_io.recording import bag_summary


def add_arguments(parser) -> None:
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    info = actions.add_parser("info", help="message counts and time span of a bag")
    info.add_argument("bag", help="a rosbag2 folder (or its .mcap file)")
    info.add_argument("--json", action="store_true")
    repair = actions.add_parser("repair", help="recover the complete chunks of a bag whose "
                                "recorder was killed into a new bag")
    repair.add_argument("bag", help="a rosbag2 folder (or its .mcap file)")
    repair.add_argument("--out", help="new bag folder (default: BAG-repaired)")
    repair.add_argument("--json", action="store_true")


def _info(bag: str) -> tuple[dict, str]:
    path = Path(bag)
    if path.is_dir() and (path / "metadata.yaml").is_file():
        try:
            figures = bag_summary(path)
            figures["complete"] = True
            return figures, "closed cleanly"
        except FormatError:
            pass  # metadata present but the file is damaged: scan it
    figures = scan_mcap(path).summary()
    state = "closed cleanly" if figures["complete"] else \
        "not closed (recorder killed?): `optctl bag repair` recovers the messages below"
    return figures, state


def main(args) -> int:
    if args.action == "info":
        figures, state = _info(args.bag)
        rows = {k: v for k, v in figures.items() if k not in ("topics", "types")}
        text = table(rows, title=f"bag {args.bag}: {state}")
        text += "\n" + table(figures["topics"], title="messages per topic")
        emit(figures, args.json, text=text)
        return 0

    figures = repair_bag(args.bag, args.out)
    rows = {k: v for k, v in figures.items() if k != "topics"}
    emit(figures, args.json, text=table(rows, title=f"bag repair: {figures['written']} "
                                        f"messages recovered into {figures['out']}"))
    return 0
