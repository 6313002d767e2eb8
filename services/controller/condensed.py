"""The condensed (inputs-only) form of the MPC-CBF QP: the states eliminated.

Exact for the single integrator (docs/math.md section 3, condensed form): the same
optimum as the delta-variable QP of :mod:`services.controller.qp`. Three solvers
(``solve_qp(..., backend=...)``): 'condensed' (proxqp.dense on `condense`'s matrix
products) and 'condensed_sparse' (proxqp.sparse) are measured peers of the delta form
(benchmarks/bench_controller.py); 'condensed_daqp' (DAQP) is also a controller setting
(``qp_backend``), not the default. The last two assemble the condensed QP from the
structure, without matrix products.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from proxsuite import proxqp
from scipy.sparse import csc_matrix

from services.controller.qp import NU, NX, QpProblem, QpWarmStart
from services.foundation.arrays import FloatArray, Int32Array, IntArray


@dataclass(frozen=True, eq=False)
class CondensedQp:
    """A QpProblem with the states eliminated (docs/math.md section 3, condensed form).

    The single integrator makes every state an affine function of the inputs,
    ``dx = c + S du`` (S: dt times the strictly lower block-triangular matrix of 3x3
    identities, c: the initial-state error plus the running sum of the operating point's
    dynamics defects), so the QP in the remaining variables ``v = [du, s]`` is

        min 1/2 v'Hc v + gc'v   s.t.   lc <= Cc v <= uc

    with ``Hc = M'HM``, ``gc = M'(H m0 + g)``, ``Cc = C M``, ``lc, uc = l, u - C m0`` for
    ``z = m0 + M v`` (m0 = [c, 0, 0], M = [[S, 0], [I, 0], [0, I]]). It has the same rows
    of C (so the same inequality multipliers) and no equalities; its optimum, mapped back
    through ``z = m0 + M v``, is the delta-variable QP's optimum.
    """

    H: FloatArray
    """(nv, nv) dense, symmetric positive definite."""
    g: FloatArray
    """(nv,)."""
    C: FloatArray
    """(rows of the problem's C, nv)."""
    l: FloatArray  # noqa: E741 (ProxSuite's name)
    u: FloatArray
    m0: FloatArray
    """(n,) z at v = 0."""
    M: FloatArray
    """(n, nv) dz/dv."""


def condense(problem: QpProblem) -> CondensedQp:
    """Eliminate dx_0..dx_T from ``problem`` (exact for the single integrator)."""
    T, dt = problem.horizon, problem.dt
    n_dx, n_du, n_s = NX * (T + 1), NU * T, problem.n_slack
    b = problem.b.reshape(T + 1, NX)
    c = np.cumsum(b, axis=0).ravel()  # dx_0 = b_0; dx_{k+1} = dx_k + dt du_k + b_{k+1}
    nv = n_du + n_s
    M = np.zeros((problem.n_vars, nv))
    # dx_k depends on du_j for j < k with dt * I
    lower = np.tril(np.ones((T + 1, T)), k=-1) * dt
    M[:n_dx, :n_du] = np.kron(lower, np.eye(NX))
    M[n_dx : n_dx + n_du, :n_du] = np.eye(n_du)
    if n_s:
        M[n_dx + n_du :, n_du:] = np.eye(n_s)
    m0 = np.zeros(problem.n_vars)
    m0[:n_dx] = c
    hd = np.diag(problem.H)
    HM = hd[:, None] * M
    Hc = M.T @ HM
    gc = M.T @ (hd * m0 + problem.g)
    Cc = problem.C @ M
    shift = problem.C @ m0
    return CondensedQp(H=Hc, g=gc, C=Cc, l=problem.l - shift, u=problem.u - shift, m0=m0, M=M)


def solve_condensed(
    problem: QpProblem,
    warm_start: QpWarmStart | None,
    max_iter: int,
    eps_abs: float,
) -> tuple[FloatArray, FloatArray, FloatArray, str, int]:
    """Solve the condensed form with proxqp.dense; returns z, y, w, status, iterations.

    Every row of C stays a general row (ProxSuite 0.7's box constraints would take the
    input box and ``s >= 0``, but its warm start then drops their multipliers and can
    fail: measured). The equality multipliers y follow from stationarity in dx (A's dx
    block is unit lower block-bidiagonal, so this is one triangular solve).
    """
    q = condense(problem)
    nv, n_in = q.H.shape[0], q.C.shape[0]
    n_dx = NX * (problem.horizon + 1)
    qp = proxqp.dense.QP(nv, 0, n_in, False, proxqp.dense.HessianType.Dense)
    qp.settings.eps_abs = eps_abs
    qp.settings.eps_rel = 0.0
    qp.settings.max_iter = max_iter
    qp.settings.verbose = False
    # Warm-started with the delta form's multipliers, the condensed QP's residuals can be
    # under eps_abs after 1-2 iterations at a point whose duality gap is ~2 (measured: plans
    # 0.3 % above the optimum cost); the gap check (at eps_abs, not ProxSuite's default
    # 1e-4) makes it iterate to the optimum.
    qp.settings.check_duality_gap = True
    qp.settings.eps_duality_gap_abs = eps_abs
    qp.settings.eps_duality_gap_rel = 0.0
    use_warm = warm_start is not None and warm_start.w.shape == (n_in,)
    if use_warm:
        qp.settings.initial_guess = proxqp.InitialGuess.WARM_START
    qp.init(q.H, q.g, None, None, q.C, q.l, q.u, compute_preconditioner=False)
    if use_warm:
        assert warm_start is not None
        qp.solve(warm_start.z[n_dx:], np.zeros(0), warm_start.w)
    else:
        qp.solve()
    v = np.array(qp.results.x, dtype=np.float64)
    w = np.array(qp.results.z, dtype=np.float64)
    z = q.m0 + q.M @ v
    # H z + g + A'y + C'w = 0 on the dx rows: A_x' y = -(H z + g + C'w)_x
    r = -(np.diag(problem.H)[:n_dx] * z[:n_dx] + problem.g[:n_dx] + problem.C[:, :n_dx].T @ w)
    y: FloatArray = np.asarray(np.linalg.solve(problem.A[:, :n_dx].T, r), dtype=np.float64)
    return z, y, w, str(qp.results.info.status.name), int(qp.results.info.iter)


@dataclass(frozen=True, eq=False)
class _SparsePattern:
    """CSC patterns of the condensed H (upper triangle) and C for one (T, kind, slack).

    Both are fixed by the structure alone (entries that happen to be zero are kept), so
    every step hands ProxSuite the same pattern and only the values change. Cached.
    """

    h_indices: Int32Array
    h_indptr: Int32Array
    h_tail: IntArray
    """Per du-block entry of H (CSC order): the flat index into the (T,3) tail sums of
    the state weights, at stage max(i, j) = i (column stage i, row stage j <= i)."""
    h_diag: IntArray
    """Entries of H's du block on the diagonal, in column order."""
    c_indices: Int32Array
    c_indptr: Int32Array
    c_template: FloatArray
    """C's entries with the ones (input box, slack) set, the rest 0."""
    c_alpha_pos: IntArray
    """Entries that are dt alpha_k[a] (a dx coefficient carried onto du_j)."""
    c_alpha_src: IntArray
    """Their flat index into alpha (T,2)."""
    c_beta_pos: IntArray
    """Entries that are beta_k[a] (the CBF row's own du_k)."""
    c_beta_src: IntArray
    """Their flat index into beta (T,2)."""


@lru_cache(maxsize=16)
def _pattern(horizon: int, kind: str, n_s: int) -> _SparsePattern:
    T, n_du = horizon, NU * horizon
    # H's du block, upper triangle: column (i, a) holds rows (j, a), j <= i.
    h_indices: list[int] = []
    h_tail: list[int] = []
    h_diag: list[int] = []
    h_indptr = [0]
    for i in range(T):
        for a in range(NU):
            for j in range(i + 1):
                if j == i:
                    h_diag.append(len(h_indices))
                h_indices.append(NU * j + a)
                h_tail.append(NU * i + a)
            h_indptr.append(len(h_indices))
    for s in range(n_s):
        h_indices.append(n_du + s)
        h_indptr.append(len(h_indices))
    # C: column (j, a) holds its box row, then (a < 2) the safety rows k >= j reaching it:
    # through dx_k for k > j (cbf) or dx_{k+1} for k >= j (state), and du_j itself (cbf).
    c_indices: list[int] = []
    ones: list[int] = []
    alpha_pos: list[int] = []
    alpha_src: list[int] = []
    beta_pos: list[int] = []
    beta_src: list[int] = []
    c_indptr = [0]
    for j in range(T):
        for a in range(NU):
            ones.append(len(c_indices))
            c_indices.append(NU * j + a)
            if a < 2:
                for k in range(j, T):
                    if kind == "cbf" and k == j:
                        beta_pos.append(len(c_indices))
                        beta_src.append(2 * k + a)
                    else:
                        alpha_pos.append(len(c_indices))
                        alpha_src.append(2 * k + a)
                    c_indices.append(n_du + k)
            c_indptr.append(len(c_indices))
    for s in range(n_s):  # slack column s: its safety row, then its s >= 0 row
        ones += [len(c_indices), len(c_indices) + 1]
        c_indices += [n_du + s, n_du + T + s]
        c_indptr.append(len(c_indices))
    template = np.zeros(len(c_indices))
    template[ones] = 1.0

    def ints(v: list[int]) -> IntArray:
        return np.asarray(v, dtype=np.int64)

    return _SparsePattern(
        h_indices=np.asarray(h_indices, dtype=np.int32),
        h_indptr=np.asarray(h_indptr, dtype=np.int32),
        h_tail=ints(h_tail),
        h_diag=ints(h_diag),
        c_indices=np.asarray(c_indices, dtype=np.int32),
        c_indptr=np.asarray(c_indptr, dtype=np.int32),
        c_template=template,
        c_alpha_pos=ints(alpha_pos),
        c_alpha_src=ints(alpha_src),
        c_beta_pos=ints(beta_pos),
        c_beta_src=ints(beta_src),
    )


def _tail_sums(v: FloatArray) -> FloatArray:
    """Sums over the stages after each one: out[m] = sum_{k > m} v[k], for v (T+1,3) -> (T,3)."""
    return np.cumsum(v[::-1], axis=0)[::-1][1:]


def solve_condensed_sparse(
    problem: QpProblem,
    warm_start: QpWarmStart | None,
    max_iter: int,
    eps_abs: float,
) -> tuple[FloatArray, FloatArray, FloatArray, str, int]:
    """Solve the condensed form with proxqp.sparse; returns z, y, w, status, iterations.

    The condensed H, g, C and bounds are assembled from the QP's structure with
    elementwise operations and running sums only (no matrix products, whose last bits
    may depend on the BLAS and its threads): H's du block is
    ``dt^2 sum_{k > max(i,j)} H_x,k + H_u`` per component, a safety row's dx coefficient
    alpha_k reaches every du_j before it as ``dt alpha_k``, g is ``g_u + dt sum_{k > j}
    (H_x c + g_x)_k``, and z, y are recovered as in `solve_condensed`. ProxSuite sparse,
    like on the delta form, returns a result that depends only on the QP.
    """
    T, dt = problem.horizon, problem.dt
    n_dx, n_du, n_s = NX * (T + 1), NU * T, problem.n_slack
    layout = problem.c_layout
    pattern = _pattern(T, problem.kind, n_s)
    hd = np.diagonal(problem.H)
    hx = hd[:n_dx].reshape(T + 1, NX)
    gx = problem.g[:n_dx].reshape(T + 1, NX)
    c = np.cumsum(problem.b.reshape(T + 1, NX), axis=0)  # dx at du = 0
    alpha = problem.c_entries[layout.dx_pos].reshape(T, 2)

    h_data = np.empty(pattern.h_indices.shape[0])
    n_hu = pattern.h_tail.shape[0]
    np.multiply(_tail_sums(hx).ravel()[pattern.h_tail], dt * dt, out=h_data[:n_hu])
    h_data[pattern.h_diag] += hd[n_dx : n_dx + n_du]
    h_data[n_hu:] = hd[n_dx + n_du :]
    g = problem.g[n_dx:].copy()
    g[:n_du] += dt * _tail_sums(hx * c + gx).ravel()

    c_data = pattern.c_template.copy()
    c_data[pattern.c_alpha_pos] = dt * alpha.ravel()[pattern.c_alpha_src]
    if problem.kind == "cbf":
        c_data[pattern.c_beta_pos] = problem.c_entries[layout.du_pos][pattern.c_beta_src]
        at = c[:T, :2]  # row k's dx coefficients act on dx_k ...
    else:
        at = c[1:, :2]  # ... or on dx_{k+1}
    shift = alpha[:, 0] * at[:, 0] + alpha[:, 1] * at[:, 1]
    lo, hi = problem.l.copy(), problem.u.copy()
    rows = problem.safety_rows
    lo[rows] -= shift
    hi[rows] -= shift

    nv, n_in = n_du + n_s, lo.shape[0]
    H = csc_matrix((h_data, pattern.h_indices, pattern.h_indptr), shape=(nv, nv))
    C = csc_matrix((c_data, pattern.c_indices, pattern.c_indptr), shape=(n_in, nv))
    qp = proxqp.sparse.QP(nv, 0, n_in)
    qp.settings.eps_abs = eps_abs
    qp.settings.eps_rel = 0.0
    qp.settings.max_iter = max_iter
    qp.settings.verbose = False
    qp.settings.check_duality_gap = True  # see solve_condensed
    qp.settings.eps_duality_gap_abs = eps_abs
    qp.settings.eps_duality_gap_rel = 0.0
    use_warm = warm_start is not None and warm_start.w.shape == (n_in,)
    if use_warm:
        qp.settings.initial_guess = proxqp.InitialGuess.WARM_START
    qp.init(H, g, None, None, C, lo, hi, compute_preconditioner=False)
    if use_warm:
        assert warm_start is not None
        qp.solve(warm_start.z[n_dx:], np.zeros(0), warm_start.w)
    else:
        qp.solve()
    v = np.array(qp.results.x, dtype=np.float64)
    w = np.array(qp.results.z, dtype=np.float64)

    du = v[:n_du].reshape(T, NU)
    before = np.zeros((T + 1, NX))
    np.cumsum(du, axis=0, out=before[1:])  # sum_{j < k} du_j
    dx = c + dt * before
    z = np.concatenate([dx.ravel(), v])
    # Stationarity in dx: y_k - y_{k+1} = r_k (y_T = r_T), r = -(H_x dx + g_x + (C'w)_x).
    cw = np.zeros((T + 1, NX))
    w_safety = w[rows][:, None] * alpha
    if problem.kind == "cbf":
        cw[:T, :2] = w_safety
    else:
        cw[1:, :2] = w_safety
    r = -(hx * dx + gx + cw)
    y = np.cumsum(r[::-1], axis=0)[::-1].ravel()
    return z, y, w, str(qp.results.info.status.name), int(qp.results.info.iter)


@dataclass(frozen=True, eq=False)
class _DensePattern:
    """Where the condensed H and C's safety rows take their values, for one (T, kind, slack).

    Flat indices into the dense (nv,nv) H and (T,nv) safety block; cached.
    """

    h_flat: IntArray
    """Entries of H's du block (both triangles): row (j, a), column (i, a)."""
    h_tail: IntArray
    """Their flat index into the (T,3) tail sums of the state weights, at max(i, j)."""
    h_diag: IntArray
    """Flat indices of H's diagonal (nv,)."""
    a_alpha: IntArray
    """Entries of the safety block that are dt alpha_k[a] ..."""
    a_alpha_src: IntArray
    """... their flat index into alpha (T,2)."""
    a_beta: IntArray
    """Entries that are beta_k[a] (cbf: the row's own du_k) ..."""
    a_beta_src: IntArray
    """... their flat index into beta (T,2)."""
    a_slack: IntArray
    """Entries that are 1 (a safety row's own slack)."""


@lru_cache(maxsize=16)
def _dense_pattern(horizon: int, kind: str, n_s: int) -> _DensePattern:
    T, n_du = horizon, NU * horizon
    nv = n_du + n_s
    j, i, a = (m.ravel() for m in np.meshgrid(np.arange(T), np.arange(T), np.arange(NU),
                                                indexing="ij"))  # fmt: skip
    h_flat = (NU * j + a) * nv + (NU * i + a)
    h_tail = NU * np.maximum(i, j) + a
    k, jj, aa = (m.ravel() for m in np.meshgrid(np.arange(T), np.arange(T), np.arange(2),
                                                 indexing="ij"))  # fmt: skip
    flat = k * nv + NU * jj + aa
    src = 2 * k + aa
    if kind == "cbf":
        alpha, beta = jj < k, jj == k  # dx_k carries du_j, j < k; du_k acts itself
    else:
        alpha, beta = jj <= k, np.zeros_like(jj, dtype=bool)  # dx_{k+1} carries du_j, j <= k
    a_slack = np.arange(n_s) * nv + n_du + np.arange(n_s)
    return _DensePattern(
        h_flat=h_flat,
        h_tail=h_tail,
        h_diag=np.arange(nv) * (nv + 1),
        a_alpha=flat[alpha],
        a_alpha_src=src[alpha],
        a_beta=flat[beta],
        a_beta_src=src[beta],
        a_slack=a_slack,
    )


DAQP_STATUS = {
    1: "DAQP_OPTIMAL",
    2: "DAQP_SOFT_OPTIMAL",
    -1: "DAQP_INFEASIBLE",
    -2: "DAQP_CYCLING",
    -3: "DAQP_UNBOUNDED",
    -4: "DAQP_ITERATION_LIMIT",
    -5: "DAQP_NONCONVEX",
    -6: "DAQP_INITIAL_INFEASIBLE",
}
"""DAQP's exit flags by name; only DAQP_OPTIMAL counts as solved."""
_DAQP_INF = 1e30  # DAQP's infinity


def solve_condensed_daqp(
    problem: QpProblem,
    warm_start: QpWarmStart | None,
    max_iter: int,
    eps_abs: float,
) -> tuple[FloatArray, FloatArray, FloatArray, str, int]:
    """Solve the condensed form with DAQP (dual active set); returns z, y, w, status, iters.

    The condensed H, g and the safety rows of C M are assembled from the QP's structure by
    elementwise operations and running sums only (no matrix products, whose last bits may
    depend on the BLAS and its threads), as in `solve_condensed_sparse`. The input box and
    ``s >= 0`` are DAQP's simple bounds on v = [du, s]; the safety rows its general rows.
    DAQP works in its own plain-C workspace: its result depends only on the QP (measured
    over heap states, misaligned inputs and processes, benchmarks/bench_controller.py).
    A warm start's inequality multipliers give DAQP its starting active set (their signs;
    DAQP's multipliers have ProxSuite's sign convention). ``max_iter`` caps DAQP's
    active-set changes at no less than 1000 (its own default: an active-set iteration is
    not a ProxSuite iteration); ``eps_abs`` is its primal tolerance.
    """
    import daqp

    T, dt = problem.horizon, problem.dt
    n_dx, n_du, n_s = NX * (T + 1), NU * T, problem.n_slack
    nv = n_du + n_s
    layout = problem.c_layout
    pattern = _dense_pattern(T, problem.kind, n_s)
    hd = np.diagonal(problem.H)
    hx = hd[:n_dx].reshape(T + 1, NX)
    gx = problem.g[:n_dx].reshape(T + 1, NX)
    c = np.cumsum(problem.b.reshape(T + 1, NX), axis=0)  # dx at du = 0
    alpha = problem.c_entries[layout.dx_pos].reshape(T, 2)

    H = np.zeros((nv, nv))
    H.ravel()[pattern.h_flat] = (dt * dt) * _tail_sums(hx).ravel()[pattern.h_tail]
    H.ravel()[pattern.h_diag] += hd[n_dx:]
    f = problem.g[n_dx:].copy()
    f[:n_du] += dt * _tail_sums(hx * c + gx).ravel()
    A = np.zeros((T, nv))
    A.ravel()[pattern.a_alpha] = dt * alpha.ravel()[pattern.a_alpha_src]
    if problem.kind == "cbf":
        beta = problem.c_entries[layout.du_pos]
        A.ravel()[pattern.a_beta] = beta[pattern.a_beta_src]
        at = c[:T, :2]
    else:
        at = c[1:, :2]
    A.ravel()[pattern.a_slack] = 1.0
    shift = alpha[:, 0] * at[:, 0] + alpha[:, 1] * at[:, 1]
    rows = problem.safety_rows
    box, slack_rows = problem.input_rows, problem.slack_rows
    upper = np.concatenate([problem.u[box], np.full(n_s + T, _DAQP_INF)])
    lower = np.concatenate([problem.l[box], np.zeros(n_s), problem.l[rows] - shift])

    lam0 = None
    n_in = problem.C_csc.shape[0]
    if warm_start is not None and warm_start.w.shape == (n_in,):
        w0 = warm_start.w
        lam0 = np.concatenate([w0[box], w0[slack_rows], w0[rows]])
    x, _, flag, info = daqp.solve(
        H, f, A, upper, lower, dual_start=lam0, primal_tol=eps_abs,
        iter_limit=max(1000, max_iter),
    )  # fmt: skip
    v = np.asarray(x, dtype=np.float64)
    lam = np.asarray(info["lam"], dtype=np.float64)
    w = np.empty(n_in)
    w[box] = lam[:n_du]
    w[slack_rows] = lam[n_du:nv]
    w[rows] = lam[nv:]

    du = v[:n_du].reshape(T, NU)
    before = np.zeros((T + 1, NX))
    np.cumsum(du, axis=0, out=before[1:])  # sum_{j < k} du_j
    dx = c + dt * before
    z = np.concatenate([dx.ravel(), v])
    # Stationarity in dx: y_k - y_{k+1} = r_k (y_T = r_T), r = -(H_x dx + g_x + (C'w)_x).
    cw = np.zeros((T + 1, NX))
    w_safety = w[rows][:, None] * alpha
    if problem.kind == "cbf":
        cw[:T, :2] = w_safety
    else:
        cw[1:, :2] = w_safety
    r = -(hx * dx + gx + cw)
    y = np.cumsum(r[::-1], axis=0)[::-1].ravel()
    status = DAQP_STATUS.get(int(flag), f"DAQP_EXIT_{int(flag)}")
    return z, y, w, status, int(info["iterations"])
