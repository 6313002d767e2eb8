"""Re-linearising the QP about its own solution converges to the exact nonlinear MPC-CBF."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.optimize import minimize

from services.controller.barrier import DiskBarrier
from services.controller.config import ControllerSettings
from services.controller.qp import build_qp, rollout
from services.controller.solve import solve_qp

T = 6
SETTINGS = ControllerSettings(horizon=T, gamma_bar=0.3)
# Smooth barrier h = ||p - c|| - r, obstacle slightly off the straight line to the goal.
BARRIER = DiskBarrier(((0.0, 0.1),), (0.5,))
X_T = np.array([-1.2, 0.0, 0.0])
X_REF = np.array([1.0, 0.0, 0.0])
Q, R, P = (np.asarray(w) for w in (SETTINGS.Q, SETTINGS.R, SETTINGS.P))


def exact_cost(v: np.ndarray) -> float:
    u = v.reshape(T, 3)
    x = rollout(X_T, u, SETTINGS.dt)
    return float(
        np.sum(Q * (x[:-1] - X_REF) ** 2) + np.sum(R * u**2) + np.sum(P * (x[-1] - X_REF) ** 2)
    )


def exact_dcbf(v: np.ndarray) -> np.ndarray:
    """h(x_{k+1}) - (1 - gamma_bar) h(x_k), k = 0..T-1 (>= 0 when safe)."""
    x = rollout(X_T, v.reshape(T, 3), SETTINGS.dt)
    h, _ = BARRIER.value_and_gradient(x[:, :2])
    return h[1:] - (1.0 - SETTINGS.gamma_bar) * h[:-1]


def exact_optimum(dcbf: bool) -> Any:
    """SLSQP on the exact nonlinear MPC (with the exact DCBF rows when ``dcbf``), from
    zero inputs within the input box."""
    extra: dict[str, Any] = {"constraints": [{"type": "ineq", "fun": exact_dcbf}]} if dcbf else {}
    return minimize(
        exact_cost,
        np.zeros(3 * T),
        method="SLSQP",
        bounds=[(-0.5, 0.5), (-0.5, 0.5), (-1.0, 1.0)] * T,
        options={"ftol": 1e-14, "maxiter": 500},
        **extra,
    )


def test_relinearisation_converges_to_the_slsqp_optimum() -> None:
    ubar = np.zeros((T, 3))
    for _ in range(60):
        problem = build_qp(X_T, X_REF, rollout(X_T, ubar, SETTINGS.dt), ubar, BARRIER, SETTINGS)
        solution = solve_qp(problem, eps_abs=1e-11, max_iter=5000)
        change = float(np.max(np.abs(solution.inputs - ubar)))
        ubar = solution.inputs
        if change < 1e-11:
            break
    assert change < 1e-11

    nlp = exact_optimum(dcbf=True)
    assert nlp.success
    # The DCBF binds at the optimum (otherwise this would only test the unconstrained MPC).
    assert np.min(exact_dcbf(nlp.x)) < 1e-8
    assert np.sum(exact_dcbf(ubar.ravel()) < 1e-8) >= 1
    assert solution.objective == pytest.approx(nlp.fun, rel=1e-6)
    assert exact_cost(ubar.ravel()) == pytest.approx(nlp.fun, rel=1e-6)
    np.testing.assert_allclose(ubar.ravel(), nlp.x, atol=1e-5)
    assert np.min(exact_dcbf(ubar.ravel())) >= -1e-9


def test_dcbf_changes_the_optimum() -> None:
    """Without the DCBF the optimum is cheaper: the safety rows shape this test case."""
    free = exact_optimum(dcbf=False)
    constrained = exact_optimum(dcbf=True)
    assert constrained.fun > free.fun * (1.0 + 1e-3)
