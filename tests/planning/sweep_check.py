"""Independent checks of planned paths for the planning tests: the C-space a mapper would
publish, and the footprint's contacts along a path by rasterising the polygon (not the
footprint policy's own check)."""

import math

import cv2
import numpy as np
from scipy import ndimage

from optctl.core.messages import CSpaceGrid
from planning import segments as sg


def cspace(occupied: np.ndarray, inscribed_radius_m: float, res: float = 0.05,
           stamp: float = 0.0) -> CSpaceGrid:
    """Lethal within the inscribed radius of an occupied cell, a cost fall-off beyond."""
    d = ndimage.distance_transform_edt(~occupied) * res
    r = inscribed_radius_m
    cost = np.where(d <= r, 100, np.clip(99 * np.exp(-3 * (d - r)), 0, 99))
    return CSpaceGrid(stamp, res, 0.0, 0.0, cost.astype(np.int8))


def swept_contacts(occupied: np.ndarray, segs, footprint, res: float = 0.05) -> int:
    """Poses (every 2 cm, spins every ~1 deg) whose real footprint covers an occupied cell."""
    poses, _ = sg.sample_path(segs, 0.02, radius_m=1.0)
    body = np.asarray(footprint, dtype=float)
    contacts = 0
    for x, y, psi in poses:
        c, s = math.cos(psi), math.sin(psi)
        corners = np.column_stack([x + c * body[:, 0] - s * body[:, 1],
                                   y + s * body[:, 0] + c * body[:, 1]]) / res - 0.5
        mask = np.zeros(occupied.shape, dtype=np.uint8)
        cv2.fillPoly(mask, [np.round(corners * 16).astype(np.int32)], 1, shift=4)
        contacts += bool((mask.astype(bool) & occupied).any())
    return contacts


def footprint_cost(grid: CSpaceGrid, poses: np.ndarray, samples: np.ndarray,
                   outside: int = -1) -> np.ndarray:
    """Highest cell cost under the footprint at each pose (a naive reference check).

    ``poses`` is (N, 3) of x, y, psi; ``samples`` comes from :func:`footprint_samples`
    (compute it once per robot). Unknown cells count -1, cells off the grid ``outside``.
    """
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    if len(poses) == 0:
        return np.zeros(0, dtype=np.int16)
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    xs = poses[:, 0:1] + c * samples[:, 0] - s * samples[:, 1]
    ys = poses[:, 1:2] + s * samples[:, 0] + c * samples[:, 1]
    return grid.cost_at(xs, ys, outside).max(axis=1)
