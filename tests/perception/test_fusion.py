"""Map fusion (maximum cost, unknown by parameter, resampling) and the footprint check."""

from __future__ import annotations

import dataclasses

import numpy as np

from optctl.core.messages import CSpaceGrid
from perception.fusion import MapFusion, fuse


def grid(cells, res=0.1, ox=0.0, oy=0.0, stamp=0.0, source="x"):
    return CSpaceGrid(stamp, res, ox, oy, np.asarray(cells, dtype=np.int8), source)


def test_maximum_cost_and_unknown_policy():
    a = grid([[0, -1, 50], [-1, -1, 0]], stamp=1.0)
    b = grid([[20, 30, -1], [-1, 100, 0]], stamp=2.0)
    keep = fuse([a, b])
    np.testing.assert_array_equal(keep.cells, [[20, 30, 50], [-1, 100, 0]])
    assert keep.stamp == 2.0 and keep.source == "fused"
    optimistic = fuse([a, b], unknown_cost=0)
    np.testing.assert_array_equal(optimistic.cells, [[20, 30, 50], [0, 100, 0]])
    cautious = fuse([a, b], unknown_cost=100)
    np.testing.assert_array_equal(cautious.cells, [[20, 100, 100], [100, 100, 0]])


def test_a_guess_gives_way_to_a_source_that_sees_no_obstacle_near_the_cell():
    """A sonar's cone leaves unseen-lethal guesses (99) on an obstacle's near face; where
    the LIDAR sees the cell free or in its fall-off the cell is lethal (near an obstacle),
    not a possible part of one; where no source knows better the guess stays."""
    sonar = grid([[99, 99, 99, 99]])
    lidar = grid([[0, 40, 100, -1]])
    np.testing.assert_array_equal(fuse([sonar, lidar]).cells, [[100, 100, 100, 99]])
    np.testing.assert_array_equal(fuse([lidar, sonar]).cells, [[100, 100, 100, 99]])


def test_missing_sources_and_single_grid():
    a = grid([[0, -1], [7, 100]])
    assert fuse([None, None]) is None
    assert fuse([]) is None
    np.testing.assert_array_equal(fuse([None, a]).cells, a.cells)


def test_resamples_other_grids_onto_the_first():
    base = grid(np.zeros((10, 10)), res=0.1)  # 1 x 1 m at the origin
    coarse = np.full((3, 3), -1)
    coarse[1, 1] = 100  # the cell [0.5, 1.0) x [0.5, 1.0) of a 0.5 m grid at (0, 0)
    other = grid(coarse, res=0.5, ox=0.0, oy=0.0)
    fused = fuse([base, other])
    assert fused.cells.shape == (10, 10) and fused.resolution_m == 0.1
    assert (fused.cells[5:, 5:] == 100).all()
    assert (fused.cells[:5, :] == 0).all() and (fused.cells[:, :5] == 0).all()
    shifted = grid([[60]], res=0.1, ox=0.3, oy=0.2)  # one cell, elsewhere off its grid
    fused = fuse([base, shifted], unknown_cost=-1)
    assert fused.cells[2, 3] == 60 and (np.delete(fused.cells.ravel(), 23) == 0).all()



def test_whole_cell_offsets_match_a_lookup_per_cell():
    rng = np.random.default_rng(5)
    base = grid(rng.integers(-1, 101, (40, 50)), res=0.05, ox=1.6, oy=-3.2)
    for dc, dr, h, w in ((7, -4, 30, 20), (-60, 3, 10, 10), (-5, -6, 60, 70), (49, 39, 5, 5)):
        other = grid(rng.integers(-1, 101, (h, w)), res=0.05, ox=1.6 + 0.05 * dc,
                     oy=-3.2 + 0.05 * dr)
        fused = fuse([base, other])
        xs, ys = base.cell_center(*np.meshgrid(np.arange(50), np.arange(40)))
        theirs = other.cost_at(xs, ys, outside=-1)
        expected = np.maximum(base.cells, theirs)
        # a guess (99: lethal, never seen) gives way where the other map has no obstacle
        # within the inscribed radius (seen free, or in its fall-off)
        seen = ((base.cells >= 0) & (base.cells < CSpaceGrid.UNSEEN)) | (
            (theirs >= 0) & (theirs < CSpaceGrid.UNSEEN))
        expected[(expected == CSpaceGrid.UNSEEN) & seen] = CSpaceGrid.LETHAL
        np.testing.assert_array_equal(fused.cells, expected)


def test_map_fusion_patches_only_what_changed_and_keeps_unchanged_maps():
    rng = np.random.default_rng(7)
    base = grid(rng.integers(-1, 101, (64, 96)), res=0.05)
    shifted = grid(rng.integers(-1, 101, (40, 64)), res=0.05, ox=0.8, oy=-0.4)
    coarse = grid(rng.integers(-1, 101, (20, 30)), res=0.13, ox=-0.3, oy=0.2)
    for unknown in (-1, 0, 100):
        fusion = MapFusion(unknown)
        inputs = [base, shifted, coarse]
        for k in range(40):
            i = int(rng.integers(0, 3))
            cells = np.array(inputs[i].cells)
            h, w = cells.shape
            r, c = int(rng.integers(0, h)), int(rng.integers(0, w))
            if k % 5 != 4:  # every fifth update repeats the same cells in a new message
                cells[r:r + 6, c:c + 9] = rng.integers(-1, 101, cells[r:r + 6, c:c + 9].shape)
            inputs[i] = dataclasses.replace(inputs[i], cells=cells, stamp=float(k))
            before, full = fusion._fused, fusion.full
            present = inputs if k % 7 else [inputs[0], None, inputs[2]]
            fused = fusion(present)
            np.testing.assert_array_equal(fused.cells, fuse(present, unknown).cells)
            assert not fused.cells.flags.writeable
            if fusion.full == full and np.array_equal(before.cells, fused.cells):
                assert fused is before  # unchanged content: the same message, caches stay
        assert fusion.patched > 10 and fusion.full > 5
