"""The condensed MPC-CBF QP solved with DAQP (``qp_backend = "condensed_daqp"``).

DAQP is a dual active-set solver in plain C; on the condensed (inputs-only) form
(:mod:`.condensed`, docs/math.md section 3) it gives the delta form's optimum, and its
result depends only on the QP (benchmarks/bench_controller.py measures both).
"""

from __future__ import annotations

import numpy as np

from services.controller.condensed import Parts, condensed_pattern, tail_sums
from services.controller.qp import QpProblem, QpWarmStart
from services.foundation.arrays import FloatArray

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

    q = Parts.of(problem)
    T, dt, n_dx, n_du, n_s = q.T, q.dt, q.n_dx, q.n_du, q.n_s
    hd, hx, alpha = q.hd, q.hx, q.alpha
    nv = n_du + n_s
    layout = problem.c_layout
    pattern = condensed_pattern(T, problem.kind, n_s)
    h_flat, h_tail = pattern.h_dense
    a_alpha, a_beta, a_slack = pattern.safety_block

    H = np.zeros((nv, nv))
    H.ravel()[h_flat] = (dt * dt) * tail_sums(hx).ravel()[h_tail]
    H.ravel()[:: nv + 1] += hd[n_dx:]  # the diagonal
    f = q.condensed_g(problem)
    A = np.zeros((T, nv))  # the safety rows of C M
    A.ravel()[a_alpha] = dt * alpha.ravel()[pattern.c_alpha_src]
    if problem.kind == "cbf":
        beta = problem.c_entries[layout.du_pos]
        A.ravel()[a_beta] = beta[pattern.c_beta_src]
    A.ravel()[a_slack] = 1.0
    shift = q.safety_shift(problem)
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

    z, y = q.delta_solution(problem, v, w)
    status = DAQP_STATUS.get(int(flag), f"DAQP_EXIT_{int(flag)}")
    return z, y, w, status, int(info["iterations"])
