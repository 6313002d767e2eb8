"""Where the QP's matrices keep their entries: cached CSC layouts, filled in place.

The sizes and sparsity of the MPC-CBF QP (:mod:`.qp`) depend only on the horizon, the
constraint kind and whether the problem has slack, so the positions of C's entries in
CSC order, the equalities A, b and the weights' H are computed once per such key and the
build only writes values (bit-identical to building the dense matrices and converting
them; tests/controller/test_controller_qp_build.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.sparse import csc_matrix

from services.foundation.arrays import FloatArray, Int32Array, IntArray

NX = 3
"""State size: x, y (m), theta (rad)."""
NU = 3
"""Input size: vx, vy (m/s), omega (rad/s), world frame."""


@dataclass(frozen=True, eq=False)
class CLayout:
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
def c_layout_of(horizon: int, kind: str, slack: bool) -> CLayout:
    """The layout of C for horizon T, constraint ``kind`` (cbf or state) and slack; cached."""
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
    layout = CLayout(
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
def equalities(horizon: int, dt: float, n_vars: int) -> tuple[FloatArray, csc_matrix]:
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
class Weights:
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
def weights_of(
    horizon: int,
    Q: tuple[float, ...],
    R: tuple[float, ...],
    P: tuple[float, ...],
    u_max: tuple[float, ...],
    slack_quadratic: float,
    n_s: int,
) -> Weights:
    """The cost's constant parts (:class:`Weights`) for these settings; cached."""
    T = horizon
    r = np.asarray(R, dtype=np.float64)
    wx = np.vstack([np.tile(np.asarray(Q), (T, 1)), np.asarray(P)])  # (T+1,3)
    h_diag = np.concatenate(
        [2.0 * wx.ravel(), np.tile(2.0 * r, T), np.full(n_s, 2.0 * slack_quadratic)]
    )
    H = np.diag(h_diag)
    out = Weights(wx=wx, R=r, u_max=np.asarray(u_max), H=H, H_csc=csc_matrix(H))
    for a in (wx, r, out.u_max, H):
        a.setflags(write=False)
    return out


def c_matrix(layout: CLayout, entries: FloatArray) -> csc_matrix:
    """C in CSC form from its structural entries, exact zeros dropped.

    csc_matrix(dense) drops them too, so the solver sees the very matrix it saw before.
    """
    nonzero = entries != 0.0
    if nonzero.all():
        return csc_of(entries, layout.rows, layout.indptr, layout.shape)
    counts = np.bincount(layout.cols[nonzero], minlength=layout.shape[1])
    indptr = np.zeros(layout.shape[1] + 1, dtype=np.int32)
    np.cumsum(counts, out=indptr[1:])
    return csc_of(entries[nonzero], layout.rows[nonzero], indptr, layout.shape)


_CSC_PROBE = csc_matrix(
    (np.ones(1), np.zeros(1, dtype=np.int32), np.array([0, 1], dtype=np.int32)), shape=(1, 1)
)
_CSC_DIRECT = set(_CSC_PROBE.__dict__) == {"_shape", "maxprint", "data", "indices", "indptr"}


def csc_of(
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
