"""Topics across processes and machines over Zenoh, as ROS 2 CDR.

A :class:`ZenohBridge` is an ordinary node: it forwards the local topics it is told to
export (key ``<prefix>/<topic>``, the ROS type name in the attachment) and republishes the
remote topics it imports on the local bus, so nodes never know whether a peer is in the same
process. C-space grids never travel whole: the sender keeps the last grid it sent and ships
only the changed tiles, zlib-compressed (the seed's warning about maps over WiFi); the
receiver reassembles the full grid. Defaults are safe: listen on 127.0.0.1, multicast
scouting off; TLS endpoints when certificate files are configured.
"""

from __future__ import annotations

import json
import math
import zlib
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh
import zenoh.ext

from optctl.core.config import param
from optctl.core.errors import FormatError, UserError
from optctl.core.messages import CSpaceGrid, CSpaceTile, GridTiles
from optctl.core.node import Node
from robot_io import ros


@dataclass(frozen=True)
class TransportParams:
    """Zenoh between processes and machines; safe defaults: loopback only, no scouting."""

    mode: str = param("peer", choices=("peer", "client"))
    listen: tuple[str, ...] = param(("tcp/127.0.0.1:7447",),
                                    doc="Zenoh endpoints this process listens on")
    connect: tuple[str, ...] = param((), doc="Zenoh endpoints to connect to")
    multicast_scouting: bool = param(False, doc="off: peers are found only via endpoints")
    key_prefix: str = param("optctl")
    tile_size: int = param(64, lo=8, hi=4096, doc="C-space maps travel as changed tiles")
    compression_level: int = param(6, lo=0, hi=9)
    tls_root_ca: str = param("", doc="PEM file; with the two below enables tls/ endpoints")
    tls_certificate: str = param("")
    tls_private_key: str = param("")
    access_control: str = param("", doc="JSON5 file: Zenoh's access_control section "
                                "(rules, subjects, policies); empty: none")


GRID_TILES = f"{ros.PACKAGE}/msg/GridTiles"
GRID_ENCODING = GRID_TILES + "+zlib"
KEYFRAME_S = 10.0  # a grid goes out whole this often, whatever the subscribers
MAX_GRID_BYTES = 1 << 28  # 256 MiB: a 16384 x 16384 grid; more is a corrupt message


