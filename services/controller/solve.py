"""Solve a built MPC-CBF QP (:mod:`.qp`) with one of the measured backends.

'dense' and 'sparse' are ProxSuite on the delta-variable form; 'condensed',
'condensed_sparse' and 'condensed_daqp' solve the inputs-only form (:mod:`.condensed`,
:mod:`.condensed_daqp`) and map the solution back, so every backend returns the delta
form's primal and dual variables.
"""

from __future__ import annotations

import time
from typing import Any, get_args

import numpy as np
from proxsuite import proxqp

from services.controller.condensed import solve_condensed, solve_condensed_sparse
from services.controller.condensed_daqp import solve_condensed_daqp
from services.controller.errors import ControllerError, NoSolutionFoundError
from services.controller.qp import QpBackend, QpProblem, QpSolution, QpWarmStart
from services.foundation.arrays import FloatArray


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
        solve = {
            "condensed": solve_condensed,
            "condensed_sparse": solve_condensed_sparse,
            "condensed_daqp": solve_condensed_daqp,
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
