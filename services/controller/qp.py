"""Build and solve the linearised MPC-CBF QP (MATH.md section 3), as two separate steps.

Decision vector (delta variables about an operating trajectory xbar (T+1,3), ubar (T,3)):

    z = [dx_0 .. dx_T (3(T+1)),  du_0 .. du_{T-1} (3T),  s_1 .. s_T (slack, optional)]

ProxSuite's form: `min 1/2 z'Hz + g'z  s.t.  A z = b,  l <= C z <= u`. Rows of C, in order:
the input box (3T rows, du_k), the safety rows (T rows, CBF or state), then `s >= 0` when the
problem has slack. Each safety row j gets `+ s_j` on its left side, and the cost
`slack_linear * s_j + slack_quadratic * s_j^2`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Literal

import numpy as np
from proxsuite import proxqp
from scipy.sparse import csc_matrix

from services.controller.barrier import Barrier, evaluate_barrier
from services.controller.config import ControllerSettings
from services.controller.errors import ControllerError, NoSolutionFoundError
from services.foundation.arrays import FloatArray

NX = 3
"""State size: x, y (m), theta (rad)."""
NU = 3
"""Input size: vx, vy (m/s), omega (rad/s), world frame."""


@dataclass(frozen=True, eq=False)
class QpProblem:
    """One linearised MPC QP in ProxSuite's form, with the data it was built from."""

    H: FloatArray
    """Cost Hessian (n,n), diagonal: 2 blkdiag(Q..Q, P, R..R, 2*slack_quadratic*I)."""
    g: FloatArray
    """Cost gradient (n,)."""
    A: FloatArray
    """Equality matrix (3(T+1), n): initial state and dynamics."""
    b: FloatArray
    """Equality right-hand side (3(T+1),)."""
    C: FloatArray
    """Inequality matrix (3T + T [+ T], n): input box, safety rows [, slack >= 0]."""
    l: FloatArray  # noqa: E741 (ProxSuite's name)
    """Inequality lower bounds (rows of C)."""
    u: FloatArray
    """Inequality upper bounds (rows of C), +inf where unbounded."""
    cost_offset: float
    """Constant so that 1/2 z'Hz + g'z + cost_offset is the MPC cost of xbar+dx, ubar+du."""
    horizon: int
    """T (steps)."""
    dt: float
    """Step (s)."""
    kind: Literal["cbf", "state"]
    """Which safety rows: discrete-time CBF, or the classic-MPC state constraint."""
    xbar: FloatArray
    """Operating states (T+1,3) (m, m, rad)."""
    ubar: FloatArray
    """Operating inputs (T,3) (m/s, m/s, rad/s)."""
    x_ref: FloatArray
    """Reference states (T+1,3) the cost pulls towards."""
    h_bar: FloatArray
    """h at the operating states xbar_k (T+1,)."""

    @property
    def n_vars(self) -> int:
        """Length of z."""
        return int(self.H.shape[0])

    @property
    def n_slack(self) -> int:
        """Number of slack variables (0 for the hard QP, else T)."""
        return self.n_vars - NX * (self.horizon + 1) - NU * self.horizon

    @property
    def dx_slice(self) -> slice:
        """Entries of z holding dx_0..dx_T (row-major (T+1,3))."""
        return slice(0, NX * (self.horizon + 1))

    @property
    def du_slice(self) -> slice:
        """Entries of z holding du_0..du_{T-1} (row-major (T,3))."""
        start = NX * (self.horizon + 1)
        return slice(start, start + NU * self.horizon)

    @property
    def slack_slice(self) -> slice:
        """Entries of z holding the slacks (empty without slack)."""
        start = NX * (self.horizon + 1) + NU * self.horizon
        return slice(start, start + self.n_slack)

    @property
    def input_rows(self) -> slice:
        """Rows of C that are the input box."""
        return slice(0, NU * self.horizon)

    @property
    def safety_rows(self) -> slice:
        """Rows of C that are the CBF (or state) constraints.

        Rows of C that are the CBF (or state) constraints; row j is stage k = j (cbf) or
        k = j + 1 (state).
        """
        return slice(NU * self.horizon, NU * self.horizon + self.horizon)

    @property
    def slack_rows(self) -> slice:
        """Rows of C that are `s >= 0` (empty without slack)."""
        start = NU * self.horizon + self.horizon
        return slice(start, start + self.n_slack)

    def unpack(self, z: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Z -> (states (T+1,3) = xbar + dx, inputs (T,3) = ubar + du)."""
        states = self.xbar + z[self.dx_slice].reshape(-1, NX)
        inputs = self.ubar + z[self.du_slice].reshape(-1, NU)
        return states, inputs

    def objective(self, z: FloatArray) -> float:
        """MPC cost (with slack penalty) at z: 1/2 z'Hz + g'z + cost_offset."""
        return float(0.5 * z @ (self.H @ z) + self.g @ z + self.cost_offset)


@dataclass(frozen=True)
class QpWarmStart:
    """Primal and dual guesses for `solve_qp`, sized like the problem."""

    z: FloatArray
    """Primal guess (n,)."""
    y: FloatArray
    """Equality multipliers (rows of A)."""
    w: FloatArray
    """Inequality multipliers (rows of C)."""


@dataclass(frozen=True, eq=False)
class QpSolution:
    """What the solver returned for one QpProblem."""

    z: FloatArray
    """Primal solution (n,)."""
    y: FloatArray
    """Equality multipliers (rows of A)."""
    w: FloatArray
    """Inequality multipliers (rows of C)."""
    status: str
    """ProxSuite status name, e.g. 'PROXQP_SOLVED', 'PROXQP_MAX_ITER_REACHED'."""
    iterations: int
    """Solver iterations."""
    solve_ms: float
    """Wall time of init + solve (ms)."""
    objective: float
    """MPC cost at z (1/2 z'Hz + g'z + cost_offset)."""
    max_slack: float
    """Largest slack (units of h); 0 without slack."""
    states: FloatArray
    """Planned states (T+1,3)."""
    inputs: FloatArray
    """Planned inputs (T,3)."""

    @property
    def solved(self) -> bool:
        """True when ProxSuite reported PROXQP_SOLVED."""
        return self.status == "PROXQP_SOLVED"


@lru_cache(maxsize=32)
def _equalities(horizon: int, dt: float, n_vars: int) -> FloatArray:
    """A (3(T+1), n): dx_0 = .,  dx_{k+1} - dx_k - dt du_k = . (read-only, cached)."""
    T = horizon
    n_dx = NX * (T + 1)
    A = np.zeros((n_dx, n_vars))
    A[:, :n_dx] = np.eye(n_dx)
    A[NX:, : n_dx - NX] -= np.eye(n_dx - NX)
    A[NX:, n_dx : n_dx + NU * T] = -dt * np.eye(NU * T)
    A.setflags(write=False)
    return A


def rollout(x_t: FloatArray, inputs: FloatArray, dt: float) -> FloatArray:
    """Single-integrator states (T+1,3) from x_t (3,) under inputs (T,3): x_{k+1} = x_k + dt u_k."""
    return np.vstack([x_t, x_t + dt * np.cumsum(inputs, axis=0)])


def build_qp(
    x_t: FloatArray,
    x_ref: FloatArray,
    xbar: FloatArray,
    ubar: FloatArray,
    barrier: Barrier,
    settings: ControllerSettings,
    *,
    slack: bool = False,
) -> QpProblem:
    """Linearise the MPC-CBF about (xbar, ubar) and return the QP in delta variables.

    x_t (3,) current state; x_ref (3,) or (T+1,3) reference (theta already unwrapped next to
    xbar's); xbar (T+1,3), ubar (T,3) operating trajectory (world frame; need not obey the
    dynamics, the equalities absorb the defect). `settings.controller` picks CBF or state rows;
    `slack=True` adds one nonnegative, penalised slack per safety row.
    Raises ControllerError on a wrong shape or a non-finite input or barrier value.
    """
    T = settings.horizon
    dt = settings.dt
    x_t = _as_array("x_t", x_t, (NX,))
    xbar = _as_array("xbar", xbar, (T + 1, NX))
    ubar = _as_array("ubar", ubar, (T, NU))
    ref = np.asarray(x_ref, dtype=np.float64)
    if ref.shape == (NX,):
        ref = np.broadcast_to(ref, (T + 1, NX))
    x_ref = _as_array("x_ref", ref, (T + 1, NX))

    n_dx, n_du, n_s = NX * (T + 1), NU * T, (T if slack else 0)
    n = n_dx + n_du + n_s
    dx_cols = np.arange(n_dx).reshape(T + 1, NX)
    du_cols = n_dx + np.arange(n_du).reshape(T, NU)

    # Barrier at the operating states and at the one-step predictions xbar_k + dt ubar_k.
    xplus = xbar[:-1, :2] + dt * ubar[:, :2]
    h_all, grad_all = evaluate_barrier(barrier, np.vstack([xbar[:, :2], xplus]))
    h_bar, grad_bar = h_all[: T + 1], grad_all[: T + 1]
    h_plus, grad_plus = h_all[T + 1 :], grad_all[T + 1 :]

    # Cost.
    Q = np.asarray(settings.Q)
    R = np.asarray(settings.R)
    P = np.asarray(settings.P)
    wx = np.vstack([np.tile(Q, (T, 1)), P])  # (T+1,3)
    ex = xbar - x_ref
    h_diag = np.concatenate(
        [2.0 * wx.ravel(), np.tile(2.0 * R, T), np.full(n_s, 2.0 * settings.slack_quadratic)]
    )
    H = np.diag(h_diag)
    g = np.concatenate(
        [2.0 * (wx * ex).ravel(), 2.0 * (R * ubar).ravel(), np.full(n_s, settings.slack_linear)]
    )
    cost_offset = float(np.sum(wx * ex * ex) + np.sum(R * ubar * ubar))

    # Equalities.
    A = _equalities(T, dt, n)
    b = np.concatenate([x_t - xbar[0], (xbar[:-1] + dt * ubar - xbar[1:]).ravel()])

    # Inequalities: input box, safety rows, slack >= 0.
    m = n_du + T + n_s
    C = np.zeros((m, n))
    l = np.empty(m)  # noqa: E741
    u = np.empty(m)
    C[:n_du, n_dx : n_dx + n_du] = np.eye(n_du)
    u_max = np.asarray(settings.u_max)
    l[:n_du] = (-u_max - ubar).ravel()
    u[:n_du] = (u_max - ubar).ravel()
    rows = n_du + np.arange(T)
    if settings.controller == "cbf":
        one_minus = 1.0 - settings.gamma_bar
        C[rows[:, None], dx_cols[:T, :2]] = grad_plus - one_minus * grad_bar[:T]
        C[rows[:, None], du_cols[:, :2]] = dt * grad_plus
        l[rows] = -(h_plus - one_minus * h_bar[:T])
    else:
        C[rows[:, None], dx_cols[1:, :2]] = grad_bar[1:]
        l[rows] = -h_bar[1:]
    u[rows] = np.inf
    if slack:
        s_cols = n_dx + n_du + np.arange(T)
        C[rows, s_cols] = 1.0
        s_rows = n_du + T + np.arange(T)
        C[s_rows, s_cols] = 1.0
        l[s_rows] = 0.0
        u[s_rows] = np.inf

    return QpProblem(
        H=H,
        g=g,
        A=A,
        b=b,
        C=C,
        l=l,
        u=u,
        cost_offset=cost_offset,
        horizon=T,
        dt=dt,
        kind=settings.controller,
        xbar=xbar,
        ubar=ubar,
        x_ref=x_ref,
        h_bar=h_bar,
    )


def solve_qp(
    problem: QpProblem,
    warm_start: QpWarmStart | None = None,
    *,
    max_iter: int = 100,
    eps_abs: float = 1e-6,
    backend: Literal["dense", "sparse", "condensed"] = "dense",
) -> QpSolution:
    """Solve ``problem`` with ProxSuite, iterations capped, no preconditioning (SI scaled).

    ``backend``: 'dense' is proxqp.dense (diagonal Hessian), 'sparse' proxqp.sparse on CSC
    copies of H, A, C, 'condensed' the inputs-only form (:mod:`.condensed`, a measured
    peer). A ``warm_start`` of the right size starts the solver from its guesses, else
    from the equality-constrained one. Raises NoSolutionFoundError(problem, solution)
    unless ProxSuite reports PROXQP_SOLVED.
    """
    n, n_eq, n_in = problem.n_vars, problem.A.shape[0], problem.C.shape[0]
    start = time.perf_counter()
    qp: Any
    if backend == "condensed":
        from services.controller.condensed import solve_condensed

        z, y, w, status, iters = solve_condensed(problem, warm_start, max_iter, eps_abs)
        return _solution(problem, z, y, w, status, iters, start)
    if backend == "dense":
        qp = proxqp.dense.QP(n, n_eq, n_in, False, proxqp.dense.HessianType.Diagonal)
        H, A, C = problem.H, problem.A, problem.C
    elif backend == "sparse":
        qp = proxqp.sparse.QP(n, n_eq, n_in)
        H, A, C = (csc_matrix(M) for M in (problem.H, problem.A, problem.C))
    else:
        raise ControllerError(f"backend must be 'dense' or 'sparse', got {backend!r}")
    qp.settings.eps_abs = eps_abs
    qp.settings.eps_rel = 0.0
    qp.settings.max_iter = max_iter
    qp.settings.verbose = False
    use_warm = warm_start is not None and _fits(warm_start, n, n_eq, n_in)
    if use_warm:
        qp.settings.initial_guess = proxqp.InitialGuess.WARM_START
    qp.init(H, problem.g, A, problem.b, C, problem.l, problem.u, compute_preconditioner=False)
    if use_warm:
        assert warm_start is not None
        qp.solve(warm_start.z, warm_start.y, warm_start.w)
    else:
        qp.solve()
    info = qp.results.info
    return _solution(
        problem,
        np.array(qp.results.x, dtype=np.float64),
        np.array(qp.results.y, dtype=np.float64),
        np.array(qp.results.z, dtype=np.float64),
        str(info.status.name),
        int(info.iter),
        start,
    )


def _solution(
    problem: QpProblem,
    z: FloatArray,
    y: FloatArray,
    w: FloatArray,
    status: str,
    iters: int,
    start: float,
) -> QpSolution:
    solve_ms = 1e3 * (time.perf_counter() - start)
    states, inputs = problem.unpack(z)
    max_slack = float(np.max(z[problem.slack_slice], initial=0.0))
    solution = QpSolution(
        z=z,
        y=y,
        w=w,
        status=status,
        iterations=iters,
        solve_ms=solve_ms,
        objective=problem.objective(z) if np.all(np.isfinite(z)) else float("nan"),
        max_slack=max_slack,
        states=states,
        inputs=inputs,
    )
    if not solution.solved or not np.all(np.isfinite(z)):
        raise NoSolutionFoundError(problem, solution)
    return solution


def constraint_violation(problem: QpProblem, z: FloatArray) -> float:
    """Largest violation of `problem`'s equalities and inequalities at z (0 if feasible)."""
    eq = np.abs(problem.A @ z - problem.b)
    cz = problem.C @ z
    lo = problem.l - cz
    hi = cz - problem.u
    return float(max(np.max(eq, initial=0.0), np.max(lo, initial=0.0), np.max(hi, initial=0.0)))


def _fits(ws: QpWarmStart, n: int, n_eq: int, n_in: int) -> bool:
    return ws.z.shape == (n,) and ws.y.shape == (n_eq,) and ws.w.shape == (n_in,)


def _as_array(name: str, value: FloatArray, shape: tuple[int, ...]) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ControllerError(f"{name} has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise ControllerError(f"{name} is not finite")
    return arr
