"""The one C-space input: full maps and their ``/updates`` tiles, validated, patched, fused.

Every node that reads the C-space maps (planner, speed profiler, collision guard) reads them
through a :class:`CSpaceInput`, so they all see the same fused grid. Per source it keeps the
newest full map (``cspace/<source>``) and, where ``tiles`` is on, patches the changed tiles
a mapper sends between its full maps (``cspace/<source>/updates``) into it as they come, so
an obstacle that appears is seen within one tile period, not one full-map period. The
sources are fused by :class:`perception.fusion.MapFusion` (the cell-wise maximum; unknown
stays -1, so how unknown and lethal cells count is the footprint policy's, in one place:
:class:`planning.footprint.FootprintPolicy`).

Refused and counted in ``rejected`` (by topic): a full map that is empty, has a non-finite
origin or stamp, or is older than the one held; a tile that has a non-finite stamp or is
not 2-D, arrives before any full map of its source, or does not fit inside that map (a
message of another type never arrives: the ports are typed). A tile stamped before the full
map it would patch was sent for an older map and is dropped (``superseded``), not counted
as an error.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from optctl.core.messages import CSpaceGrid, CSpaceTile
from perception.fusion import MapFusion

#: the C-space map topics: the prior map (first: with one, the fused grid is its extent) and
#: one per mapper; ``<topic>/updates`` carries a mapper's tiles
STATIC_TOPIC = "cspace/static"
CSPACE_TOPICS = (STATIC_TOPIC, "cspace/lidar", "cspace/sonar", "cspace/vision")
#: tiles kept between two reads (a mapper sends a few per period, one per run of tiles)
TILE_DEPTH = 256


class CSpaceInput:
    """The C-space maps as one node reads them: ``grid()`` is the fused map (or None).

    ``tiles=False`` reads the full maps only (a consumer that acts on whole maps at their
    rate, as the planner does). ``rejected`` may be the node's own counter, so its status
    reports the refused maps with its other inputs.
    """

    def __init__(self, node, topics: Sequence[str] = CSPACE_TOPICS, *, tiles: bool = True,
                 rejected: Counter | None = None):
        self.topics = tuple(topics)
        self.maps_in = [node.subscribe(t, CSpaceGrid, depth=1) for t in self.topics]
        self.tiles_in = ([node.subscribe(t + "/updates", CSpaceTile, depth=TILE_DEPTH)
                          for t in self.topics] if tiles else [])
        self.rejected: Counter = Counter() if rejected is None else rejected
        self.superseded = 0  # tiles dropped for being older than their map
        self.tiles_applied = 0
        self._full: list[CSpaceGrid | None] = [None] * len(self.topics)  # as received
        self._maps: list[CSpaceGrid | None] = [None] * len(self.topics)  # tiles patched in
        self._fusion = MapFusion(unknown_cost=-1)

    def update(self) -> bool:
        """Take what arrived; True if any source's map changed."""
        changed = False
        for i, topic in enumerate(self.topics):
            for grid in self.maps_in[i].take():
                if self._valid_map(grid, self._full[i]):
                    self._full[i] = self._maps[i] = grid
                    changed = True
                else:
                    self.rejected[topic] += 1
            if self.tiles_in:
                tiles = self.tiles_in[i].take()
                if tiles:
                    changed |= self._patch(i, tiles)
        return changed

    def grid(self) -> CSpaceGrid | None:
        """The fused map of what has arrived (the same object while nothing changed)."""
        self.update()
        return self.fused()

    def fused(self) -> CSpaceGrid | None:
        """The fused map as of the last :meth:`update`."""
        return self._fusion(self._maps)

    def source(self, topic: str) -> CSpaceGrid | None:
        """One source's current map (tiles patched in)."""
        return self._maps[self.topics.index(topic)]

    @staticmethod
    def _valid_map(grid, held: CSpaceGrid | None) -> bool:
        return (grid.cells.size > 0
                and all(math.isfinite(v) for v in (grid.stamp, grid.origin_x, grid.origin_y))
                and (held is None or grid.stamp >= held.stamp))

    def _patch(self, i: int, tiles: list) -> bool:
        """Apply source ``i``'s tiles to its current map; True if any was applied."""
        topic = self.topics[i] + "/updates"
        current = self._maps[i]
        cells = None
        stamp = -math.inf
        for tile in tiles:
            if current is None or not math.isfinite(tile.stamp) or tile.cells.ndim != 2:
                self.rejected[topic] += 1
                continue
            if tile.stamp < self._full[i].stamp:
                self.superseded += 1
                continue
            th, tw = tile.cells.shape
            if not (0 <= tile.row <= current.height - th and 0 <= tile.col <= current.width - tw):
                self.rejected[topic] += 1
                continue
            if cells is None:
                cells = np.array(current.cells)
            cells[tile.row:tile.row + th, tile.col:tile.col + tw] = tile.cells
            stamp = max(stamp, tile.stamp)
            self.tiles_applied += 1
        if cells is None:
            return False
        self._maps[i] = replace(current, stamp=max(stamp, current.stamp), cells=cells)
        return True
