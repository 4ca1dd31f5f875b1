"""The robot's real footprint against a C-space map, without counting the inflation twice.

A C-space map is lethal wherever an obstacle is within the inscribed radius r of a cell, so
testing the footprint polygon's own points against lethal cells would keep the robot r
further from everything than it needs (a 0.6 m wide robot could not pass a 1.2 m door).
The checker undoes the inflation instead: an obstacle cell is a lethal cell whose whole
disk of radius r (less half a cell, for the maps' rounding) is lethal — the true occupancy
to within a cell, with gaps too narrow for the robot's width left filled (conservative).
The polygon's points are tested against those, evaluated lazily under the samples only, so
a check costs in proportion to the path, not the map.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from optctl.core.messages import CSpaceGrid, PathSegment, SegType
from perception.fusion import footprint_samples
from planning import segments as sg
from planning.grid_search import disk_offsets, footprint_hits


def padded(polygon: Sequence[tuple[float, float]], pad_m: float) -> np.ndarray:
    """A convex polygon with every edge moved ``pad_m`` outward (corners stay sharp)."""
    points = np.asarray(polygon, dtype=float)
    if pad_m <= 0:
        return points
    area2 = np.sum(points[:, 0] * np.roll(points[:, 1], -1)
                   - np.roll(points[:, 0], -1) * points[:, 1])
    edges = np.roll(points, -1, axis=0) - points
    normals = np.column_stack((edges[:, 1], -edges[:, 0])) * (1.0 if area2 > 0 else -1.0)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    out = np.empty_like(points)
    for i in range(len(points)):  # vertex i joins edge i-1 and edge i
        n0, n1 = normals[i - 1], normals[i]
        out[i] = points[i] + pad_m * (n0 + n1) / (1.0 + float(n0 @ n1))
    return out


class FootprintChecker:
    """Footprint collision checks of poses and paths against C-space maps."""

    def __init__(self, footprint: Sequence[tuple[float, float]], inscribed_radius_m: float,
                 lethal_cost: int = 100, unknown_is_free: bool = True,
                 bare_footprint: Sequence[tuple[float, float]] | None = None,
                 escape_m: float = 1.0):
        self.footprint = np.asarray(footprint, dtype=float)
        #: the body without padding, and how far a robot that starts inside the padding's
        #: reach may drive on it alone (see :meth:`hits`)
        self.bare = None if bare_footprint is None else FootprintChecker(
            bare_footprint, inscribed_radius_m, lethal_cost, unknown_is_free)
        self.escape_m = float(escape_m)
        self.inscribed_radius_m = float(inscribed_radius_m)
        self.circumscribed_radius_m = float(np.max(np.hypot(*self.footprint.T)))
        self.lethal_cost = int(lethal_cost)
        self.unknown_is_free = bool(unknown_is_free)
        self._per_resolution: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._grid: tuple[CSpaceGrid, np.ndarray, np.ndarray] | None = None

    @classmethod
    def from_profile(cls, profile, lethal_cost: int = 100,
                     unknown_is_free: bool = True) -> FootprintChecker:
        """The profile's footprint grown by ``footprint_padding_m`` (what the pose estimate
        may be off by); the maps' inflation to undo stays the unpadded inscribed radius."""
        pad = profile.footprint_padding_m
        return cls(padded(profile.footprint, pad), profile.inscribed_radius_m, lethal_cost,
                   unknown_is_free, bare_footprint=profile.footprint if pad > 0 else None)

    def _samples(self, res: float):
        """Perimeter at a cell (the obstacles are whole cells), its front (edges facing
        +x), the polygon at half a cell, and the disk of offsets that undoes the inflation."""
        if res not in self._per_resolution:
            poly = self.footprint
            ccw = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1)
                         - np.roll(poly[:, 0], -1) * poly[:, 1]) > 0
            edges, front = [], []
            for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
                n = max(1, int(np.ceil(np.linalg.norm(b - a) / res)))
                pts = a + (np.arange(n + 1)[:, None] / n) * (b - a)  # both corners
                edges.append(pts[:-1])
                outward_x = (b[1] - a[1]) if ccw else (a[1] - b[1])
                if outward_x > 1e-12:
                    front.append(pts)
            self._per_resolution[res] = (
                np.concatenate(edges), np.concatenate(front) if front else np.zeros((0, 2)),
                footprint_samples(self.footprint, res / 2),
                disk_offsets(self.inscribed_radius_m / res - 0.5))
        return self._per_resolution[res]

    def lethal(self, grid: CSpaceGrid) -> np.ndarray:
        """uint8 mask of the cells the robot's centre may not enter; cached per map."""
        if self._grid is None or self._grid[0] is not grid:
            cells = grid.cells.astype(np.int16)
            mask = cells >= self.lethal_cost
            if not self.unknown_is_free:
                mask |= cells < 0
            self._grid = (grid, np.ascontiguousarray(mask.view(np.uint8)),
                          np.zeros(mask.shape, dtype=np.int8))
        return self._grid[1]

    def hits(self, grid: CSpaceGrid, poses: np.ndarray, first_only: bool = False,
             forward: np.ndarray | None = None, from_robot: bool = False) -> np.ndarray:
        """Per pose (N, 3) of a continuous motion: does the footprint meet an obstacle?

        The whole polygon is tested at the first pose, the perimeter at the others (an
        obstacle can only enter a moving footprint through its edge), so consecutive poses
        must be close (half a cell); ``forward[i]`` True says pose i follows from pose i-1
        by driving straight ahead, which needs only the front edges. With ``first_only``
        the scan stops at the first hit.

        ``from_robot`` says the motion starts where the robot is. If the padded footprint
        already touches there (a map update, or the estimate moved), the padding cannot be
        kept: for the first ``escape_m`` of the motion only the bare body must fit, so the
        robot can leave the tight spot instead of standing in it for ever.
        """
        poses = np.ascontiguousarray(np.atleast_2d(poses), dtype=np.float64)
        if len(poses) == 0:
            return np.zeros(0, dtype=bool)
        forward = (np.zeros(len(poses), dtype=bool) if forward is None
                   else np.ascontiguousarray(forward, bool))
        out = self._kernel(grid, poses, forward, first_only)
        if not (from_robot and out[0] and self.bare is not None):
            return out
        travelled = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2],
                                                                       axis=0).T))])
        n = int(np.searchsorted(travelled, self.escape_m, side="right"))
        out = np.zeros(len(poses), dtype=bool)
        out[:n] = self._kernel(grid, poses[:n], forward[:n], first_only, body=self.bare)
        if n < len(poses) and not (first_only and out[:n].any()):
            rest = forward[n:].copy()
            rest[0] = False  # the whole polygon where the padding applies again
            out[n:] = self._kernel(grid, poses[n:], rest, first_only)
        return out

    def _kernel(self, grid: CSpaceGrid, poses: np.ndarray, forward: np.ndarray,
                first_only: bool, body: FootprintChecker | None = None) -> np.ndarray:
        """The kernel with ``body``'s samples (default: this footprint) on this checker's
        obstacles (one lethal mask and memo per map, whichever body is tested)."""
        perimeter, front, polygon, disk = (body or self)._samples(grid.resolution_m)
        lethal = self.lethal(grid)
        return footprint_hits(lethal, self._grid[2], grid.origin_x, grid.origin_y,
                              grid.resolution_m, poses, forward, perimeter, front, polygon,
                              disk, first_only)

    def blocked_at(self, grid: CSpaceGrid, segments: Sequence[PathSegment],
                   first_only: bool = False, from_robot: bool = False
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Hit mask and poses of a path sampled at half a cell (spins at the corners);
        ``from_robot``: the path starts where the robot is (see :meth:`hits`)."""
        poses, index = sg.sample_path(segments, grid.resolution_m / 2,
                                      radius_m=max(self.circumscribed_radius_m, 1e-3))
        lines = np.array([seg.seg_type == SegType.LINE for seg in segments], dtype=bool)
        # the motion from pose k-1 to pose k is along segment index[k] (shared ends are
        # kept once), so it is straight ahead wherever that segment is a line
        forward = np.zeros(len(poses), dtype=bool)
        forward[1:] = lines[index[1:]]
        return self.hits(grid, poses, first_only, forward, from_robot), poses

    def first_blocked_m(self, grid: CSpaceGrid, segments: Sequence[PathSegment]) -> float:
        """Metres along a path from the robot (spins counted at their pivot) to the first
        collision."""
        if not segments:
            return math.inf
        bad, poses = self.blocked_at(grid, segments, first_only=True, from_robot=True)
        if not bad.any():
            return math.inf
        i = int(np.argmax(bad))
        return float(np.sum(np.hypot(*np.diff(poses[:i + 1, :2], axis=0).T)))
