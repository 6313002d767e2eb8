"""The condensed (inputs-only) form of the MPC-CBF QP: the states eliminated.

Exact for the single integrator (docs/math.md section 3, condensed form): the same
optimum as the delta-variable QP of :mod:`services.controller.qp`, solved with
proxqp.dense. A measured peer of the delta form (``solve_qp(..., backend="condensed")``,
benchmarks/bench_controller.py), not a controller setting.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from proxsuite import proxqp

from services.controller.qp import NU, NX, QpProblem, QpWarmStart
from services.foundation.arrays import FloatArray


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