def zenoh_config(params: TransportParams, listen: tuple[str, ...] | None = None,
                 connect: tuple[str, ...] | None = None):
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(params.mode))
    config.insert_json5("scouting/multicast/enabled", json.dumps(params.multicast_scouting))
    config.insert_json5("timestamping/enabled", "true")  # advanced pub/sub keep history
    config.insert_json5("listen/endpoints", json.dumps(list(
        params.listen if listen is None else listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(
        params.connect if connect is None else connect)))
    if params.tls_root_ca:
        tls = {"root_ca_certificate": params.tls_root_ca}
        if params.tls_certificate and params.tls_private_key:
            tls |= {"listen_certificate": params.tls_certificate,
                    "listen_private_key": params.tls_private_key,
                    "connect_certificate": params.tls_certificate,
                    "connect_private_key": params.tls_private_key,
                    "enable_mtls": True}
        config.insert_json5("transport/link/tls", json.dumps(tls))
    if params.access_control:
        _insert_file(config, "access_control", params.access_control)
    return config


def _insert_file(config, key: str, path: str) -> None:
    """A JSON5 file as one section of the Zenoh config; a bad file is the user's to fix."""
    try:
        with open(path, encoding="utf-8") as stream:
            text = stream.read()
    except (OSError, UnicodeDecodeError) as problem:
        raise UserError(f"transport.{key}: cannot read {path}: {problem}") from None
    try:
        config.insert_json5(key, text)
    except zenoh.ZError as problem:
        reason = str(problem).split(" at /")[0]
        raise UserError(f"transport.{key}: {path} is not a valid Zenoh {key} section: "
                        f"{reason}") from None


def open_session(params: TransportParams, **endpoints):
    try:
        return zenoh.open(zenoh_config(params, **endpoints))
    except zenoh.ZError as problem:
        text = str(problem)
        if "Address already in use" in text:
            raise UserError(f"Zenoh cannot listen on {', '.join(params.listen)}: port already "
                            "in use (another optctl process?)") from None
        raise UserError(f"Zenoh session failed: {text.split(' at /')[0]}") from None


class TileEncoder:
    """Sender side of a grid topic: the tiles that changed since the last grid sent."""

    def __init__(self, tile_size: int, level: int):
        self.tile = tile_size
        self.level = level
        self.last: CSpaceGrid | None = None
        self.raw_bytes = 0
        self.sent_bytes = 0

    def encode(self, grid: CSpaceGrid) -> bytes | None:
        last = self.last
        reset = last is None or (last.cells.shape != grid.cells.shape
                                 or last.origin_x != grid.origin_x
                                 or last.origin_y != grid.origin_y
                                 or last.resolution_m != grid.resolution_m)
        cells = grid.cells
        t = self.tile
        h, w = cells.shape
        rows, cols = -(-h // t), -(-w // t)
        padded = np.full((rows * t, cols * t), -1, dtype=np.int8)
        padded[:h, :w] = cells
        blocks = padded.reshape(rows, t, cols, t).swapaxes(1, 2)
        if reset:
            changed = (blocks != -1).any(axis=(2, 3))
        else:
            before = np.full_like(padded, -1)
            before[:h, :w] = last.cells
            changed = (blocks != before.reshape(rows, t, cols, t).swapaxes(1, 2)).any(
                axis=(2, 3))
        self.last = grid
        if not reset and not changed.any():
            return None
        tiles = []
        for r, c in zip(*np.nonzero(changed), strict=True):
            row0, col0 = int(r) * t, int(c) * t
            tiles.append(CSpaceTile(grid.stamp, col0, row0, cells[row0:row0 + t, col0:col0 + t]))
        message = GridTiles(grid.stamp, grid.resolution_m, grid.origin_x, grid.origin_y, w, h,
                            reset, tuple(tiles))
        _, data = ros.serialize(message)
        packed = zlib.compress(data, self.level)
        self.raw_bytes += cells.nbytes
        self.sent_bytes += len(packed)
        return packed


class TileDecoder:
    """Receiver side: applies tile batches to the grid it holds."""

    def __init__(self):
        self.cells: np.ndarray | None = None

    def decode(self, payload: bytes) -> CSpaceGrid:
        """The grid after this batch; a malformed batch raises FormatError and changes
        nothing (tiles outside the grid, sizes that do not match, a zlib bomb)."""
        try:
            inflate = zlib.decompressobj()
            data = inflate.decompress(payload, MAX_GRID_BYTES)
            if inflate.unconsumed_tail:
                raise FormatError(f"grid tiles inflate to more than {MAX_GRID_BYTES} bytes")
            message = ros.deserialize(data, GRID_TILES, GridTiles)
        except FormatError:
            raise
        except Exception as problem:
            raise FormatError(f"malformed grid tiles: {problem}") from None
        h, w = message.height, message.width
        if h * w > MAX_GRID_BYTES or not (math.isfinite(message.resolution)
                                          and message.resolution > 0):
            raise FormatError(f"grid tiles: bad grid {w}x{h} at {message.resolution} m")
        cells = self.cells
        if message.reset or cells is None or cells.shape != (h, w):
            cells = np.full((h, w), -1, dtype=np.int8)
        else:
            cells = cells.copy()  # the grid published last stays as it was
        for tile in message.tiles:
            th, tw = tile.cells.shape
            if not (0 <= tile.col <= w - tw and 0 <= tile.row <= h - th):
                raise FormatError(f"grid tiles: a {tw}x{th} tile at ({tile.col}, {tile.row}) "
                                  f"does not fit the {w}x{h} grid")
            cells[tile.row:tile.row + th, tile.col:tile.col + tw] = tile.cells
        grid = CSpaceGrid(message.stamp, float(message.resolution),
                          message.origin_x, message.origin_y, cells)
        self.cells = cells
        return grid


class ZenohBridge(Node):
    """Exports local topics to Zenoh and imports remote ones onto the local bus."""

    def __init__(self, params: TransportParams, export: tuple[str, ...],
                 import_: tuple[str, ...], *, session=None, rate_hz: float = 200.0,
                 latched: tuple[str, ...] = (), name: str = "zenoh_bridge"):
        super().__init__(name, rate_hz=rate_hz)
        overlap = set(export) & set(import_)
        if overlap:
            raise UserError(f"a topic cannot be both exported and imported: {sorted(overlap)}")
        self.params = params
        self.prefix = params.key_prefix
        self.session = session if session is not None else open_session(params)
        self._own_session = session is None
        self.exports = {topic: self.subscribe(topic, object, depth=100) for topic in export}
        self.imports = {topic: self.advertise(topic, object, latched=topic in latched)
                        for topic in import_}
        self.latched = set(latched)
        self._encoders: dict[str, TileEncoder] = {}
        self._decoders: dict[str, TileDecoder] = {}
        self._inbox: deque = deque()
        self._listeners: list = []
        self._publishers = {topic: self._declare_publisher(topic) for topic in export}
        self._subscribers = [self._declare_subscriber(topic) for topic in import_]
        self._keyframe_due: dict[str, float] = {}
        self.sent: dict[str, int] = {}
        self.received: dict[str, int] = {}
        self.rejected: dict[str, int] = {}

    def _declare_publisher(self, topic: str):
        """Latched topics keep their last sample for late joiners (Zenoh's advanced
        publisher cache); a grid's encoder starts over whenever a subscriber appears, so a
        newcomer gets every tile, not just the next change."""
        key = f"{self.prefix}/{topic}"
        if topic in self.latched and not topic.startswith("cspace/"):
            return zenoh.ext.declare_advanced_publisher(
                self.session, key, cache=zenoh.ext.CacheConfig(max_samples=1))
        publisher = self.session.declare_publisher(key)
        self._listeners.append(publisher.declare_matching_listener(
            lambda status, topic=topic: status.matching and self._encoders.pop(topic, None)))
        return publisher

    def _declare_subscriber(self, topic: str):
        key = f"{self.prefix}/{topic}"

        def deliver(sample, topic=topic):
            self._inbox.append((topic, sample))

        if topic in self.latched and not topic.startswith("cspace/"):
            return zenoh.ext.declare_advanced_subscriber(
                self.session, key, deliver, history=zenoh.ext.HistoryConfig(
                    detect_late_publishers=True, max_samples=1))
        return self.session.declare_subscriber(key, deliver)

    def _encode(self, topic: str, message: Any) -> tuple[str, bytes] | None:
        if isinstance(message, CSpaceGrid):
            now = message.stamp
            if now >= self._keyframe_due.get(topic, -math.inf):  # for a third joiner
                self._keyframe_due[topic] = now + KEYFRAME_S
                self._encoders.pop(topic, None)
            encoder = self._encoders.setdefault(
                topic, TileEncoder(self.params.tile_size, self.params.compression_level))
            payload = encoder.encode(message)
            return None if payload is None else (GRID_ENCODING, payload)
        return ros.serialize(message)

    def _decode(self, topic: str, sample) -> Any:
        kind_name = sample.attachment.to_bytes().decode() if sample.attachment else ""
        payload = sample.payload.to_bytes()
        if kind_name == GRID_ENCODING:
            return self._decoders.setdefault(topic, TileDecoder()).decode(payload)
        kind = ros.kind_for(topic, kind_name)
        if kind is None:
            raise FormatError(f"no optctl message for ROS type {kind_name!r}")
        return ros.deserialize(payload, kind_name, kind)

    def step(self, now: float) -> None:
        for topic, sub in self.exports.items():
            for message in sub.take():
                if type(message) not in ros.CONVERSIONS:
                    self.rejected[topic] = self.rejected.get(topic, 0) + 1
                    continue
                encoded = self._encode(topic, message)
                if encoded is None:
                    continue
                ros_type, payload = encoded
                self._publishers[topic].put(payload, attachment=ros_type.encode())
                self.sent[topic] = self.sent.get(topic, 0) + 1
        inbox = self._inbox
        while inbox:
            topic, sample = inbox.popleft()
            try:
                message = self._decode(topic, sample)
            except FormatError:
                self.rejected[topic] = self.rejected.get(topic, 0) + 1
                continue
            self.received[topic] = self.received.get(topic, 0) + 1
            self.imports[topic].publish(message)

    def bytes_saved(self) -> dict[str, tuple[int, int]]:
        """Per grid topic: (bytes of the whole grids, bytes actually sent)."""
        return {t: (e.raw_bytes, e.sent_bytes) for t, e in self._encoders.items()}

    def close(self) -> None:
        for listener in self._listeners:
            listener.undeclare()
        for sub in self._subscribers:
            sub.undeclare()
        for pub in self._publishers.values():
            pub.undeclare()
        if self._own_session:
            self.session.close()
