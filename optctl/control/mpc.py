"""Linear time-varying MPC steering: casadi builds the model once, OSQP solves every step.

State (path-frame errors and the actual speeds behind the actuator lag)
``xi = (e_s, e_d, e_psi, v, w)``, input the commanded ``(v_c, w_c)``; the reference moves
with speed v_r and spin w_r, so in its frame

    e_s' = v cos e_psi - v_r + w_r e_d,   e_d' = v sin e_psi - w_r e_s,   e_psi' = w - w_r,
    v' = (v_c - v)/tau,   w' = (w_c - w)/tau.

casadi discretises this (RK4) and generates, once, one function over the horizon that
returns every stage's linearisation xi+ ≈ A_k xi + B_k u + c_k and the condensed prediction;
it is compiled to C once per model (cached on disk) and called through casadi's zero-copy
buffer API. The input reference is v_r + tau·dv_r/dt (what makes the lagged speed follow
v_r), and the actual speeds come from the lag model run on our own commands (no noisy speed
estimate in the loop). Each step linearises around the last predicted trajectory,
condenses the states out (the QP is
then over the 2·N inputs only, which OSQP converges on in a few iterations), writes the new
Hessian into OSQP's matrix data in place (``update(Px=..., q=..., l=..., u=...)``; the
constraint matrix is fixed), warm-starts from the last solution and solves. Limits: speed,
spin, their rates and both wheel speeds |v ± w·track/2|. When OSQP fails, reports
infeasibility or runs over its time budget, Newman's law steers instead and the reason is
counted in :attr:`MpcController.fallbacks`. :meth:`MpcController.set_solve_hook` is the one
documented way to make a solve fail on purpose (fault injection, tests): the hook runs where
OSQP would solve and may return a :class:`SolveStatus` failure in its place.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import math
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import casadi as ca
import numpy as np
import osqp
from scipy import sparse

from optctl.control.control_laws import (
    Command,
    ControlLimits,
    LinearLaw,
    Pose,
    Reference,
    path_errors,
    saturate,
)

NX, NU = 5, 2
log = logging.getLogger("optctl.control.mpc")


class SolveStatus(Enum):
    """How one MPC solve ended; the failures are the keys of ``MpcController.fallbacks``."""

    SOLVED = "solved"
    FAILED = "solver_failed"  # no usable solution (iteration limit, NaN, ...)
    INFEASIBLE = "infeasible"
    OVER_BUDGET = "over_budget"  # OSQP ran into its time limit


#: a solve hook: called where OSQP would solve; a failure status replaces the solve,
#: None lets OSQP solve
SolveHook = Callable[[], "SolveStatus | None"]


@dataclass(frozen=True, slots=True)
class MpcWeights:
    """Stage weights on (e_s, e_d, e_psi), on input tracking and on input rates."""

    following: float = 20.0
    lateral: float = 400.0
    heading: float = 20.0
    terminal_factor: float = 5.0
    speed: float = 0.5
    spin: float = 0.2
    speed_rate: float = 2.0
    spin_rate: float = 0.5


def build_linearization(dt_s: float, lag_s: float, substeps: int = 2):
    """A casadi Function (xi, u, p) -> (A, B, c) for one stage, p = (v_r, w_r);
    xi+ ≈ A xi + B u + c, exact at the given point."""
    xi = ca.SX.sym("xi", NX)
    u = ca.SX.sym("u", NU)
    p = ca.SX.sym("p", 2)

    def f(x):
        e_s, e_d, e_psi, v, w = x[0], x[1], x[2], x[3], x[4]
        v_r, w_r = p[0], p[1]
        return ca.vertcat(v * ca.cos(e_psi) - v_r + w_r * e_d, v * ca.sin(e_psi) - w_r * e_s,
                          w - w_r, (u[0] - v) / lag_s, (u[1] - w) / lag_s)

    h = dt_s / substeps
    x = xi
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    a = ca.jacobian(x, xi)
    b = ca.jacobian(x, u)
    c = x - a @ xi - b @ u
    return ca.Function("stage", [xi, u, p], [ca.densify(a), ca.densify(b), c])


@functools.lru_cache(maxsize=8)
def horizon_function(horizon: int, dt_s: float, lag_s: float):
    """(xi0, x_lin, u_lin, p) -> (G, f, A, B, c) over the whole horizon, built once.

    Stage k is linearised at column k of ``x_lin``/``u_lin`` with reference ``p[:, k]``;
    the predicted states 1..N are then X = G·U + f (the condensed dynamics). Compiled to C
    when a compiler is present (microseconds per call), else run by casadi's interpreter.
    """
    stage = build_linearization(dt_s, lag_s, substeps=max(1, math.ceil(dt_s / lag_s)))
    n = horizon
    xi0 = ca.SX.sym("xi0", NX)
    x_lin = ca.SX.sym("x_lin", NX, n)
    u_lin = ca.SX.sym("u_lin", NU, n)
    p = ca.SX.sym("p", NU, n)
    a_all, b_all, c_all, g_rows, f_rows = [], [], [], [], []
    g_prev = ca.SX.zeros(NX, NU * n)
    f_prev = xi0
    for k in range(n):
        a, b, c = stage(x_lin[:, k], u_lin[:, k], p[:, k])
        g_k = a @ g_prev
        g_k[:, NU * k:NU * k + NU] = g_k[:, NU * k:NU * k + NU] + b
        f_prev = a @ f_prev + c
        g_prev = g_k
        a_all.append(a)
        b_all.append(b)
        c_all.append(c)
        g_rows.append(g_k)
        f_rows.append(f_prev)
    outputs = [ca.densify(ca.vertcat(*g_rows)), ca.vertcat(*f_rows), ca.horzcat(*a_all),
               ca.horzcat(*b_all), ca.horzcat(*c_all)]
    function = ca.Function("mpc_horizon", [xi0, x_lin, u_lin, p], outputs)
    try:
        return _compiled(function)
    except (OSError, RuntimeError, subprocess.CalledProcessError) as problem:
        log.warning("no compiled MPC linearisation (%s); casadi interprets it (slower)",
                    str(problem).splitlines()[0] if str(problem) else type(problem).__name__)
        return function


def _compiled(function):
    """``function`` as C compiled once into a shared library, cached across processes.

    The cache file is named by a hash of the generated source, so a changed model never
    loads a stale library; it is written under a temporary name and renamed (atomic), so
    concurrent processes (parallel tests) cannot load a half-written file.
    """
    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        raise OSError("no C compiler on PATH")
    cache = Path(os.environ.get("OPTCTL_CACHE_DIR",
                                Path(tempfile.gettempdir()) / "optctl-casadi"))
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache) as work:
        generator = ca.CodeGenerator("model.c", {"with_header": False})
        generator.add(function)
        source = Path(generator.generate(work + os.sep))
        digest = hashlib.sha256(source.read_bytes()).hexdigest()[:16]
        library = cache / f"{function.name()}_{digest}.so"
        if not library.exists():
            partial = Path(work) / "model.so"
            subprocess.run([compiler, "-O1", "-shared", "-fPIC", str(source), "-o",
                            str(partial)], check=True, capture_output=True)
            os.replace(partial, library)
    return ca.external(function.name(), str(library))


@dataclass
class MpcController:
    """The MPC behind the :class:`~optctl.control_laws.Controller` interface."""

    limits: ControlLimits
    horizon: int = 20
    dt_s: float = 0.05
    lag_s: float = 0.1
    weights: MpcWeights = field(default_factory=MpcWeights)
    time_budget_s: float = 0.010
    max_iter: int = 400
    fallback: LinearLaw | None = None
    name: str = "mpc"

    def __post_init__(self):
        n = self.horizon
        self.fallback = self.fallback or LinearLaw(self.limits)
        self.fallbacks = {s.value: 0 for s in SolveStatus if s is not SolveStatus.SOLVED}
        #: solved steps that as a whole took longer than the budget (used all the same)
        self.late_solves = 0
        self.solves = 0
        self.last_status: SolveStatus | None = None
        self._solve_hook: SolveHook | None = None
        self._function = horizon_function(n, self.dt_s, self.lag_s)
        buffer, self._evaluate = self._function.buffer()
        # casadi is column-major: an (r, c) casadi matrix is a C-ordered (c, r) array
        self._xi0 = np.zeros(NX)
        self._x_lin = np.zeros((n, NX))
        self._u_lin = np.zeros((n, NU))
        self._p_ref = np.zeros((n, NU))
        self._g_out = np.zeros((NU * n, NX * n))  # G transposed
        self._f_out = np.zeros(NX * n)
        self._a_out = np.zeros((n * NX, NX))  # A_k transposed, stacked
        self._b_out = np.zeros((n * NU, NX))
        self._c_out = np.zeros((n, NX))
        for i, array in enumerate((self._xi0, self._x_lin, self._u_lin, self._p_ref)):
            buffer.set_arg(i, memoryview(array))
        for i, array in enumerate((self._g_out, self._f_out, self._a_out, self._b_out,
                                   self._c_out)):
            buffer.set_res(i, memoryview(array))
        self._buffer = buffer  # keeps the memory views alive
        # the per-step QP update works in these (same layouts as the expressions they
        # replace, so BLAS takes the same paths and the results are the same to the bit)
        self._u_ref = np.zeros((n, NU))
        self._gw = np.empty_like(self._g_out.T)
        self._hessian = np.zeros((NU * n, NU * n))
        self._alpha = 1.0 - math.exp(-self.limits.dt_s / self.lag_s)
        self._build_qp()
        self._x_bar = None  # states (n, NX) and inputs (n, NU) predicted by the last solve
        self._u_bar = None
        self._warm = None
        self.speed_est = 0.0  # actual speed/spin behind the lag, from our own commands
        self.spin_est = 0.0
        self.last_stage = None  # (xi0, u_ref, u_prev) of the last step

    # -- QP structure ------------------------------------------------------------------------
    def _build_qp(self) -> None:
        n, lim, w = self.horizon, self.limits, self.weights
        m = NU * n
        eye = sparse.identity(m, format="csc")
        diff = sparse.identity(m, format="lil")
        for k in range(1, n):
            for j in range(NU):
                diff[NU * k + j, NU * (k - 1) + j] = -1.0
        half = 0.5 * lim.track_width_m
        wheel = sparse.lil_matrix((m, m))
        for k in range(n):
            wheel[2 * k, NU * k], wheel[2 * k, NU * k + 1] = 1.0, half
            wheel[2 * k + 1, NU * k], wheel[2 * k + 1, NU * k + 1] = 1.0, -half
        self._a_matrix = sparse.vstack([eye, diff.tocsc(), wheel.tocsc()], format="csc")
        self.n_var, self.n_con = m, 3 * m
        self._l = np.concatenate([
            np.tile([lim.min_speed_mps, -lim.max_spin_radps], n),
            np.tile([-lim.max_decel_mps2 * self.dt_s, -lim.max_spin_accel_radps2 * self.dt_s],
                    n),
            np.full(m, -lim.max_wheel_speed_mps)])
        self._u_vec = np.concatenate([
            np.tile([lim.max_speed_mps, lim.max_spin_radps], n),
            np.tile([lim.max_accel_mps2 * self.dt_s, lim.max_spin_accel_radps2 * self.dt_s],
                    n),
            np.full(m, lim.max_wheel_speed_mps)])
        # the first move comes one command period after the last command, not one MPC step
        first = slice(m, m + NU)
        self._rate_lo0 = self._l[first] * (lim.dt_s / self.dt_s)
        self._rate_hi0 = self._u_vec[first] * (lim.dt_s / self.dt_s)
        # cost weights: states (terminal scaled) and the input/rate quadratic part
        q = np.array([w.following, w.lateral, w.heading, 0.0, 0.0])
        q_stack = np.tile(q, (n, 1))
        q_stack[-1] *= w.terminal_factor
        self._q_sqrt = np.sqrt(q_stack.reshape(-1))[:, None]
        self._r = np.tile([w.speed, w.spin], n)
        self._s = np.array([w.speed_rate, w.spin_rate])
        s_full = np.tile(self._s, n)
        rate = diff.tocsc().T @ sparse.diags(s_full) @ diff.tocsc()
        self._h_fixed = (sparse.diags(self._r) + rate).toarray()
        upper = sparse.triu(np.ones((m, m)), format="csc")
        self._triu_rows = upper.indices.copy()
        self._triu_cols = np.repeat(np.arange(m), np.diff(upper.indptr))
        self._p_matrix = sparse.csc_matrix(
            (self._h_fixed[self._triu_rows, self._triu_cols] + 1.0, upper.indices,
             upper.indptr), shape=(m, m))
        self._triu_flat = self._triu_rows * m + self._triu_cols
        self._new_solver()

    def _new_solver(self) -> None:
        s = self._osqp_status = osqp.SolverStatus
        # status sets as plain ints: a set lookup, not an enum comparison per status
        self._infeasible = frozenset(int(v) for v in (
            s.OSQP_PRIMAL_INFEASIBLE, s.OSQP_PRIMAL_INFEASIBLE_INACCURATE,
            s.OSQP_DUAL_INFEASIBLE, s.OSQP_DUAL_INFEASIBLE_INACCURATE))
        self._time_limit = int(s.OSQP_TIME_LIMIT_REACHED)
        self._solved = frozenset((int(s.OSQP_SOLVED), int(s.OSQP_SOLVED_INACCURATE)))
        self.solver = osqp.OSQP()
        self.solver.setup(self._p_matrix, np.zeros(self.n_var), self._a_matrix, self._l,
                          self._u_vec, verbose=False, warm_starting=True, polishing=False,
                          eps_abs=1e-3, eps_rel=1e-3, max_iter=self.max_iter,
                          time_limit=self.time_budget_s, check_termination=5,
                          adaptive_rho_interval=25, rho=0.5)

    # -- one step ----------------------------------------------------------------------------
    def _linearize(self, xi0: np.ndarray):
        """Condensed dynamics (G, f) around the last prediction (the reference when cold);
        the reference is already in ``_p_ref``/``_u_ref``."""
        if self._x_bar is None:
            self._x_lin[:, :3] = 0.0
            self._x_lin[:, 3:] = self._p_ref
            self._u_lin[:] = self._u_ref
        else:
            self._x_lin[1:] = self._x_bar[:-1]
            self._u_lin[:] = self._u_bar
        self._x_lin[0] = xi0
        self._xi0[:] = xi0
        self._evaluate()
        return self._g_out.T, self._f_out

    def stages(self):
        """(A, B, c) of the last linearisation as (n, NX, NX), (n, NX, NU), (n, NX)."""
        n = self.horizon
        return (self._a_out.reshape(n, NX, NX).transpose(0, 2, 1).copy(),
                self._b_out.reshape(n, NU, NX).transpose(0, 2, 1).copy(), self._c_out.copy())

    def command(self, pose: Pose, ref: Reference, last: tuple[float, float]) -> Command:
        start = time.perf_counter()
        n = self.horizon
        e_s, e_d, e_psi = path_errors(pose, ref)
        alpha = self._alpha
        self.speed_est += alpha * (last[0] - self.speed_est)
        self.spin_est += alpha * (last[1] - self.spin_est)
        xi0 = np.array([e_s, e_d, e_psi, self.speed_est, self.spin_est])
        x_ref, u_ref = self._p_ref, self._u_ref
        x_ref[:, 0] = ref.speed[:n]
        x_ref[:, 1] = ref.spin_rate[:n]
        # the command that makes the lagged speeds follow the reference: v + tau·dv/dt
        u_ref[:] = x_ref
        u_ref[:-1] += (self.lag_s / self.dt_s) * (x_ref[1:] - x_ref[:-1])
        last_arr = np.array(last, dtype=float)
        g, f = self._linearize(xi0)
        gw = np.multiply(self._q_sqrt, g, out=self._gw)
        hessian = np.matmul(gw.T, gw, out=self._hessian)
        hessian += self._h_fixed
        gradient = gw.T @ (self._q_sqrt[:, 0] * f) - self._r * u_ref.reshape(-1)
        gradient[:NU] -= self._s * last_arr
        lower, upper = self._l, self._u_vec
        m = NU * n
        lower[m:m + NU] = self._rate_lo0 + last_arr
        upper[m:m + NU] = self._rate_hi0 + last_arr
        self.last_stage = (xi0, u_ref.copy(), last_arr)
        self.solver.update(Px=hessian.take(self._triu_flat), q=gradient, l=lower, u=upper)
        if self._warm is not None:
            self.solver.warm_start(x=self._warm[0], y=self._warm[1])
        forced = self._solve_hook() if self._solve_hook is not None else None
        if forced is not None and forced is not SolveStatus.SOLVED:
            result, reason = None, forced.value
        else:
            result = self.solver.solve(raise_error=False)
            reason = self._failure(result.info.status_val, result.x)
        self.solves += 1
        self.last_status = SolveStatus.SOLVED if reason is None else SolveStatus(reason)
        if reason is not None:
            self.fallbacks[reason] += 1
            self.reset()
            out = self.fallback.command(pose, ref, last)
            return Command(out.speed, out.spin, f"fallback:{reason}",
                           (time.perf_counter() - start) * 1e3)
        if time.perf_counter() - start > self.time_budget_s:
            self.late_solves += 1
        z = result.x
        self._u_bar = z.reshape(n, NU)
        self._x_bar = (g @ z + f).reshape(n, NX)
        self._warm = (z, result.y)
        speed, spin = saturate(float(z[0]), float(z[1]), last, self.limits)
        return Command(speed, spin, self.name, (time.perf_counter() - start) * 1e3)

    def _failure(self, status, z) -> str | None:
        """Why a solve is unusable, or None. Over budget is OSQP's own time limit: the
        solver ran out of time. A solution found is used even when the step as a whole ran
        long (the interpreter busy with other nodes' threads before the solve): the law that
        would replace it comes no sooner, and the executor's ``timing`` reports the step's
        lateness."""
        status = int(status)
        if status in self._infeasible:
            return "infeasible"
        if status == self._time_limit:
            return "over_budget"
        if status not in self._solved or z is None or not np.all(np.isfinite(z)):
            return "solver_failed"
        return None

    def set_solve_hook(self, hook: SolveHook | None) -> None:
        """Install ``hook`` (None removes it): called at every step just before OSQP would
        solve (the QP already updated and warm-started); when it returns a failure status
        the solve is skipped and the step falls back exactly as on that failure, counted in
        :attr:`fallbacks`."""
        self._solve_hook = hook

    def reset(self) -> None:
        self._x_bar = self._u_bar = self._warm = None
