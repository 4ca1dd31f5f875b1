"""Grid search kernels: exact line of sight (corners), JPS/A* optimality, coarse search."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning.grid_search import GridSearch, line_cost, polyline_collisions, weights_from_blocked


def _blocked(cells, shape=(4, 4)):
    b = np.zeros(shape, dtype=bool)
    for r, c in cells:
        b[r, c] = True
    return b


@pytest.mark.parametrize("blocked_cells, hit", [
    ([], False),
    ([(0, 1), (1, 0)], True),  # exactly through the corner between two blocked cells
    ([(0, 1)], True),  # touching one blocked cell's corner is cutting it (no corner cutting)
    ([(1, 0)], True),
    ([(2, 0)], False),
])
def test_diagonal_through_a_corner(blocked_cells, hit):
    b = _blocked(blocked_cells)
    w = weights_from_blocked(b)
    assert (line_cost(w, 0.5, 0.5, 1.5, 1.5) == np.inf) == hit
    assert (polyline_collisions(b, np.array([[0.5, 0.5], [1.5, 1.5]])) == 1) == hit


def test_lines_near_corners_and_through_cells():
    b = _blocked([(1, 1)])
    w = weights_from_blocked(b)
    assert line_cost(w, 0.5, 0.5, 3.5, 0.5) == 1.0  # along row 0: clear
    assert line_cost(w, 0.5, 0.5, 3.5, 2.5) == np.inf  # crosses cell (1, 1)
    # 0.1 cell below the blocked cell's corner (2, 1): clear; exactly through it: a hit
    near = np.array([[0.5, 0.5], [3.5, 0.5 + 3.0 * 0.4 / 1.5]])
    through = np.array([[0.5, 0.5], [3.5, 0.5 + 3.0 * 0.5 / 1.5]])
    assert line_cost(w, *near[0], *near[1]) == 1.0 and polyline_collisions(b, near) == 0
    assert line_cost(w, *through[0], *through[1]) == np.inf
    assert polyline_collisions(b, through) == 1


def test_search_is_octile_optimal_and_pulled_shorter():
    rng = np.random.default_rng(3)
    b = rng.random((60, 60)) < 0.25
    b[5, 5] = b[54, 54] = False
    w = weights_from_blocked(b)
    search = GridSearch(b.shape)
    jps = search.search(w, (5.5, 5.5), (54.5, 54.5), uniform=True)
    astar = search.search(w, (5.5, 5.5), (54.5, 54.5))
    assert jps.reached == astar.reached
    if jps.reached:
        assert jps.cost == pytest.approx(astar.cost, abs=1e-9)
        assert jps.length_cells <= jps.cost + 1e-9
        assert polyline_collisions(b, jps.waypoints) == 0


def test_unreachable_goal_ends_at_nearest_reachable_cell():
    b = np.zeros((20, 20), dtype=bool)
    b[5:15, 10] = b[5, 10:16] = b[14, 10:16] = b[5:15, 15] = True  # closed box
    w = weights_from_blocked(b)
    result = GridSearch(b.shape).search(w, (2.5, 9.5), (12.5, 9.5), uniform=True)
    assert not result.reached
    end = result.waypoints[-1]
    assert math.hypot(end[0] - 12.5, end[1] - 9.5) == pytest.approx(3.0)  # beside the wall


def test_coarse_search_is_valid_and_near_full_length():
    b = np.zeros((400, 400), dtype=bool)
    b[100:300, 200:204] = True
    w = weights_from_blocked(b)
    search = GridSearch(b.shape)
    full = search.search(w, (50.5, 200.5), (350.5, 200.5))
    coarse = search.search(w, (50.5, 200.5), (350.5, 200.5), coarse=True)
    assert coarse.reached and polyline_collisions(b, coarse.waypoints) == 0
    assert coarse.expanded < full.expanded / 2
    assert coarse.length_cells <= 1.02 * full.length_cells
