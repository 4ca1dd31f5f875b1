"""Recovering a rosbag2 MCAP bag whose recorder died before closing it (SIGKILL, a crash).

What rosbags' MCAP writer leaves on disk when killed: the MCAP header, then every chunk it
had closed (each a complete Chunk record followed by its MessageIndex records; schemas and
channels live inside the chunk where they first appeared), possibly the start of one more
record cut short. The open chunk, the summary section, the footer and ``metadata.yaml`` are
only written at close, so neither rosbags nor an indexed MCAP reader opens the bag.

:func:`scan_mcap` reads such a file front to back with the ``mcap`` package's stream
reader (no summary needed) and keeps every record up to the first incomplete or corrupt
one (chunks compressed with zstd or lz4 are decompressed and checked against their CRC);
:func:`repair_bag` writes those messages, in their original order and byte for byte, to a
new rosbag2 bag (rosbags' writer: a valid MCAP with summary and footer, plus the
``metadata.yaml`` rosbags reads) whose chunks are compressed as the damaged bag's were.
The damaged bag is never modified.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.metadata import parse_qos

from optctl.core.errors import FormatError, UserError
from robot_io import ros
from robot_io.recording import set_chunk_compression

#: the type hash rosbag2 wants for a type our typestore does not know (none of ours)
UNKNOWN_HASH = "RIHS01_" + "0" * 64


@dataclass
class Recovered:
    """What the complete part of an MCAP file holds, in file order."""

    file: Path
    size_bytes: int
    schemas: dict  # id -> mcap Schema
    channels: dict  # id -> mcap Channel
    messages: list = field(default_factory=list)  # mcap Message records
    chunks: int = 0
    compressions: Counter = field(default_factory=Counter)  # chunk compression -> chunks
    complete: bool = False  # the footer was reached: nothing was lost
    good_bytes: int = 0  # end of the last complete record
    stop_reason: str = ""

    def summary(self) -> dict:
        counts = Counter(self.channels[m.channel_id].topic.lstrip("/")
                         for m in self.messages)
        stamps = [m.log_time for m in self.messages]
        return {"file": str(self.file), "complete": self.complete,
                "messages": len(self.messages), "chunks": self.chunks,
                "start_s": min(stamps) * 1e-9 if stamps else None,
                "end_s": max(stamps) * 1e-9 if stamps else None,
                "bytes": self.size_bytes, "bytes_lost": self.size_bytes - self.good_bytes,
                "stop_reason": self.stop_reason, "topics": dict(sorted(counts.items())),
                "types": {channel.topic.lstrip("/"): self.schemas[channel.schema_id].name
                          for channel in self.channels.values()
                          if channel.schema_id in self.schemas},
                "compression": self.compression}

    @property
    def compression(self) -> str:
        """The chunks' compression ("none", "zstd", "lz4"; several joined by commas)."""
        return ",".join(sorted(name or "none" for name in self.compressions)) or "none"


def mcap_file(path: str | Path) -> Path:
    """The MCAP file of a bag folder (or the file itself)."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"bag {path} does not exist")
    if path.is_file():
        return path
    files = sorted(path.glob("*.mcap"))
    if len(files) != 1:
        raise FormatError(f"expected one .mcap file in the bag folder, found {len(files)}",
                          str(path))
    return files[0]


class _Counting:
    """A file wrapper that knows how far the reader got (the stream reader does not say)."""

    def __init__(self, stream):
        self.stream = stream
        self.position = 0

    def read(self, size: int = -1) -> bytes:
        data = self.stream.read(size)
        self.position += len(data)
        return data


def scan_mcap(path: str | Path) -> Recovered:
    """Every schema, channel and message up to the first incomplete or corrupt record."""
    file = mcap_file(path)
    result = Recovered(file, file.stat().st_size, {}, {})
    with file.open("rb") as raw:
        stream = _Counting(raw)
        reader = StreamReader(stream, emit_chunks=True, validate_crcs=True,
                              record_size_limit=result.size_bytes)
        try:
            for record in reader.records:
                # a record cut short raises before it is yielded, so a record here is whole
                inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) \
                    else [record]
                for item in inner:
                    if isinstance(item, Schema):
                        result.schemas[item.id] = item
                    elif isinstance(item, Channel):
                        result.channels[item.id] = item
                    elif isinstance(item, Message):
                        if item.channel_id not in result.channels:
                            raise FormatError(f"message on undeclared channel {item.channel_id}")
                        result.messages.append(item)
                if isinstance(record, Chunk):
                    result.chunks += 1
                    result.compressions[record.compression] += 1
                result.good_bytes = stream.position
                if isinstance(record, Footer):
                    result.complete = True
        except Exception as problem:  # the first record that is not whole and sound ends it:
            # mcap's EndOfFile/InvalidMagic/CRC errors, struct or zstd errors on garbage
            result.stop_reason = f"{type(problem).__name__}: {problem}".rstrip(": ")
    if not result.channels and not result.messages and result.good_bytes == 0:
        raise FormatError(f"not an MCAP file ({result.stop_reason})", str(file))
    return result


def _qos(channel) -> list:
    """The offered QoS profiles a rosbag2 channel's metadata records ([] if none or bad)."""
    try:
        return parse_qos(channel.metadata.get("offered_qos_profiles", ""))
    except (ReaderError, KeyError, TypeError, ValueError):
        return []


def repair_bag(path: str | Path, out: str | Path | None = None) -> dict:
    """Write the recoverable messages of bag ``path`` to a new bag folder ``out``.

    Default ``out``: ``<bag>-repaired`` beside the bag. Returns what was recovered.
    """
    source = Path(path)
    recovered = scan_mcap(source)
    folder = source if source.is_dir() else source.parent
    target = Path(out) if out is not None else folder.with_name(folder.name + "-repaired")
    if target.exists():
        raise UserError(f"{target} exists; choose another --out or remove it")
    store = ros.typestore()
    writer = Writer(target, version=8, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        if recovered.compressions:  # as the damaged bag's chunks (the most used, if mixed)
            name = recovered.compressions.most_common(1)[0][0] or "none"
            set_chunk_compression(writer, name if name in ("zstd", "lz4") else "none")
        connections = {}
        for channel_id, channel in sorted(recovered.channels.items()):
            schema = recovered.schemas.get(channel.schema_id)
            if schema is None:
                continue  # a channel without its schema cannot be described in rosbag2
            msgtype = schema.name
            rihs01 = store.hash_rihs01(msgtype) if msgtype in store.types else UNKNOWN_HASH
            connections[channel_id] = writer.add_connection(
                channel.topic, msgtype, msgdef=schema.data.decode(), rihs01=rihs01,
                serialization_format=channel.message_encoding or "cdr",
                offered_qos_profiles=_qos(channel))
        written = 0
        for message in recovered.messages:
            connection = connections.get(message.channel_id)
            if connection is not None:
                writer.write(connection, message.log_time, message.data)
                written += 1
    finally:
        writer.close()
    figures = recovered.summary()
    figures.update(out=str(target), written=written)
    return figures
