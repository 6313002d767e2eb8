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
from functools import cached_property, lru_cache
from typing import Any, Literal, get_args

import numpy as np
from proxsuite import proxqp
from scipy.sparse import csc_matrix

from services.controller.barrier import Barrier, BarrierSample, evaluate_barrier
from services.controller.config import ControllerSettings
from services.controller.errors import ControllerError, NoSolutionFoundError
from services.foundation.arrays import FloatArray, Int32Array, IntArray

QpBackend = Literal["dense", "sparse", "condensed", "condensed_sparse", "condensed_daqp"]
"""Solvers of `solve_qp` (the controller's setting offers those a controller may use)."""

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
    C_csc: csc_matrix
    """Inequality matrix (3T + T [+ T], n) in CSC form (exact zeros not stored): input box,
    safety rows [, slack >= 0]; ``C`` is the dense form."""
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
    H_csc: csc_matrix
    """H in CSC form (shared by every problem of one horizon and weights: do not modify)."""
    A_csc: csc_matrix
    """A in CSC form (shared by every problem of one horizon and dt: do not modify)."""
    c_entries: FloatArray
    """Every structural entry of C in CSC order, exact zeros (and their signs) kept
    (the dense ``C`` is scattered from it)."""
    c_layout: _Layout
    """Where ``c_entries`` lie in C."""

    @cached_property
    def C(self) -> FloatArray:
        """Inequality matrix (3T + T [+ T], n), dense (built on first use)."""
        C = np.zeros(self.c_layout.shape)
        C[self.c_layout.rows, self.c_layout.cols] = self.c_entries
        return C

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
        # H is diagonal: diag(H) * z is H @ z bit for bit (one nonzero term per row)
        return float(0.5 * z @ (np.diagonal(self.H) * z) + self.g @ z + self.cost_offset)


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
        """True when ProxSuite reported PROXQP_SOLVED (DAQP: DAQP_OPTIMAL)."""
        return self.status in ("PROXQP_SOLVED", "DAQP_OPTIMAL")


@dataclass(frozen=True, eq=False)
class _Layout:
    """Where the entries of C lie for one (T, kind, slack), in CSC order; cached.

    Entries that are always 1 (input box, slack columns) are preset in ``template``; the
    safety-row coefficients go to ``dx_pos`` and ``du_pos`` (cbf) or ``dx_pos`` (state), in
    the row-major order of their (T,2) arrays.
    """

    shape: tuple[int, int]
    rows: Int32Array
    """Row of each entry (nnz,)."""
    cols: Int32Array
    """Column of each entry (nnz,)."""
    indptr: Int32Array
    """CSC column pointers (n+1,) when every entry is nonzero."""
    template: FloatArray
    """Entry values with the constant ones set and the safety coefficients 0 (nnz,)."""
    dx_pos: IntArray
    """Entries of the safety coefficients on dx (2T,): rows k, columns x, y of dx_k (cbf)
    or of dx_{k+1} (state)."""
    du_pos: IntArray
    """Entries of the CBF coefficients on du_k (2T,), empty for state rows."""


