"""A 2-D pose graph: poses (x, y in m, yaw in rad) joined by relative-pose constraints, and
the poses that disagree least with all of them.

Each constraint says where pose ``j`` is seen from pose ``i`` (in ``i``'s frame) and how
sure that is (a 3x3 information matrix, possibly singular: a corridor's match says nothing
along it). The solution minimises the sum of the constraints' squared Mahalanobis errors
under a Cauchy loss ``loss_scale`` sigmas wide, so one wrong loop constraint bends the map
far less than a squared error would let it; the first pose is held where it is (the
graph's frame).

The solver is Gauss–Newton, Levenberg-damped, on the analytic sparse Jacobian, the
Cauchy loss by iteratively reweighted least squares, each step's normal equations solved
by scipy's sparse ``spsolve``. gtsam or g2o would solve the same problem; a log's graph
(hundreds to a few thousand nodes) solves in well under a second here, and scipy is already
a core dependency where gtsam would be a large compiled one for this one function.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from optctl.core.geometry import wrap_angle


@dataclass(frozen=True)
class Constraint:
    """Pose ``j`` seen from pose ``i``: ``relative`` (x, y, yaw) in ``i``'s frame, with its
    3x3 ``information`` (inverse covariance; singular along unobserved directions)."""

    i: int
    j: int
    relative: tuple[float, float, float]
    information: np.ndarray


def square_root(information: np.ndarray) -> np.ndarray:
    """``W`` with ``W.T @ W == information`` (symmetric, positive semi-definite)."""
    values, vectors = np.linalg.eigh(0.5 * (information + information.T))
    return np.sqrt(np.clip(values, 0.0, None))[:, None] * vectors.T


def relative_poses(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a[k]⁻¹ ⊕ b[k]`` for pose arrays (N, 3)."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[:, 2] - a[:, 2])])


@dataclass(frozen=True)
class GraphSolution:
    poses: np.ndarray  # (N, 3)
    initial_cost: float  # half the sum of squared whitened errors (before the loss)
    final_cost: float
    iterations: int


def optimize(poses: np.ndarray, constraints: list[Constraint], loss_scale: float = 3.0,
             max_iterations: int = 50) -> GraphSolution:
    """The poses (N, 3) that best agree with ``constraints``, starting from ``poses``, the
    first one held fixed."""
    poses = np.asarray(poses, dtype=np.float64)
    n = len(poses)
    if n < 2 or not constraints:
        return GraphSolution(poses.copy(), 0.0, 0.0, 0)
    first = np.array([c.i for c in constraints])
    second = np.array([c.j for c in constraints])
    measured = np.array([c.relative for c in constraints], dtype=np.float64)
    weights = np.array([square_root(c.information) for c in constraints])  # (M, 3, 3)
    m = len(constraints)

    def full(free: np.ndarray) -> np.ndarray:
        return np.vstack([poses[:1], free.reshape(n - 1, 3)])

    def errors(x: np.ndarray) -> np.ndarray:
        e = relative_poses(x[first], x[second]) - measured
        e[:, 2] = wrap_angle(e[:, 2])
        return e

    def residuals(free: np.ndarray) -> np.ndarray:
        return np.einsum("mkl,ml->mk", weights, errors(full(free))).ravel()

    rows = np.arange(3 * m).reshape(m, 3)

    def jacobian(free: np.ndarray):
        x = full(free)
        a, b = x[first], x[second]
        c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
        rel = relative_poses(a, b)
        one, zero = np.ones(m), np.zeros(m)
        # d(relative)/d(a) and d(relative)/d(b), (M, 3, 3)
        d_a = np.stack([np.stack([-c, -s, rel[:, 1]], 1), np.stack([s, -c, -rel[:, 0]], 1),
                        np.stack([zero, zero, -one], 1)], 1)
        d_b = np.stack([np.stack([c, s, zero], 1), np.stack([-s, c, zero], 1),
                        np.stack([zero, zero, one], 1)], 1)
        blocks = []
        for node, d in ((first, d_a), (second, d_b)):
            block = np.einsum("mkl,mlj->mkj", weights, d)
            keep = node > 0  # the first pose is fixed
            cols = 3 * (node[keep] - 1)[:, None] + np.arange(3)
            blocks.append((np.repeat(rows[keep], 3, axis=1).ravel(),
                           np.tile(cols, 3).ravel(), block[keep].ravel()))
        r, col, v = (np.concatenate(parts) for parts in zip(*blocks, strict=True))
        return scipy.sparse.csr_matrix((v, (r, col)), shape=(3 * m, 3 * (n - 1)))

    x = poses[1:].ravel().copy()
    r = residuals(x)
    initial = 0.5 * float(r @ r)
    cost, damping, iterations = robust_cost(r, loss_scale), 1e-4, 0
    while iterations < max_iterations:
        iterations += 1
        # iteratively reweighted Gauss-Newton (Levenberg-damped) on the Cauchy loss
        weight = np.repeat(cauchy_weights(r.reshape(m, 3), loss_scale), 3)
        jac = jacobian(x)
        normal = (jac.T @ scipy.sparse.diags(weight) @ jac).tocsc()
        gradient = jac.T @ (weight * r)
        diagonal = scipy.sparse.diags(normal.diagonal() + 1e-9)
        while True:
            step = scipy.sparse.linalg.spsolve(normal + damping * diagonal, -gradient)
            trial = x + step
            trial_r = residuals(trial)
            trial_cost = robust_cost(trial_r, loss_scale)
            if trial_cost <= cost or damping > 1e6:
                break
            damping *= 10
        if trial_cost > cost:
            break
        improvement = cost - trial_cost
        x, r, cost = trial, trial_r, trial_cost
        damping = max(damping / 10, 1e-9)
        if improvement <= 1e-6 * max(cost, 1e-12) or np.abs(step).max() < 1e-6:
            break
    solved = full(x)
    solved[:, 2] = wrap_angle(solved[:, 2])
    return GraphSolution(solved, initial, 0.5 * float(r @ r), iterations)


def cauchy_weights(residuals: np.ndarray, scale: float) -> np.ndarray:
    """IRLS weights of the Cauchy loss for constraints' whitened errors (M, 3)."""
    return 1.0 / (1.0 + np.sum(residuals ** 2, axis=1) / scale ** 2)


def robust_cost(residuals: np.ndarray, scale: float) -> float:
    squared = np.sum(residuals.reshape(-1, 3) ** 2, axis=1)
    return 0.5 * scale ** 2 * float(np.sum(np.log1p(squared / scale ** 2)))
