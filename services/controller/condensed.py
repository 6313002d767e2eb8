"""The condensed (inputs-only) form of the MPC-CBF QP: the states eliminated.

Exact for the single integrator (docs/math.md section 3, condensed form): the same
optimum as the delta-variable QP of :mod:`services.controller.qp`. Three solvers
(``solve_qp(..., backend=...)``): 'condensed' (proxqp.dense on `condense`'s matrix
products) and 'condensed_sparse' (proxqp.sparse) are measured peers of the delta form
(benchmarks/bench_controller.py); 'condensed_daqp' (DAQP, :mod:`.condensed_daqp`) is
also a controller setting (``qp_backend``), not the default. The last two assemble the
condensed QP from the structure, without matrix products.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Any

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


def _proxqp_solve(
    qp: Any,
    data: tuple[Any, FloatArray, Any, FloatArray, FloatArray],
    warm_start: QpWarmStart | None,
    n_dx: int,
    max_iter: int,
    eps_abs: float,
) -> tuple[FloatArray, FloatArray]:
    """ProxSuite's primal v and inequality multipliers w of a condensed QP.

    ``data = (H, g, C, l, u)``, no equalities; ``qp`` is a proxqp.dense or proxqp.sparse QP.
    Warm-started with the delta form's multipliers, the condensed QP's residuals can be
    under eps_abs after 1-2 iterations at a point whose duality gap is ~2 (measured: plans
    0.3 % above the optimum cost); the gap check (at eps_abs, not ProxSuite's default
    1e-4) makes it iterate to the optimum.
    """
    H, g, C, lo, hi = data
    n_in = lo.shape[0]
    qp.settings.eps_abs = eps_abs
    qp.settings.eps_rel = 0.0
    qp.settings.max_iter = max_iter
    qp.settings.verbose = False
    qp.settings.check_duality_gap = True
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
    return np.array(qp.results.x, dtype=np.float64), np.array(qp.results.z, dtype=np.float64)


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
    v, w = _proxqp_solve(qp, (q.H, q.g, q.C, q.l, q.u), warm_start, n_dx, max_iter, eps_abs)
    z = q.m0 + q.M @ v
    # H z + g + A'y + C'w = 0 on the dx rows: A_x' y = -(H z + g + C'w)_x
    r = -(np.diag(problem.H)[:n_dx] * z[:n_dx] + problem.g[:n_dx] + problem.C[:, :n_dx].T @ w)
    y: FloatArray = np.asarray(np.linalg.solve(problem.A[:, :n_dx].T, r), dtype=np.float64)
    return z, y, w, str(qp.results.info.status.name), int(qp.results.info.iter)


def _grid(*sizes: int) -> tuple[IntArray, ...]:
    """Every index tuple of a grid of ``sizes``, the last index fastest: one flat array per axis."""
    return tuple(m.ravel() for m in np.meshgrid(*map(np.arange, sizes), indexing="ij"))


def _indptr(cols: IntArray, n_cols: int) -> Int32Array:
    """CSC column pointers of entries listed column by column (``cols``: each one's column)."""
    counts = np.bincount(cols, minlength=n_cols)
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)


def _columns(indptr: Int32Array) -> IntArray:
    """The column of every entry of a CSC matrix, from its column pointers."""
    return np.repeat(np.arange(indptr.shape[0] - 1), np.diff(indptr))


@dataclass(frozen=True, eq=False)
class CondensedPattern:
    """Where the condensed H and C take their values, for one (T, kind, slack).

    The one description of the condensed QP's structure: CSC patterns of H (upper
    triangle) and C, fixed by the structure alone (entries that happen to be zero are
    kept), so every step hands ProxSuite the same pattern and only the values change. The
    dense form (DAQP) places the same entries by their flat indices (`h_dense`,
    `safety_block`). Cached (`condensed_pattern`).
    """

    horizon: int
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

    @cached_property
    def h_dense(self) -> tuple[IntArray, IntArray]:
        """H's du block in the dense row-major (nv,nv) H, both triangles.

        The flat index of every entry and its index into the tail sums: the upper
        triangle's entries, then the mirror of those off the diagonal.
        """
        nv, n_hu = self.h_indptr.shape[0] - 1, self.h_tail.shape[0]
        rows = self.h_indices[:n_hu].astype(np.int64)
        cols = _columns(self.h_indptr)[:n_hu]
        off = rows != cols
        flat = np.concatenate([rows * nv + cols, cols[off] * nv + rows[off]])
        return flat, np.concatenate([self.h_tail, self.h_tail[off]])

    @cached_property
    def safety_block(self) -> tuple[IntArray, IntArray, IntArray]:
        """C's safety rows as a dense row-major (T,nv) block.

        The flat indices of its dt alpha entries and beta entries (in the order of
        `c_alpha_src`, `c_beta_src`) and of its ones (each row's own slack).
        """
        nv = self.c_indptr.shape[0] - 1
        row = self.c_indices.astype(np.int64) - NU * self.horizon  # safety row k or < 0
        flat = row * nv + _columns(self.c_indptr)
        ones = np.flatnonzero(self.c_template)
        slack = ones[(row[ones] >= 0) & (row[ones] < self.horizon)]
        return flat[self.c_alpha_pos], flat[self.c_beta_pos], flat[slack]