@lru_cache(maxsize=32)
def _layout(horizon: int, kind: str, slack: bool) -> _Layout:
    T = horizon
    n_dx, n_du, n_s = NX * (T + 1), NU * T, (T if slack else 0)
    n, m = n_dx + n_du + n_s, n_du + T + n_s
    k2 = np.repeat(np.arange(T), 2)  # stage of each safety coefficient (row-major (T,2))
    xy = np.tile(np.arange(2), T)
    safety_rows = n_du + k2
    rows = [np.arange(n_du)]  # input box: C[j, n_dx + j] = 1
    cols = [n_dx + np.arange(n_du)]
    ones = [n_du]
    if kind == "cbf":
        rows += [safety_rows, safety_rows]
        cols += [NX * k2 + xy, n_dx + NU * k2 + xy]
    else:
        rows += [safety_rows]
        cols += [NX * (k2 + 1) + xy]
    if slack:
        s_cols = n_dx + n_du + np.arange(T)
        rows += [n_du + np.arange(T), n_du + T + np.arange(T)]
        cols += [s_cols, s_cols]
        ones += [2 * T]
    r, c = np.concatenate(rows), np.concatenate(cols)
    order = np.lexsort((r, c))  # CSC order: by column, then row
    position = np.empty_like(order)
    position[order] = np.arange(order.size)  # source entry -> its place in CSC order
    template = np.zeros(order.size)
    template[position[:n_du]] = 1.0
    if slack:
        template[position[-2 * T :]] = 1.0
    dx_pos = position[n_du : n_du + 2 * T]
    du_pos = position[n_du + 2 * T : n_du + 4 * T] if kind == "cbf" else position[:0]
    indptr = np.concatenate([[0], np.cumsum(np.bincount(c, minlength=n))])
    layout = _Layout(
        shape=(m, n),
        rows=r[order].astype(np.int32),
        cols=c[order].astype(np.int32),
        indptr=indptr.astype(np.int32),
        template=template,
        dx_pos=dx_pos,
        du_pos=du_pos,
    )
    # rows and indptr stay writable: ProxSuite's sparse init refuses read-only arrays, and
    # C_csc shares them when every entry is nonzero (nothing writes them)
    for a in (layout.cols, layout.template, dx_pos, du_pos):
        a.setflags(write=False)
    return layout


@lru_cache(maxsize=32)
def _equalities(horizon: int, dt: float, n_vars: int) -> tuple[FloatArray, csc_matrix]:
    """A (3(T+1), n): dx_0 = .,  dx_{k+1} - dx_k - dt du_k = ., dense (read-only) and CSC.

    Cached: every problem of one horizon shares them (the CSC arrays stay writable because
    ProxSuite's sparse init refuses read-only ones; nothing writes them).
    """
    T = horizon
    n_dx = NX * (T + 1)
    A = np.zeros((n_dx, n_vars))
    A[:, :n_dx] = np.eye(n_dx)
    A[NX:, : n_dx - NX] -= np.eye(n_dx - NX)
    A[NX:, n_dx : n_dx + NU * T] = -dt * np.eye(NU * T)
    A.setflags(write=False)
    return A, csc_matrix(A)


@dataclass(frozen=True, eq=False)
class _Weights:
    """The cost's constant parts for one horizon, weights and slack size (read-only, cached)."""

    wx: FloatArray
    """State weights per stage (T+1,3): Q for k < T, P for k = T."""
    R: FloatArray
    """Input weights (3,)."""
    u_max: FloatArray
    """Input box half-widths (3,)."""
    H: FloatArray
    """2 blkdiag(Q..Q, P, R..R, 2*slack_quadratic*I), dense (n,n)."""
    H_csc: csc_matrix
    """H in CSC form."""


@lru_cache(maxsize=32)
def _weights(
    horizon: int,
    Q: tuple[float, ...],
    R: tuple[float, ...],
    P: tuple[float, ...],
    u_max: tuple[float, ...],
    slack_quadratic: float,
    n_s: int,
) -> _Weights:
    T = horizon
    r = np.asarray(R, dtype=np.float64)
    wx = np.vstack([np.tile(np.asarray(Q), (T, 1)), np.asarray(P)])  # (T+1,3)
    h_diag = np.concatenate(
        [2.0 * wx.ravel(), np.tile(2.0 * r, T), np.full(n_s, 2.0 * slack_quadratic)]
    )
    H = np.diag(h_diag)
    out = _Weights(wx=wx, R=r, u_max=np.asarray(u_max), H=H, H_csc=csc_matrix(H))
    for a in (wx, r, out.u_max, H):
        a.setflags(write=False)
    return out


def _c_matrix(layout: _Layout, entries: FloatArray) -> csc_matrix:
    """C in CSC form from its structural entries, exact zeros dropped.

    csc_matrix(dense) drops them too, so the solver sees the very matrix it saw before.
    """
    nonzero = entries != 0.0
    if nonzero.all():
        return _csc(entries, layout.rows, layout.indptr, layout.shape)
    counts = np.bincount(layout.cols[nonzero], minlength=layout.shape[1])
    indptr = np.zeros(layout.shape[1] + 1, dtype=np.int32)
    np.cumsum(counts, out=indptr[1:])
    return _csc(entries[nonzero], layout.rows[nonzero], indptr, layout.shape)


