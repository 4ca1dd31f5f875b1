"""``optctl bag info BAG`` and ``optctl bag repair BAG [--out DIR]``: inspect and recover bags.

``info`` prints what ``ros2 bag info`` prints (files, size, storage id, duration, start and
end, messages, and per topic its type, count and serialization format) plus the chunk
compression, each topic's mean rate and how the maps are kept. optctl stamps messages on
the run's clock, which starts at zero with the run (simulated seconds in simulation), so
start and end are printed as seconds on that clock, with the wall-clock date the recording
began beside them; stamps that are real dates (from another recorder) print as dates.
It reads the bag's index when it was closed properly; when it was not (the recorder
was killed: no ``metadata.yaml``, no MCAP summary) it scans the file and says how much a
repair would recover. ``repair`` writes the complete part of a damaged bag to a new bag
folder that rosbags, ``ros2 bag`` and MCAP readers open; the damaged bag is left as it is.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

from optctl.core.errors import FormatError
from optctl.core.output import emit, table
from robot_io.bag_repair import repair_bag, scan_mcap
from robot_io.recording import bag_summary


def add_arguments(parser) -> None:
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    info = actions.add_parser("info", help="what a bag holds, as `ros2 bag info` says it: "
                              "size, storage, compression, time span, and per topic its "
                              "type, count and rate")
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


#: stamps below this (2001-09-09) are on a run's clock, not dates
_EPOCH_DATES_FROM_S = 1e9
_CLOCKS = {"simulated": "simulated clock", "wall": "run clock (wall time since the start)"}


def _size(size: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.1f} {unit}" if unit != "B" else f"{size} B"
        size /= 1024
    return f"{size} B"


def _when(seconds: float, clock: str) -> str:
    if seconds >= _EPOCH_DATES_FROM_S:
        date = datetime.fromtimestamp(seconds, UTC)
        return f"{date:%b %d %Y %H:%M:%S}.{int(seconds % 1 * 1e9):09d} UTC ({seconds:.9f})"
    return f"{seconds:.9f} s on the {_CLOCKS.get(clock, 'run clock (seconds since its start)')}"


def info_text(bag: str, figures: dict, state: str) -> str:
    """``ros2 bag info``'s layout, with compression, rates and the recorder's notes."""
    if "storage_id" not in figures:  # not closed: what a scan of the chunks found
        rows = {k: v for k, v in figures.items() if k not in ("topics", "types")}
        return (table(rows, title=f"bag {bag}: {state}") + "\n"
                + table(figures["topics"], title="messages per topic"))
    duration = figures["duration_s"]
    lines = [f"bag {bag}: {state}",
             f"Files:             {', '.join(figures['files'])}",
             f"Bag size:          {_size(figures['size_bytes'])}",
             f"Storage id:        {figures['storage_id']}",
             f"Compression:       {figures['compression']} (MCAP chunks)",
             f"Duration:          {duration:.9f}s",
             f"Start:             {_when(figures['start_s'], figures['clock'])}",
             f"End:               {_when(figures['end_s'], figures['clock'])}"]
    if figures.get("recorded_at"):
        lines.append(f"Recorded at:       {figures['recorded_at']} (wall clock, recording "
                     "start)")
    lines += [f"Maps:              {figures['maps']}",
              f"Messages:          {figures['messages']}"]
    names = figures["names"]  # as recorded: /camera/image/compressed for camera/image
    width = max((len(name) for name in names.values()), default=0) + 1
    for i, (topic, count) in enumerate(sorted(figures["topics"].items(),
                                              key=lambda item: names[item[0]])):
        lines.append(f"{'Topic information: ' if i == 0 else ' ' * 19}"
                     f"Topic: {names[topic]:<{width}}"
                     f"| Type: {figures['types'][topic]} | Count: {count} | "
                     f"Rate: {figures['rates_hz'][topic]:.2f} Hz | "
                     f"Serialization Format: {figures['formats'][topic]}")
    return "\n".join(lines)


def main(args) -> int:
    if args.action == "info":
        figures, state = _info(args.bag)
        if "storage_id" in figures:
            duration = figures["duration_s"]
            figures["rates_hz"] = {t: (count / duration if duration > 0 else 0.0)
                                   for t, count in figures["topics"].items()}
            path = Path(args.bag)
            figures["files"] = ([f.name for f in sorted(path.glob("*.mcap"))] if path.is_dir()
                                else [path.name])
        emit(figures, args.json, text=info_text(args.bag, figures, state))
        return 0

    figures = repair_bag(args.bag, args.out)
    rows = {k: v for k, v in figures.items() if k != "topics"}
    emit(figures, args.json, text=table(rows, title=f"bag repair: {figures['written']} "
                                        f"messages recovered into {figures['out']}"))
    return 0
