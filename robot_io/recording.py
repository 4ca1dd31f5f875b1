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
"""

from __future__ import annotations

import shutil
import signal
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from optctl.core.bus import Bus
from optctl.core.errors import FormatError, UserError
from optctl.core.messages import Image
from robot_io import ros

#: a chunk is closed and flushed to disk at least this often (message stamps or wall clock)
FLUSH_S = 0.5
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


class BagRecorder:
    """Writes every message published on a bus (or the chosen topics) to a bag folder."""

    def __init__(self, path: str | Path, topics: Iterable[str] | None = None,
                 overwrite: bool = False, compress_images: bool = True):
        """Images go to ``<topic>/compressed`` as sensor_msgs/CompressedImage unless
        ``compress_images`` is False (raw frames are ~1 MB each: most of a bag)."""
        self.path = Path(path)
        if self.path.exists():
            if not overwrite:
                raise UserError(f"{self.path} exists; choose another name or remove it")
            shutil.rmtree(self.path) if self.path.is_dir() else self.path.unlink()
        self.topics = None if topics is None else {t.lstrip("/") for t in topics}
        self.compress_images = compress_images
        self._writer = Writer(self.path, version=8, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[tuple[str, str], Any] = {}
        self.counts: dict[str, int] = {}
        self.skipped: dict[str, int] = {}
        self._closed = False
        self._lock = threading.Lock()  # real-time executor: nodes publish from threads
        self._chunk_stamp_ns: int | None = None
        self._chunk_wall = time.monotonic()

    def attach(self, bus: Bus) -> BagRecorder:
        bus.tap(self.write)
        return self

    def write(self, topic: str, message: Any) -> None:
        if self._closed or (self.topics is not None and topic not in self.topics):
            return
        if type(message) not in ros.CONVERSIONS:
            self.skipped[topic] = self.skipped.get(topic, 0) + 1
            return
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


def bag_summary(path: str | Path) -> dict:
    """Message counts per topic and the time span, from the bag's index (nothing decoded)."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"bag {path} does not exist")
    try:
        with Reader(path) as reader:
            topics = {local_topic(c.topic, c.msgtype): c.msgcount for c in reader.connections}
            types = {local_topic(c.topic, c.msgtype): c.msgtype for c in reader.connections}
            return {"topics": topics, "types": types, "start_s": reader.start_time * 1e-9,
                    "end_s": reader.end_time * 1e-9, "messages": reader.message_count}
    except Exception as problem:
        raise FormatError(f"cannot open bag: {problem}", str(path)) from None
