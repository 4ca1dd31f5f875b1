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


def test_a_scenario_runs_with_the_seed_of_its_name_whatever_else_is_picked():
    """``bench_stack --only NAME`` must reproduce what the whole suite saw: the seed comes
    from the name, not the scenario's place in the list, and no two scenarios share one."""
    from benchmarks import bench_stack

    names = [s.name for s in bench_stack.scenarios(3)]
    seeds = [bench_stack.seed_of(name) for name in names]
    assert len(set(seeds)) == len(names)
    assert [bench_stack.seed_of(name) for name in reversed(names)] == seeds[::-1]
    assert bench_stack.seed_of("corridor_1") == bench_stack.seed_of("corridor_" + "1")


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


def test_barn_worlds_are_the_challenges_and_scored_by_its_formula(shared_data):
    """``bench_barn``: the 50 shared worlds as cylinder fields behind a pen, start and goal
    10 m apart, and the challenge's score (0.5 at best, 0 for a collision or a timeout)."""
    import json

    from benchmarks.bench_barn import load_worlds, score

    meta = json.loads((shared_data / "barn" / "barn_worlds.json").read_text())
    worlds = load_worlds(shared_data / "barn")
    assert len(worlds) == 50
    for barn in worlds:
        assert len(barn.world.circles) == meta["worlds"][str(barn.index)]["cylinders"]
        assert all(c.radius_m == 0.075 for c in barn.world.circles)
        assert (barn.start.x, barn.start.y, barn.goal.x, barn.goal.y) == (-2.25, 3.0, -2.25, 13.0)
        # the pen: a row of touching cylinders behind the start, and one on either side
        behind = [c for c in barn.world.circles if abs(c.y - 0.075) < 1e-6]
        sides = [c for c in barn.world.circles if min(abs(c.x + 4.425), abs(c.x + 0.075)) < 1e-6]
        assert len(behind) >= 29 and len(sides) >= 2 * 60
    optimal = 5.5
    assert score(True, False, 6.0, optimal) == 0.5  # within twice the optimum: the best
    assert score(True, False, 4 * optimal, optimal) == 0.25
    assert score(True, False, 20 * optimal, optimal) == 0.125  # clipped at 8x
    assert score(True, True, 6.0, optimal) == score(False, False, 6.0, optimal) == 0.0


def test_the_jackal_crosses_a_barn_field_the_plain_stack_cannot(shared_data):
    """A BARN world whose way through only the footprint-exact lattice finds (the padded
    body is 0.62 x 0.53 m): the stack with it and the MPC gets through briskly, without a
    contact; the baseline beside it in ``bench_barn`` (centre paths only, pure pursuit)
    finds no way its footprint fits and says so."""
    from benchmarks import bench_barn
    from optctl.app.registry import load_config

    (barn,) = [w for w in bench_barn.load_worlds(shared_data / "barn") if w.index == 297]
    config = load_config(bench_barn.CONFIG)
    ours = bench_barn.run_one(barn, config, seed=0)
    assert ours["reached"] and not ours["collision"]
    assert ours["time_s"] <= 3 * barn.optimal_time_s  # a score of 1/3 or more (0.5 at best)
    plain = bench_barn.run_one(barn, bench_barn.baseline_config(config), seed=0)
    assert not plain["reached"] and not plain["collision"] and plain["result"] == "unreachable"


def test_a_jackal_that_cannot_turn_where_it_stands_drives_on_to_where_it_can(shared_data):
    """BARN world 207: a map update blocks the heading lattice's way midway, where the
    padded body cannot turn; every way from there starts with a turn it cannot make. The
    planner drives on along the heading to where the lattice turns it: reached, without a
    contact (it stood wedged there, 40 plans from one pose, until it gave up:
    ``unreachable``)."""
    from benchmarks import bench_barn
    from optctl.app.registry import load_config

    (barn,) = [w for w in bench_barn.load_worlds(shared_data / "barn") if w.index == 207]
    ours = bench_barn.run_one(barn, load_config(bench_barn.CONFIG), seed=0)
    assert ours["reached"] and not ours["collision"], ours["result"]
    assert ours["time_s"] <= 4 * barn.optimal_time_s