@lru_cache(maxsize=16)
def condensed_pattern(horizon: int, kind: str, n_s: int) -> CondensedPattern:
    """The structure of the condensed QP of horizon T, controller ``kind`` and n_s slacks."""
    T, n_du = horizon, NU * horizon
    nv, slack = n_du + n_s, n_du + np.arange(n_s)
    # H's du block, upper triangle: column (i, a) holds rows (j, a), j <= i; then the
    # slacks' diagonal.
    i, a, j = _grid(T, NU, T)
    upper = j <= i
    du_cols = (NU * i + a)[upper]  # also the index into the tail sums, at max(i, j) = i
    # C: column (j, a) holds its box row (r = 0), then (a < 2) the safety rows k >= j
    # reaching it (r = 1 + k - j): through dx_k for k > j (cbf) or dx_{k+1} for k >= j
    # (state), and du_j itself (cbf, k = j). Slack column s: its safety row, its s >= 0 row.
    jc, ac, r = _grid(T, NU, T + 1)
    k = jc + r - 1
    held = (r == 0) | ((ac < 2) & (k < T))
    jc, ac, r, k = jc[held], ac[held], r[held], k[held]
    safety = r > 0
    beta = safety & (k == jc) if kind == "cbf" else np.zeros(k.shape, dtype=bool)
    alpha = safety & ~beta
    slack_rows = np.stack([slack, slack + T], axis=1).ravel()
    c_rows = np.concatenate([np.where(safety, n_du + k, NU * jc + ac), slack_rows])
    c_cols = np.concatenate([NU * jc + ac, np.repeat(slack, 2)])
    return CondensedPattern(
        horizon=T,
        h_indices=np.concatenate([(NU * j + a)[upper], slack]).astype(np.int32),
        h_indptr=_indptr(np.concatenate([du_cols, slack]), nv),
        h_tail=du_cols,
        h_diag=np.flatnonzero((j == i)[upper]),
        c_indices=c_rows.astype(np.int32),
        c_indptr=_indptr(c_cols, nv),
        c_template=np.concatenate([(~safety).astype(np.float64), np.ones(2 * n_s)]),
        c_alpha_pos=np.flatnonzero(alpha),
        c_alpha_src=(2 * k + ac)[alpha],
        c_beta_pos=np.flatnonzero(beta),
        c_beta_src=(2 * k + ac)[beta],
    )