_CSC_PROBE = csc_matrix(
    (np.ones(1), np.zeros(1, dtype=np.int32), np.array([0, 1], dtype=np.int32)), shape=(1, 1)
)
_CSC_DIRECT = set(_CSC_PROBE.__dict__) == {"_shape", "maxprint", "data", "indices", "indptr"}


def _csc(
    data: FloatArray, indices: Int32Array, indptr: Int32Array, shape: tuple[int, int]
) -> csc_matrix:
    """csc_matrix((data, indices, indptr), shape), without scipy's format checks.

    The builder's arrays are canonical (int32, rows sorted, no duplicates) by construction,
    and the checks cost 30 us of a ~1 ms step. The matrix is assembled directly only when
    this scipy's matrices hold exactly these attributes (checked on a probe at import),
    else by the checked constructor.
    """
    if not _CSC_DIRECT:
        return csc_matrix((data, indices, indptr), shape=shape)
    M = csc_matrix.__new__(csc_matrix)
    M.__dict__.update(
        _shape=shape, maxprint=_CSC_PROBE.maxprint, data=data, indices=indices, indptr=indptr
    )
    return M


def rollout(x_t: FloatArray, inputs: FloatArray, dt: float) -> FloatArray:
    """Single-integrator states (T+1,3) from x_t (3,) under inputs (T,3): x_{k+1} = x_k + dt u_k."""
    out = np.empty((inputs.shape[0] + 1, NX))
    out[0] = x_t
    steps = out[1:]
    np.cumsum(inputs, axis=0, out=steps)
    steps *= dt
    steps += x_t  # x_t + dt * cumsum, the same bits
    return out


