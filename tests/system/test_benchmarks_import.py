"""Every benchmark imports against the current package layout (they run outside pytest, so
a renamed helper would otherwise go unnoticed until someone benchmarks)."""

from __future__ import annotations

import importlib

import pytest

from benchmarks.__main__ import discover


@pytest.mark.parametrize("name", discover())
def test_benchmark_imports_and_has_a_main(name):
    module = importlib.import_module(f"benchmarks.bench_{name}")
    assert callable(module.main)


def test_the_building_trips_are_long_clear_and_drawn_from_the_log(shared_data, tmp_path,
                                                                 monkeypatch):
    """``bench_stack --suite buildings``: ten trips per building, each at least 8 m and
    between two poses at least 0.45 m from anything the map does not show free."""
    import cv2
    import numpy as np

    from benchmarks import buildings
    from robot_io.formats.map_server import read_map_yaml

    monkeypatch.setattr(buildings, "DATA", shared_data)
    map_yaml = buildings.make_map("intel", tmp_path)
    pairs = buildings.trip_pairs("intel", map_yaml)
    m = read_map_yaml(map_yaml)
    free = np.ascontiguousarray((m.cells == 0).astype(np.uint8))
    clearance = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * m.resolution_m

    def clear(x, y):
        return clearance[int((y - m.origin_y) / m.resolution_m),
                         int((x - m.origin_x) / m.resolution_m)]

    assert len(pairs) == buildings.PAIRS_PER_BUILDING
    assert len({(s.x, s.y) for s, _ in pairs}) == len(pairs)  # spread, not one start
    for start, goal in pairs:
        assert np.hypot(goal.x - start.x, goal.y - start.y) >= buildings.MIN_TRIP_M
        assert min(clear(start.x, start.y), clear(goal.x, goal.y)) >= buildings.MIN_CLEARANCE_M
