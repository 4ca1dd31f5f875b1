"""The MPC's casadi model: the compiled, condensed horizon equals the stage recursion."""

import math

import numpy as np

from optctl.control.mpc import build_linearization, horizon_function


def test_condensed_horizon_matches_stage_by_stage_prediction():
    n = 20
    horizon = horizon_function(n, 0.05, 0.1)
    stage = build_linearization(0.05, 0.1, 1)
    rng = np.random.default_rng(0)
    xi0 = rng.normal(size=5) * 0.1
    x_lin, u, p = rng.normal(size=(5, n)) * 0.1, rng.normal(size=(2, n)), rng.normal(size=(2, n))
    g, f, *_ = (np.asarray(o) for o in horizon(xi0, x_lin, u, p))
    predicted = (g @ u.T.reshape(-1) + f[:, 0]).reshape(n, 5)
    x = xi0
    for k in range(n):
        a, b, c = (np.asarray(o) for o in stage(x_lin[:, k], u[:, k], p[:, k]))
        x = a @ x + b @ u[:, k] + c[:, 0]
        assert np.allclose(predicted[k], x, atol=1e-12)


def test_heading_error_integrates_the_lagged_spin():
    stage = build_linearization(0.05, 0.1, 1)
    xi, u, p = np.array([0.0, 0.1, 0.2, 0.8, 0.1]), np.array([0.8, 0.3]), np.array([0.8, 0.2])
    a, b, c = (np.asarray(o) for o in stage(xi, u, p))
    at = a @ xi + b @ u + c[:, 0]  # exact at the linearisation point
    # e_psi' = w - w_r over 0.05 s, with w relaxing to 0.3 through the 0.1 s lag
    assert math.isclose(at[2] - xi[2], 0.05 * (0.1 - 0.2) + (0.3 - 0.1) * (0.05 - 0.1 * (
        1 - math.exp(-0.5))), abs_tol=2e-5)
    # and the actual spin relaxes toward the command through the lag (RK4, h/tau = 0.5)
    assert math.isclose(at[4], 0.3 + (0.1 - 0.3) * math.exp(-0.5), abs_tol=1e-4)
