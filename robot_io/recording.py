"""Recording every topic to a rosbag2 bag with MCAP storage, and reading bags back.

The recorder taps the bus, converts each message once at the edge (:mod:`robot_io.ros`) and
writes CDR, so ``ros2 bag``, Foxglove, Rerun and plain MCAP readers open what optctl
produces. Topic names get the ROS leading slash (``scan`` -> ``/scan``).

Durability: rosbags keeps the open MCAP chunk (up to 1 MiB) in memory and writes the
summary and ``metadata.yaml`` only at close. The recorder closes the chunk and flushes the
file at least every ``FLUSH_S`` of message time or of wall time, so a process killed outright
(SIGKILL, power cut of the process) loses at most that much; ``optctl bag repair`` rebuilds
a readable bag from the complete chunks left on disk. SIGINT/SIGTERM are held off while a
message or the summary is being written, so an interrupt never leaves half a record.

Size: MCAP chunks are compressed (zstd by default; lz4 or none on request), and a C-space
map whose ``<map>/updates`` tiles are recorded too is kept as a *keyframe* stream instead of
a full grid at every publication: the first grid (and any grid whose size, origin or
resolution changed) is written whole; every later full grid is written as the tiles that
differ from the map rebuilt so far (the first grid with every recorded tile patched in),
stamped with the grid's stamp on ``<map>/updates``, closed by an empty (0 x 0)
OccupancyGridUpdate, the keyframe mark. A reader that patches every tile into the last full
grid holds, at each mark, exactly the grid the mapper published (:func:`live_messages`
gives the messages as the bus carried them: the rebuilt grids at the marks, the mapper's own
tiles between). ``full_maps=True`` records every full grid instead.
"""

from __future__ import annotations

import re
import shutil
import signal
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import lz4.frame
import numpy as np
import yaml
import zstandard
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from optctl.core.bus import Bus
from optctl.core.errors import FormatError, UserError
from optctl.core.messages import CSpaceGrid, CSpaceTile, Image
from robot_io import ros

#: a chunk is closed and flushed to disk at least this often (message stamps or wall clock)
FLUSH_S = 0.5
#: MCAP chunk compressions (the name in the chunk header -> compressor); "" is none
COMPRESSIONS = {"zstd": "zstd", "lz4": "lz4", "none": ""}
_COMPRESSORS = {"zstd": zstandard.ZstdCompressor(level=3).compress,
                "lz4": lz4.frame.compress, "": lambda data: data}
#: the suffix of a map's tile topic, and the side of the blocks a keyframe's diff is cut in
UPDATES_SUFFIX = "/updates"
DIFF_BLOCK = 32
_HELD_SIGNALS = {signal.SIGINT, signal.SIGTERM}


_writing = threading.local()  # depth of bag writes in progress in this thread
_deferred: list[int] = []  # signals that arrived during a write in the main thread


def interrupt_handler(signum, frame) -> None:
    """SIGINT/SIGTERM -> KeyboardInterrupt, but never in the middle of a bag write: one
    that arrives there is raised when the write ends (``optctl run`` installs this)."""
    if getattr(_writing, "depth", 0):
        _deferred.append(signum)
        return
    raise KeyboardInterrupt


class _SignalsHeld:
    """A bag write that an interrupt must not split. Python runs signal handlers in the
    main thread whichever thread the OS picked, so blocking the signals here covers the
    default handler of a single-threaded program and :func:`interrupt_handler` covers
    the rest (Zenoh's and Foxglove's own threads)."""

    def __enter__(self):
        self._old = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD_SIGNALS)
        _writing.depth = getattr(_writing, "depth", 0) + 1

    def __exit__(self, kind, *exc):
        _writing.depth -= 1
        signal.pthread_sigmask(signal.SIG_SETMASK, self._old)
        if not _writing.depth and _deferred:
            _deferred.clear()
            if kind is None:
                raise KeyboardInterrupt


