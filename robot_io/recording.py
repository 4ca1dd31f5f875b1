"""Recording every topic to a rosbag2 bag with MCAP storage, and reading bags back.

The recorder taps the bus, converts each message once at the edge (:mod:`robot_io.ros`) and
writes CDR, so ``ros2 bag``, Foxglove, Rerun and plain MCAP readers open what optctl
produces. Topic names get the ROS leading slash (``scan`` -> ``/scan``).
"""

from __future__ import annotations

import shutil
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from optctl.bus import Bus
from optctl.errors import FormatError, UserError
from robot_io import ros


def ros_topic(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


class BagRecorder:
    """Writes every message published on a bus (or the chosen topics) to a bag folder."""

    def __init__(self, path: str | Path, topics: Iterable[str] | None = None,
                 overwrite: bool = False):
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path = Path(path)
        if self.path.exists():
            if not overwrite:
                raise UserError(f"{self.path} exists; choose another name or remove it")
            shutil.rmtree(self.path) if self.path.is_dir() else self.path.unlink()
        self.topics = None if topics is None else {t.lstrip("/") for t in topics}
        self._writer = Writer(self.path, version=8, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[tuple[str, str], Any] = {}
        self.counts: dict[str, int] = {}
        self.skipped: dict[str, int] = {}
        self._closed = False

    def attach(self, bus: Bus) -> BagRecorder:
        bus.tap(self.write)
        return self

    def write(self, topic: str, message: Any) -> None:
        if self._closed or (self.topics is not None and topic not in self.topics):
            return
        if type(message) not in ros.CONVERSIONS:
            self.skipped[topic] = self.skipped.get(topic, 0) + 1
            return
        ros_type, data = ros.serialize(message)
        key = (topic, ros_type)
        connection = self._connections.get(key)
        if connection is None:
            connection = self._writer.add_connection(ros_topic(topic), ros_type,
                                                     typestore=ros.typestore())
            self._connections[key] = connection
        stamp_ns = max(0, int(round(getattr(message, "stamp", 0.0) * 1e9)))
        self._writer.write(connection, stamp_ns, data)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._writer.close()

    def __enter__(self) -> BagRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_bag(path: str | Path, topics: Iterable[str] | None = None
             ) -> Iterator[tuple[str, float, Any]]:
    """(topic without slash, stamp in s, optctl message) in time order."""
    from rosbags.rosbag2 import Reader

    path = Path(path)
    if not path.exists():
        raise UserError(f"bag {path} does not exist")
    wanted = None if topics is None else {ros_topic(t) for t in topics}
    try:
        reader = Reader(path)
        reader.open()
    except Exception as problem:
        raise FormatError(f"cannot open bag: {problem}", str(path)) from None
    try:
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for connection, timestamp, data in reader.messages(connections=connections):
            topic = connection.topic.lstrip("/")
            kind = ros.kind_for(topic, connection.msgtype)
            if kind is None:
                continue
            stamp = timestamp * 1e-9
            yield topic, stamp, ros.deserialize(bytes(data), connection.msgtype, kind, stamp)
    except FormatError:
        raise
    except Exception as problem:
        raise FormatError(f"bag is damaged or truncated: {problem}", str(path)) from None
    finally:
        reader.close()



def bag_summary(path: str | Path) -> dict:
    """Message counts per topic and the time span, from the bag's index (nothing decoded)."""
    from rosbags.rosbag2 import Reader

    path = Path(path)
    if not path.exists():
        raise UserError(f"bag {path} does not exist")
    try:
        with Reader(path) as reader:
            topics = {c.topic.lstrip("/"): c.msgcount for c in reader.connections}
            types = {c.topic.lstrip("/"): c.msgtype for c in reader.connections}
            return {"topics": topics, "types": types, "start_s": reader.start_time * 1e-9,
                    "end_s": reader.end_time * 1e-9, "messages": reader.message_count}
    except Exception as problem:
        raise FormatError(f"cannot open bag: {problem}", str(path)) from None