def build_qp(
    x_t: FloatArray,
    x_ref: FloatArray,
    xbar: FloatArray,
    ubar: FloatArray,
    barrier: Barrier,
    settings: ControllerSettings,
    *,
    slack: bool = False,
    at_start: BarrierSample | None = None,
) -> QpProblem:
    """Linearise the MPC-CBF about (xbar, ubar) and return the QP in delta variables.

    x_t (3,) current state; x_ref (3,) or (T+1,3) reference (theta already unwrapped next to
    xbar's); xbar (T+1,3), ubar (T,3) operating trajectory (world frame; need not obey the
    dynamics, the equalities absorb the defect). `settings.controller` picks CBF or state rows;
    `slack=True` adds one nonnegative, penalised slack per safety row. `at_start`: the
    barrier already evaluated at xbar[0, :2] (the step evaluates it at the pose first); used
    only when its point is exactly that one, it saves evaluating the point again.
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
    w = _weights(T, settings.Q, settings.R, settings.P, settings.u_max,
                 settings.slack_quadratic, n_s)  # fmt: skip
    layout = _layout(T, settings.controller, slack)

    # Barrier at the operating states and at the one-step predictions xbar_k + dt ubar_k.
    xplus = xbar[:-1, :2] + dt * ubar[:, :2]
    if at_start is not None and (at_start.xy == xbar[0, :2]).all():
        h_rest, grad_rest = evaluate_barrier(barrier, np.vstack([xbar[1:, :2], xplus]))
        h_all = np.concatenate([at_start.h, h_rest])
        grad_all = np.concatenate([at_start.grad_h, grad_rest])
    else:
        h_all, grad_all = evaluate_barrier(barrier, np.vstack([xbar[:, :2], xplus]))
    h_bar, grad_bar = h_all[: T + 1], grad_all[: T + 1]
    h_plus, grad_plus = h_all[T + 1 :], grad_all[T + 1 :]

    # Cost (H is constant for the horizon and weights).
    ex = xbar - x_ref
    wex = w.wx * ex
    ru = w.R * ubar
    g = np.empty(n)
    np.multiply(wex.ravel(), 2.0, out=g[:n_dx])
    np.multiply(ru.ravel(), 2.0, out=g[n_dx : n_dx + n_du])
    g[n_dx + n_du :] = settings.slack_linear
    cost_offset = float(np.sum(wex * ex) + np.sum(ru * ubar))

    # Equalities (constant matrix).
    A, A_csc = _equalities(T, dt, n)
    b = np.concatenate([x_t - xbar[0], (xbar[:-1] + dt * ubar - xbar[1:]).ravel()])

    # Inequalities: input box, safety rows, slack >= 0; C's entries in CSC order.
    m = n_du + T + n_s
    entries = layout.template.copy()
    l = np.empty(m)  # noqa: E741
    u = np.empty(m)
    l[:n_du] = (-w.u_max - ubar).ravel()
    u[:n_du] = (w.u_max - ubar).ravel()
    if settings.controller == "cbf":
        one_minus = 1.0 - settings.gamma_bar
        entries[layout.dx_pos] = (grad_plus - one_minus * grad_bar[:T]).ravel()
        entries[layout.du_pos] = (dt * grad_plus).ravel()
        l[n_du : n_du + T] = -(h_plus - one_minus * h_bar[:T])
    else:
        entries[layout.dx_pos] = grad_bar[1:].ravel()
        l[n_du : n_du + T] = -h_bar[1:]
    u[n_du : n_du + T] = np.inf
    if slack:
        l[n_du + T :] = 0.0
        u[n_du + T :] = np.inf

    return QpProblem(
        H=w.H,
        g=g,
        A=A,
        b=b,
        C_csc=_c_matrix(layout, entries),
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
        H_csc=w.H_csc,
        A_csc=A_csc,
        c_entries=entries,
        c_layout=layout,
    )


def solve_qp(
    problem: QpProblem,
    warm_start: QpWarmStart | None = None,
    *,
    max_iter: int = 100,
    eps_abs: float = 1e-6,
    backend: QpBackend = "dense",
) -> QpSolution:
    """Solve ``problem``, iterations capped, no preconditioning (SI scaled).

    ``backend``: 'dense' is proxqp.dense (diagonal Hessian), 'sparse' proxqp.sparse on the
    problem's CSC forms of H, A, C; 'condensed', 'condensed_sparse' and 'condensed_daqp'
    the inputs-only form (:mod:`.condensed`) with proxqp.dense, proxqp.sparse or DAQP. A
    ``warm_start`` of the right size starts the solver from its guesses, else from the
    solver's own. Raises NoSolutionFoundError(problem, solution) unless the solver reports
    PROXQP_SOLVED (DAQP: DAQP_OPTIMAL).
    """
    n, n_eq, n_in = problem.n_vars, problem.A.shape[0], problem.C_csc.shape[0]
    start = time.perf_counter()
    qp: Any
    if backend in ("condensed", "condensed_sparse", "condensed_daqp"):
        from services.controller import condensed

        solve = {
            "condensed": condensed.solve_condensed,
            "condensed_sparse": condensed.solve_condensed_sparse,
            "condensed_daqp": condensed.solve_condensed_daqp,
        }[backend]
        z, y, w, status, iters = solve(problem, warm_start, max_iter, eps_abs)
        return _solution(problem, z, y, w, status, iters, start)
    if backend == "dense":
        qp = proxqp.dense.QP(n, n_eq, n_in, False, proxqp.dense.HessianType.Diagonal)
        H, A, C = problem.H, problem.A, problem.C
    elif backend == "sparse":
        qp = proxqp.sparse.QP(n, n_eq, n_in)
        H, A, C = problem.H_csc, problem.A_csc, problem.C_csc
    else:
        raise ControllerError(
            f"backend must be one of {', '.join(get_args(QpBackend))}, got {backend!r}"
        )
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
    finite = bool(np.isfinite(z).all())
    solution = QpSolution(
        z=z,
        y=y,
        w=w,
        status=status,
        iterations=iters,
        solve_ms=solve_ms,
        objective=problem.objective(z) if finite else float("nan"),
        max_slack=max_slack,
        states=states,
        inputs=inputs,
    )
    if not solution.solved or not finite:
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
    if not np.isfinite(arr).all():
        raise ControllerError(f"{name} is not finite")
    return arr