def ros_topic(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


def set_chunk_compression(writer: Writer, compression: str) -> str:
    """Make an open rosbags writer compress its MCAP chunks with ``compression`` (a name of
    :data:`COMPRESSIONS`); returns the name the chunk headers carry ("" for none). rosbags
    itself only knows zstd (as "storage" compression), so the writer's chunk compressor
    is set here for every choice."""
    if compression not in COMPRESSIONS:
        raise UserError(f"compression {compression!r}: choose one of "
                        f"{', '.join(COMPRESSIONS)}")
    storage = writer.storage  # rosbags' McapWriter: compression is its chunk's own
    storage.compression = COMPRESSIONS[compression]
    storage.compressor = _COMPRESSORS[storage.compression]
    return storage.compression


def _patterns(expressions: Sequence[str], option: str) -> list[re.Pattern]:
    patterns = []
    for expression in expressions:
        try:
            patterns.append(re.compile(expression))
        except re.error as problem:
            raise UserError(f"{option} {expression!r}: not a regular expression "
                            f"({problem})") from None
    return patterns


class TopicFilter:
    """Which bus topics a recording keeps: those an ``include`` expression matches (all when
    there is none) and no ``exclude`` expression matches. An expression must match a whole
    name, with or without the leading slash (``/scan`` and ``scan`` both name ``scan``);
    an image topic also answers to the name it is recorded under (``camera/image/compressed``).
    """

    def __init__(self, include: Sequence[str] = (), exclude: Sequence[str] = ()):
        self.include = _patterns(include, "--topics")
        self.exclude = _patterns(exclude, "--exclude")
        self._memo: dict[str, bool] = {}

    def __call__(self, topic: str, recorded_as: str | None = None) -> bool:
        """Whether bus ``topic`` (recorded under the name ``recorded_as``) is kept."""
        key = (topic, recorded_as)
        kept = self._memo.get(key)
        if kept is None:
            names = {topic.lstrip("/"), ros_topic(topic)}
            if recorded_as:
                names |= {recorded_as.lstrip("/"), ros_topic(recorded_as)}

            def hit(patterns) -> bool:
                return any(p.fullmatch(n) for p in patterns for n in names)

            kept = (not self.include or hit(self.include)) and not hit(self.exclude)
            self._memo[key] = kept
        return kept


def _same_frame(a: CSpaceGrid, b: CSpaceGrid) -> bool:
    return (a.cells.shape == b.cells.shape and a.resolution_m == b.resolution_m
            and a.origin_x == b.origin_x and a.origin_y == b.origin_y)


class MapReplica:
    """One map as a consumer of its full grids and tiles holds it: the last full grid with
    every tile since patched in (in place: a tile costs its own cells, not the grid's). A
    tile that does not fit the grid, or comes before any grid, is ignored, as
    :class:`perception.cspace_input.CSpaceInput` refuses it."""

    def __init__(self):
        self.base: CSpaceGrid | None = None
        self.cells: np.ndarray | None = None
        self.stamp = 0.0

    def full(self, grid: CSpaceGrid) -> None:
        self.base, self.cells, self.stamp = grid, np.array(grid.cells), grid.stamp

    def patch(self, tile: CSpaceTile) -> bool:
        if self.cells is None or tile.cells.ndim != 2:
            return False
        th, tw = tile.cells.shape
        height, width = self.cells.shape
        if not (0 <= tile.row <= height - th and 0 <= tile.col <= width - tw):
            return False
        self.cells[tile.row:tile.row + th, tile.col:tile.col + tw] = tile.cells
        self.stamp = max(self.stamp, tile.stamp)
        return True

    def apply(self, message) -> None:
        """A full grid replaces the map, a tile is patched in."""
        if isinstance(message, CSpaceGrid):
            self.full(message)
        elif isinstance(message, CSpaceTile):
            self.patch(message)

    def grid(self, stamp: float | None = None) -> CSpaceGrid | None:
        """The map now (a new message; ``stamp`` default: the newest grid's or tile's)."""
        if self.base is None:
            return None
        return replace(self.base, stamp=self.stamp if stamp is None else stamp,
                       cells=self.cells)


def is_keyframe_mark(tile: CSpaceTile) -> bool:
    return tile.cells.size == 0


def diff_tiles(old: np.ndarray, new: np.ndarray, stamp: float, block: int = DIFF_BLOCK,
               source: str = "") -> list[CSpaceTile]:
    """Tiles of ``new`` covering every cell that differs from ``old`` (same shape): the
    changed ``block`` x ``block`` blocks, one tile per run of them along a block row."""
    changed = old != new
    if not changed.any():
        return []
    height, width = changed.shape
    rows, cols = -(-height // block), -(-width // block)
    padded = np.zeros((rows * block, cols * block), bool)
    padded[:height, :width] = changed
    blocks = padded.reshape(rows, block, cols, block).any(axis=(1, 3))
    tiles = []
    for block_row in np.flatnonzero(blocks.any(axis=1)):
        marked = np.flatnonzero(blocks[block_row])
        breaks = np.flatnonzero(np.diff(marked) > 1)
        for first, last in zip(np.r_[marked[0], marked[breaks + 1]],
                               np.r_[marked[breaks], marked[-1]], strict=True):
            r0, c0 = int(block_row) * block, int(first) * block
            tiles.append(CSpaceTile(stamp, c0, r0, new[r0:r0 + block, c0:(last + 1) * block],
                                    source=source))
    return tiles


#: the metadata key of the run's configuration
CONFIG_KEY = "optctl.config"


class BagRecorder:
    """Writes every message published on a bus (or the chosen topics) to a bag folder."""

    def __init__(self, path: str | Path, topics: Iterable[str] | None = None,
                 overwrite: bool = False, compress_images: bool = True, *,
                 include: Sequence[str] = (), exclude: Sequence[str] = (),
                 compression: str = "zstd", full_maps: bool = False,
                 clock: str = "simulated", config_yaml: str | None = None):
        """Images go to ``<topic>/compressed`` as sensor_msgs/CompressedImage unless
        ``compress_images`` is False (raw frames are ~1 MB each: most of a bag).

        ``topics``: exactly these bus topics; ``include``/``exclude``: regular expressions
        (:class:`TopicFilter`). ``compression``: of the MCAP chunks (zstd, lz4, none).
        ``full_maps``: every full C-space grid, not keyframes and tiles (module docstring).
        ``clock``: what the stamps count, for ``bag info`` ("simulated": simulated seconds
        since the run started; "wall": wall-clock seconds since the run started).
        ``config_yaml``: the run's whole configuration, kept in the bag's metadata
        (``optctl.config``) so a report draws the limits the run had."""
        self.path = Path(path)
        if compression not in COMPRESSIONS:
            raise UserError(f"compression {compression!r}: choose one of "
                            f"{', '.join(COMPRESSIONS)}")
        self.select = TopicFilter(include, exclude)
        if self.path.exists():
            if not overwrite:
                raise UserError(f"{self.path} exists; choose another name or remove it")
            shutil.rmtree(self.path) if self.path.is_dir() else self.path.unlink()
        self.topics = None if topics is None else {t.lstrip("/") for t in topics}
        self.compress_images = compress_images
        self.full_maps = full_maps
        self._writer = Writer(self.path, version=8, storage_plugin=StoragePlugin.MCAP)
        self._writer.set_custom_data("optctl.clock", clock)
        self._writer.set_custom_data("optctl.recorded_at", datetime.now(UTC).isoformat(
            timespec="seconds"))
        self._writer.set_custom_data("optctl.maps", "full" if full_maps else "keyframes")
        if config_yaml is not None:
            self._writer.set_custom_data(CONFIG_KEY, config_yaml)
        self._writer.open()
        self.compression = set_chunk_compression(self._writer, compression)
        self._connections: dict[tuple[str, str], Any] = {}
        self.counts: dict[str, int] = {}
        self.skipped: dict[str, int] = {}
        self._maps: dict[str, MapReplica] = {}  # map topic -> the map the bag holds
        self._closed = False
        self._lock = threading.Lock()  # real-time executor: nodes publish from threads
        self._chunk_stamp_ns: int | None = None
        self._chunk_wall = time.monotonic()

    def attach(self, bus: Bus) -> BagRecorder:
        bus.tap(self.write)
        return self

    def wanted(self, topic: str, message: Any = None) -> bool:
        """Whether bus ``topic`` is recorded (``message``: one of its, for an image's name)."""
        recorded_as = (topic + ros.COMPRESSED_SUFFIX
                       if isinstance(message, Image) and self.compress_images else None)
        return (self.topics is None or topic in self.topics) and self.select(topic,
                                                                             recorded_as)

    def _keyframes(self, topic: str) -> bool:
        """Whether map ``topic`` is recorded as keyframes (its tiles are recorded too)."""
        return not self.full_maps and self.wanted(topic + UPDATES_SUFFIX)

    def write(self, topic: str, message: Any) -> None:
        if self._closed or not self.wanted(topic, message):
            return
        if type(message) not in ros.CONVERSIONS:
            self.skipped[topic] = self.skipped.get(topic, 0) + 1
            return
        if isinstance(message, CSpaceGrid) and self._keyframes(topic):
            with self._lock:
                replica = self._maps.setdefault(topic, MapReplica())
                if replica.base is not None and _same_frame(replica.base, message):
                    tiles = diff_tiles(replica.cells, message.cells, message.stamp,
                                       source=message.source)
                    replica.full(message)
                else:
                    tiles = None
                    replica.full(message)
            if tiles is not None:  # a keyframe: the changed cells and the mark
                mark = CSpaceTile(message.stamp, 0, 0, np.zeros((0, 0), np.int8),
                                  source=message.source)
                with _SignalsHeld():  # a keyframe is not split by an interrupt either
                    for tile in [*tiles, mark]:
                        self._write(topic + UPDATES_SUFFIX, tile)
                return
        elif isinstance(message, CSpaceTile) and topic.endswith(UPDATES_SUFFIX):
            with self._lock:
                replica = self._maps.get(topic[: -len(UPDATES_SUFFIX)])
                if replica is not None:
                    replica.patch(message)
        self._write(topic, message)

    def _write(self, topic: str, message: Any) -> None:
        if isinstance(message, Image) and self.compress_images:
            topic += ros.COMPRESSED_SUFFIX
            ros_type, data = ros.serialize_compressed(message)
        else:
            ros_type, data = ros.serialize(message)
        stamp_ns = max(0, int(round(getattr(message, "stamp", 0.0) * 1e9)))
        with self._lock, _SignalsHeld():
            if self._closed:
                return
            key = (topic, ros_type)
            connection = self._connections.get(key)
            if connection is None:
                connection = self._writer.add_connection(ros_topic(topic), ros_type,
                                                         typestore=ros.typestore())
                self._connections[key] = connection
            self._writer.write(connection, stamp_ns, data)
            self.counts[topic] = self.counts.get(topic, 0) + 1
            if self._chunk_stamp_ns is None:
                self._chunk_stamp_ns = stamp_ns
            if (abs(stamp_ns - self._chunk_stamp_ns) >= FLUSH_S * 1e9
                    or time.monotonic() - self._chunk_wall >= FLUSH_S):
                self.flush()

    def flush(self) -> None:
        """Write the open chunk and push the file to the OS (survives the process dying)."""
        storage = self._writer.storage  # rosbags' McapWriter: the chunk is its own
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()
        self._chunk_stamp_ns = None
        self._chunk_wall = time.monotonic()

    def close(self) -> None:
        with self._lock, _SignalsHeld():
            if not self._closed:
                self._closed = True
                self._writer.close()

    def __enter__(self) -> BagRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def local_topic(topic: str, msgtype: str) -> str:
    """The topic optctl's nodes use for a bag topic: no slash, and an image recorded on
    ``<topic>/compressed`` is read back on ``<topic>``."""
    topic = topic.lstrip("/")
    if msgtype == ros.COMPRESSED_IMAGE.ros_type and topic.endswith(ros.COMPRESSED_SUFFIX):
        topic = topic[: -len(ros.COMPRESSED_SUFFIX)]
    return topic


def _definition(connection) -> str | None:
    """The message definition a bag carries for a connection (None if it has none)."""
    msgdef = getattr(connection, "msgdef", None)
    text = getattr(msgdef, "data", msgdef)
    return text if isinstance(text, str) and text else None


def read_bag(path: str | Path, topics: Iterable[str] | None = None
             ) -> Iterator[tuple[str, float, Any]]:
    """(topic without slash, stamp in s, optctl message) in time order."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"bag {path} does not exist")
    wanted = None if topics is None else {t.lstrip("/") for t in topics}
    try:
        reader = Reader(path)
        reader.open()
    except Exception as problem:
        raise FormatError(f"cannot open bag: {problem}", str(path)) from None
    try:
        connections = [c for c in reader.connections
                       if wanted is None or local_topic(c.topic, c.msgtype) in wanted]
        for connection, timestamp, data in reader.messages(connections=connections):
            topic = local_topic(connection.topic, connection.msgtype)
            kind = ros.kind_for(topic, connection.msgtype)
            if kind is None:
                continue
            stamp = timestamp / 1e9
            yield topic, stamp, ros.deserialize(bytes(data), connection.msgtype, kind, stamp,
                                                msgdef=_definition(connection))
    except FormatError:
        raise
    except Exception as problem:
        raise FormatError(f"bag is damaged or truncated: {problem}", str(path)) from None
    finally:
        reader.close()


def live_messages(path: str | Path, topics: Iterable[str] | None = None
                  ) -> Iterator[tuple[str, float, Any]]:
    """(topic, stamp, message) in time order as the bus carried them when the bag was
    recorded: a map recorded as keyframes (module docstring) comes back as the full grid
    the mapper published at every keyframe mark (rebuilt from the last full grid and the
    tiles since), its ``/updates`` as the mapper's own tiles (the keyframes' diff tiles and
    marks are the recorder's and are not given). Any other topic is :func:`read_bag`'s."""
    wanted = None if topics is None else {t.lstrip("/") for t in topics}
    reading = None if wanted is None else wanted | {
        name for t in wanted for base in [t.removesuffix(UPDATES_SUFFIX)]
        for name in (base, base + UPDATES_SUFFIX)}
    replicas: dict[str, MapReplica] = {}
    held: dict[str, list[CSpaceTile]] = {}  # map topic -> its tiles of one stamp, not given

    def want(topic: str) -> bool:
        return wanted is None or topic in wanted

    def release(base: str):
        """Give the held tiles as the mapper's own (no mark followed them)."""
        for tile in held.pop(base, ()):
            replicas.setdefault(base, MapReplica()).patch(tile)
            if want(base + UPDATES_SUFFIX):
                yield base + UPDATES_SUFFIX, tile.stamp, tile

    for topic, stamp, message in read_bag(path, reading):
        for base in [b for b, tiles in held.items() if tiles[0].stamp < stamp]:
            yield from release(base)
        if isinstance(message, CSpaceTile) and topic.endswith(UPDATES_SUFFIX):
            base = topic[: -len(UPDATES_SUFFIX)]
            if is_keyframe_mark(message):  # the tiles held are this keyframe's diff
                replica = replicas.setdefault(base, MapReplica())
                for tile in held.pop(base, ()):
                    replica.patch(tile)
                grid = replica.grid(stamp)
                if grid is not None and want(base):
                    yield base, stamp, grid
                continue
            if held.get(base) and held[base][0].stamp != message.stamp:
                yield from release(base)
            held.setdefault(base, []).append(message)
            continue
        if isinstance(message, CSpaceGrid):
            yield from release(topic)
            replicas.setdefault(topic, MapReplica()).full(message)
        if want(topic):
            yield topic, stamp, message
    for base in list(held):
        yield from release(base)


def final_maps(path: str | Path, topics: Iterable[str] | None = None) -> dict[str, CSpaceGrid]:
    """Each map of the bag as it stood at the bag's end: its last full grid with every tile
    recorded after it patched in (stamped with the newest of them)."""
    replicas: dict[str, MapReplica] = {}
    for topic, _, message in live_messages(path, topics):
        if isinstance(message, CSpaceGrid | CSpaceTile):
            replicas.setdefault(topic.removesuffix(UPDATES_SUFFIX), MapReplica()).apply(message)
    return {topic: replica.grid() for topic, replica in replicas.items()
            if replica.base is not None}


def _chunk_compressions(file: Path) -> list[str]:
    """The compressions the chunk index of an MCAP file names ("none" for uncompressed)."""
    with file.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    names = {index.compression or "none" for index in (summary.chunk_indexes if summary
                                                        else [])}
    return sorted(names)


def _custom_data(folder: Path) -> dict:
    """What the recorder noted in ``metadata.yaml`` (rosbag2's ``custom_data``)."""
    metadata = folder / "metadata.yaml"
    if not metadata.is_file():
        return {}
    info = (yaml.safe_load(metadata.read_text()) or {}).get("rosbag2_bagfile_information", {})
    return info.get("custom_data") or {}


def recorded_config(path: str | Path) -> str | None:
    """The configuration YAML the run that wrote the bag had (None: not recorded, e.g. a
    bag of another recorder, or one whose metadata was lost and rebuilt)."""
    path = Path(path)
    try:
        return _custom_data(path if path.is_dir() else path.parent).get(CONFIG_KEY)
    except (OSError, yaml.YAMLError):
        return None


def bag_summary(path: str | Path) -> dict:
    """What ``ros2 bag info`` says of a closed bag, from its index and metadata (nothing
    decoded): message counts, types and serialization formats per topic, the time span,
    storage id, chunk compression, size, and what the recorder noted (its clock, when it
    started, how maps are kept)."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"bag {path} does not exist")
    try:
        with Reader(path) as reader:
            connections = list(reader.connections)
            topics = {local_topic(c.topic, c.msgtype): c.msgcount for c in connections}
            types = {local_topic(c.topic, c.msgtype): c.msgtype for c in connections}
            names = {local_topic(c.topic, c.msgtype): c.topic for c in connections}
            formats = {local_topic(c.topic, c.msgtype):
                       getattr(c.ext, "serialization_format", "cdr") for c in connections}
            start_ns, end_ns = reader.start_time, reader.end_time
            count = reader.message_count
        folder = path if path.is_dir() else path.parent
        files = sorted(folder.glob("*.mcap")) if path.is_dir() else [path]
        compression = [c for f in files for c in _chunk_compressions(f)]
        custom = _custom_data(folder)
    except Exception as problem:
        raise FormatError(f"cannot open bag: {problem}", str(path)) from None
    if count == 0:
        start_ns = end_ns = 0
    return {"topics": topics, "types": types, "formats": formats, "names": names,
            "start_s": start_ns / 1e9, "end_s": end_ns / 1e9,
            "duration_s": (end_ns - start_ns) / 1e9, "messages": count,
            "storage_id": "mcap", "compression": ",".join(sorted(set(compression))) or "none",
            "size_bytes": sum(f.stat().st_size for f in folder.iterdir() if f.is_file())
            if path.is_dir() else path.stat().st_size,
            "clock": custom.get("optctl.clock", "unknown"),
            "recorded_at": custom.get("optctl.recorded_at"),
            "maps": custom.get("optctl.maps", "full")}
