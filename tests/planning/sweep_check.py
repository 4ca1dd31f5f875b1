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
