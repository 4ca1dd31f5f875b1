"""The pose graph: loops close, a wrong loop bends little, unobserved directions are free."""

import math

import numpy as np

from perception.pose_graph import Constraint, optimize, relative_poses

SIGMA_M, SIGMA_RAD = 0.02, 0.01


def square(count: int = 40, side_m: float = 8.0) -> np.ndarray:
    """Poses around a square, counter-clockwise, heading along it."""
    poses = []
    for k in range(count):
        side, t = divmod(k, count // 4)
        t = t / (count // 4) * side_m
        poses.append([(t, 0, 0), (side_m, t, math.pi / 2), (side_m - t, side_m, math.pi),
                      (0, side_m - t, -math.pi / 2)][side])
    return np.array(poses, dtype=float)


def chain(first: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Poses from ``first`` by relative ``steps`` (dead reckoning)."""
    poses = [first]
    for dx, dy, dyaw in steps:
        x, y, yaw = poses[-1]
        c, s = math.cos(yaw), math.sin(yaw)
        poses.append(np.array([x + c * dx - s * dy, y + s * dx + c * dy, yaw + dyaw]))
    return np.array(poses)


def odometry_graph(truth: np.ndarray, seed: int = 0):
    steps = relative_poses(truth[:-1], truth[1:])
    noisy = steps + np.random.default_rng(seed).normal(0, [SIGMA_M, SIGMA_M, SIGMA_RAD],
                                                       steps.shape)
    information = np.diag([SIGMA_M ** -2, SIGMA_M ** -2, SIGMA_RAD ** -2])
    constraints = [Constraint(k, k + 1, tuple(step), information)
                   for k, step in enumerate(noisy)]
    return chain(truth[0], noisy), constraints, information


def position_error(poses: np.ndarray, truth: np.ndarray) -> float:
    return float(np.hypot(*(poses[:, :2] - truth[:, :2]).T).max())


def test_one_loop_constraint_spreads_the_drift_of_the_whole_loop():
    truth = square()
    start, constraints, information = odometry_graph(truth)
    loop = Constraint(0, len(truth) - 1, tuple(relative_poses(truth[:1], truth[-1:])[0]),
                      information)
    solution = optimize(start, constraints + [loop])
    drifted, closed = position_error(start, truth), position_error(solution.poses, truth)
    print(f"dead reckoning {drifted:.3f} m, closed {closed:.3f} m")
    assert drifted > 0.5 and closed < 0.25 * drifted
    assert solution.final_cost < 0.01 * solution.initial_cost
    np.testing.assert_array_equal(solution.poses[0], start[0])  # the graph's frame


def test_a_wrong_loop_bends_the_map_far_less_than_squared_errors_would():
    truth = square()
    start, constraints, information = odometry_graph(truth)
    right = Constraint(0, len(truth) - 1, tuple(relative_poses(truth[:1], truth[-1:])[0]),
                       information)
    wrong = Constraint(5, 25, (1.5, 0.5, 0.3), information)  # a look-alike place
    robust = position_error(optimize(start, constraints + [right, wrong]).poses, truth)
    squared = position_error(
        optimize(start, constraints + [right, wrong], loss_scale=1e6).poses, truth)
    print(f"with a wrong loop: Cauchy {robust:.3f} m, squared {squared:.3f} m")
    assert robust < 0.2 and squared > 3 * robust


def test_a_constraint_blind_along_a_corridor_corrects_only_across_it():
    # three poses along x; the loop says pose 2 is 5 cm to the left of where the chain
    # puts it, and is blind along x (a corridor): only y may move
    information = np.diag([SIGMA_M ** -2, SIGMA_M ** -2, SIGMA_RAD ** -2])
    constraints = [Constraint(0, 1, (1.0, 0.0, 0.0), information),
                   Constraint(1, 2, (1.0, 0.0, 0.0), information),
                   Constraint(0, 2, (5.0, 0.05, 0.0), information * [0.0, 1.0, 1.0])]
    solved = optimize(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float), constraints).poses
    assert abs(solved[2, 0] - 2.0) < 0.01  # along: the chain's 2 m, not the loop's 5 m
    assert 0.01 < solved[2, 1] < 0.05  # across: pulled toward the loop