@dataclass(frozen=True, eq=False)
class Parts:
    """What every structural condensation reads off a delta-form QP (its frame and units)."""

    T: int
    """Horizon."""
    dt: float
    """Stage length, s."""
    n_dx: int
    """State deltas, 3(T+1)."""
    n_du: int
    """Input deltas, 3T."""
    n_s: int
    """Slacks (0 or T)."""
    hd: FloatArray
    """H's diagonal (n,)."""
    hx: FloatArray
    """The state weights of H per stage (T+1,3)."""
    gx: FloatArray
    """The states' part of g per stage (T+1,3)."""
    c: FloatArray
    """dx at du = 0 (T+1,3): the running sum of the equalities' right side."""
    alpha: FloatArray
    """The safety rows' dx coefficients (T,2)."""

    @classmethod
    def of(cls, problem: QpProblem) -> Parts:
        """The parts of ``problem``."""
        T = problem.horizon
        n_dx = NX * (T + 1)
        hd = np.diagonal(problem.H)
        return cls(
            T=T,
            dt=problem.dt,
            n_dx=n_dx,
            n_du=NU * T,
            n_s=problem.n_slack,
            hd=hd,
            hx=hd[:n_dx].reshape(T + 1, NX),
            gx=problem.g[:n_dx].reshape(T + 1, NX),
            c=np.cumsum(problem.b.reshape(T + 1, NX), axis=0),
            alpha=problem.c_entries[problem.c_layout.dx_pos].reshape(T, 2),
        )

    def condensed_g(self, problem: QpProblem) -> FloatArray:
        """The condensed linear term over ``v = [du, s]``, (nv,).

        ``g_u + dt sum_{k > j} (H_x c + g_x)_k`` for du_j; the slacks keep their own g.
        """
        g = problem.g[self.n_dx :].copy()
        g[: self.n_du] += self.dt * tail_sums(self.hx * self.c + self.gx).ravel()
        return g

    def safety_shift(self, problem: QpProblem) -> FloatArray:
        """(T,): what each safety row's dx coefficients contribute at ``du = 0``.

        A row's alpha acts on dx_k (cbf) or dx_{k+1} (state); the condensed rows' bounds
        are the delta form's minus this.
        """
        at = self.c[: self.T, :2] if problem.kind == "cbf" else self.c[1:, :2]
        return self.alpha[:, 0] * at[:, 0] + self.alpha[:, 1] * at[:, 1]

    def delta_solution(
        self, problem: QpProblem, v: FloatArray, w: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """The delta form's z and equality multipliers y from a condensed solution.

        ``v = [du, s]`` and the inequality multipliers ``w`` (the delta form's rows).
        """
        T, dt = self.T, self.dt
        du = v[: self.n_du].reshape(T, NU)
        before = np.zeros((T + 1, NX))
        np.cumsum(du, axis=0, out=before[1:])  # sum_{j < k} du_j
        dx = self.c + dt * before
        z = np.concatenate([dx.ravel(), v])
        # Stationarity in dx: y_k - y_{k+1} = r_k (y_T = r_T), r = -(H_x dx + g_x + (C'w)_x).
        cw = np.zeros((T + 1, NX))
        w_safety = w[problem.safety_rows][:, None] * self.alpha
        if problem.kind == "cbf":
            cw[:T, :2] = w_safety
        else:
            cw[1:, :2] = w_safety
        r = -(self.hx * dx + self.gx + cw)
        y = np.cumsum(r[::-1], axis=0)[::-1].ravel()
        return z, y


def tail_sums(v: FloatArray) -> FloatArray:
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
    q = Parts.of(problem)
    T, dt, n_dx, n_du, n_s = q.T, q.dt, q.n_dx, q.n_du, q.n_s
    hd, hx, alpha = q.hd, q.hx, q.alpha
    layout = problem.c_layout
    pattern = condensed_pattern(T, problem.kind, n_s)

    h_data = np.empty(pattern.h_indices.shape[0])
    n_hu = pattern.h_tail.shape[0]
    np.multiply(tail_sums(hx).ravel()[pattern.h_tail], dt * dt, out=h_data[:n_hu])
    h_data[pattern.h_diag] += hd[n_dx : n_dx + n_du]
    h_data[n_hu:] = hd[n_dx + n_du :]
    g = q.condensed_g(problem)

    c_data = pattern.c_template.copy()
    c_data[pattern.c_alpha_pos] = dt * alpha.ravel()[pattern.c_alpha_src]
    if problem.kind == "cbf":
        c_data[pattern.c_beta_pos] = problem.c_entries[layout.du_pos][pattern.c_beta_src]
    shift = q.safety_shift(problem)
    lo, hi = problem.l.copy(), problem.u.copy()
    rows = problem.safety_rows
    lo[rows] -= shift
    hi[rows] -= shift

    nv, n_in = n_du + n_s, lo.shape[0]
    H = csc_matrix((h_data, pattern.h_indices, pattern.h_indptr), shape=(nv, nv))
    C = csc_matrix((c_data, pattern.c_indices, pattern.c_indptr), shape=(n_in, nv))
    qp = proxqp.sparse.QP(nv, 0, n_in)
    v, w = _proxqp_solve(qp, (H, g, C, lo, hi), warm_start, n_dx, max_iter, eps_abs)

    z, y = q.delta_solution(problem, v, w)
    return z, y, w, str(qp.results.info.status.name), int(qp.results.info.iter)
