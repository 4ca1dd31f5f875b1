"""ROS map_server maps: a YAML file and the image it names (PGM, PNG), both ways.

The keys are map_server's: ``image`` (relative to the YAML file), ``resolution`` (metres per
pixel), ``origin`` ([x, y, yaw] of the lower-left pixel; a yaw other than 0 is refused, as
most of ROS ignores it), ``negate``, ``occupied_thresh``, ``free_thresh`` and ``mode``:

- ``trinary`` (the default): p = (255 - value) / 255 (value / 255 with ``negate``); occupied
  where p > occupied_thresh, free where p < free_thresh, unknown between.
- ``scale``: as trinary at both ends; between them the cost 1..99 in proportion.
- ``raw``: the pixel value is the cost itself (0..100), anything above 100 unknown.

Read, a map is a :class:`MapImage`: int8 cells (100 occupied, 0 free, -1 unknown, 1..99 a
``scale`` cost), row 0 at the bottom. Written, it is what ``map_saver`` writes: a trinary PGM
(occupied 0, free 254, unknown 205) and its YAML, so map_server, Nav2 and slam_toolbox users
load it unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from optctl.core.errors import FormatError

MODES = ("trinary", "scale", "raw")
#: what map_saver writes in trinary mode: the pixels, and the thresholds in the YAML that
#: read them back (unknown 205 is p = 0.19608, just above 0.196: ROS 1's map_saver and
#: Nav2's since navigation2#5278; 0.25 would read unknown back as free)
PIXEL_OCCUPIED, PIXEL_FREE, PIXEL_UNKNOWN = 0, 254, 205
SAVE_OCCUPIED_THRESH = 0.65
SAVE_FREE_THRESH = 0.196
#: which cells map_saver writes as occupied and as free (its default thresholds)
OCCUPIED_FROM, FREE_UP_TO = 65, 25


@dataclass(frozen=True)
class MapImage:
    cells: np.ndarray  # int8 (rows, cols), row 0 the bottom (the map frame's -y edge)
    resolution_m: float
    origin_x: float
    origin_y: float


def is_map_yaml(path: str | Path) -> bool:
    """A YAML file that names an ``image`` at its top level: a map_server map, not a scene."""
    try:
        meta = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return False  # the scene reader says what is wrong with it
    return isinstance(meta, dict) and "image" in meta


def read_map_yaml(path: str | Path) -> MapImage:
    """The map a map_server YAML file describes; FormatError says what is wrong."""
    file = str(path)
    try:
        meta = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FormatError("file not found", file) from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        raise FormatError(f"not a readable YAML map: {error}", file) from None
    if not isinstance(meta, dict):
        raise FormatError("a map_server YAML must be a mapping of keys", file)
    for key in ("image", "resolution", "origin", "occupied_thresh", "free_thresh"):
        if key not in meta:
            raise FormatError(f"missing key {key!r} (map_server needs image, resolution, "
                              "origin, occupied_thresh and free_thresh)", file)
    resolution = _number(meta["resolution"], "resolution", file)
    if not resolution > 0:
        raise FormatError(f"resolution must be > 0 m per pixel, got {resolution}", file)
    origin = meta["origin"]
    if not (isinstance(origin, list | tuple) and len(origin) == 3):
        raise FormatError(f"origin must be [x, y, yaw], got {origin!r}", file)
    x, y, yaw = (_number(v, "origin", file) for v in origin)
    if yaw != 0.0:
        raise FormatError(f"origin yaw {yaw} is not supported (only 0: an unrotated map)",
                          file)
    mode = str(meta.get("mode", "trinary"))
    if mode not in MODES:
        raise FormatError(f"mode {mode!r}: one of {', '.join(MODES)}", file)
    negate = meta.get("negate", 0)
    if negate not in (0, 1, False, True):
        raise FormatError(f"negate must be 0 or 1, got {negate!r}", file)
    occupied = _number(meta["occupied_thresh"], "occupied_thresh", file)
    free = _number(meta["free_thresh"], "free_thresh", file)
    if not 0.0 <= free <= occupied <= 1.0:
        raise FormatError(f"need 0 <= free_thresh ({free}) <= occupied_thresh ({occupied}) "
                          "<= 1", file)
    image_file = Path(path).parent / str(meta["image"])
    if not image_file.is_file():  # before OpenCV, which would warn on stderr too
        raise FormatError(f"image {meta['image']!r}: not found", file)
    pixels = cv2.imread(str(image_file), cv2.IMREAD_GRAYSCALE)
    if pixels is None:
        raise FormatError(f"image {meta['image']!r}: not an image OpenCV can read", file)
    cells = _cells(pixels.astype(np.float64), mode, bool(negate), occupied, free)
    return MapImage(cells[::-1].copy(), resolution, x, y)


def _number(value, key: str, file: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise FormatError(f"{key} must be a finite number, got {value!r}", file)
    return float(value)


def _cells(pixels: np.ndarray, mode: str, negate: bool, occupied: float,
           free: float) -> np.ndarray:
    if mode == "raw":
        return np.where(pixels <= 100, pixels, -1).astype(np.int8)
    p = pixels / 255.0 if negate else (255.0 - pixels) / 255.0
    cells = np.full(pixels.shape, -1, dtype=np.int8)
    if mode == "scale" and occupied > free:
        between = (p >= free) & (p <= occupied)
        cells[between] = np.clip(np.rint(1 + 98 * (p[between] - free) / (occupied - free)),
                                 1, 99).astype(np.int8)
    cells[p > occupied] = 100
    cells[p < free] = 0
    return cells


def write_map_yaml(path: str | Path, cells: np.ndarray, resolution_m: float,
                   origin_x: float, origin_y: float) -> Path:
    """``path`` (.yaml) and its trinary PGM beside it (same name, .pgm), as map_saver writes
    them; ``cells``: >= 65 occupied, 0..25 free, -1 (or between) unknown, row 0 the bottom.
    Returns the image's path."""
    yaml_path = Path(path)
    image_path = yaml_path.with_suffix(".pgm")
    cells = np.asarray(cells)
    pixels = np.full(cells.shape, PIXEL_UNKNOWN, dtype=np.uint8)
    known = cells >= 0
    pixels[known & (cells <= FREE_UP_TO)] = PIXEL_FREE
    pixels[cells >= OCCUPIED_FROM] = PIXEL_OCCUPIED
    if not cv2.imwrite(str(image_path), pixels[::-1]):
        raise FormatError("cannot write the map image", str(image_path))
    meta = {"image": image_path.name, "mode": "trinary", "resolution": float(resolution_m),
            "origin": [float(origin_x), float(origin_y), 0.0], "negate": 0,
            "occupied_thresh": SAVE_OCCUPIED_THRESH, "free_thresh": SAVE_FREE_THRESH}
    yaml_path.write_text(yaml.safe_dump(meta, sort_keys=False), encoding="utf-8")
    return image_path
