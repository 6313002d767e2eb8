"""The QP builder against hand-computed rows, and the solver against its own constraints."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.controller.barrier import Barrier, DiskBarrier
from services.controller.condensed import condense
from services.controller.config import ControllerSettings
from services.controller.errors import ControllerError, NoSolutionFoundError
from services.controller.qp import QpProblem, QpWarmStart, build_qp, rollout
from services.controller.solve import constraint_violation, solve_qp

LinearFactory = Callable[[tuple[float, float], float], Barrier]

# Operating point for T = 2, dt = 0.2 s (hand-computed below).
X_T = np.array([1.0, 2.0, 0.3])
UBAR = np.array([[0.5, 0.0, 0.1], [0.5, 0.25, 0.0]])
XBAR = np.array([[1.0, 2.0, 0.3], [1.1, 2.0, 0.32], [1.2, 2.05, 0.32]])
X_REF = np.array([3.0, 1.0, 0.0])
SMALL = ControllerSettings(
    horizon=2, dt=0.2, gamma_bar=0.1, Q=(1.0, 2.0, 0.5), R=(0.1, 0.2, 0.3), P=(10.0, 20.0, 5.0)
)


def test_rollout_is_the_hand_computed_operating_trajectory() -> None:
    np.testing.assert_allclose(rollout(X_T, UBAR, 0.2), XBAR, atol=1e-15)


def test_cbf_rows_match_hand_computation(linear_barrier: LinearFactory) -> None:
    # h = 0.6 x - 0.8 y + 2: h(xbar_0) = 1.0, h(xbar_1) = 1.06, h(xbar_2) = 1.08.
    barrier = linear_barrier((0.6, -0.8), 2.0)
    p = build_qp(X_T, X_REF, XBAR, UBAR, barrier, SMALL)
    assert (p.n_vars, p.A.shape, p.C.shape, p.n_slack) == (15, (9, 15), (8, 15), 0)
    rows = p.C[p.safety_rows]
    # Row k: gamma a . dx_k + dt a . du_k >= -(h(xbar_k+) - 0.9 h(xbar_k)).
    expected = np.zeros((2, 15))
    expected[0, 0:2] = [0.06, -0.08]  # dx_0
    expected[0, 9:11] = [0.12, -0.16]  # du_0
    expected[1, 3:5] = [0.06, -0.08]  # dx_1
    expected[1, 12:14] = [0.12, -0.16]  # du_1
    np.testing.assert_allclose(rows, expected, atol=1e-15)
    np.testing.assert_allclose(p.l[p.safety_rows], [-0.16, -0.126], atol=1e-12)
    assert np.all(np.isposinf(p.u[p.safety_rows]))
    np.testing.assert_allclose(p.h_bar, [1.0, 1.06, 1.08], atol=1e-12)


def test_state_rows_match_hand_computation(linear_barrier: LinearFactory) -> None:
    barrier = linear_barrier((0.6, -0.8), 2.0)
    s = SMALL.model_copy(update={"controller": "state"})
    p = build_qp(X_T, X_REF, XBAR, UBAR, barrier, s)
    expected = np.zeros((2, 15))
    expected[0, 3:5] = [0.6, -0.8]  # h(xbar_1) + a . dx_1 >= 0
    expected[1, 6:8] = [0.6, -0.8]  # h(xbar_2) + a . dx_2 >= 0
    np.testing.assert_allclose(p.C[p.safety_rows], expected, atol=1e-15)
    np.testing.assert_allclose(p.l[p.safety_rows], [-1.06, -1.08], atol=1e-12)


def test_equalities_bounds_and_cost_match_hand_computation(linear_barrier: LinearFactory) -> None:
    barrier = linear_barrier((0.6, -0.8), 2.0)
    xbar = XBAR.copy()
    xbar[2] += [0.01, -0.02, 0.0]  # a defect the equalities must absorb
    p = build_qp(X_T + np.array([0.0, 0.0, 0.1]), X_REF, xbar, UBAR, barrier, SMALL)
    A = np.zeros((9, 15))
    A[0:3, 0:3] = np.eye(3)
    A[3:6, 0:3], A[3:6, 3:6], A[3:6, 9:12] = -np.eye(3), np.eye(3), -0.2 * np.eye(3)
    A[6:9, 3:6], A[6:9, 6:9], A[6:9, 12:15] = -np.eye(3), np.eye(3), -0.2 * np.eye(3)
    np.testing.assert_allclose(p.A, A, atol=1e-15)
    np.testing.assert_allclose(p.b, [0, 0, 0.1, 0, 0, 0, -0.01, 0.02, 0], atol=1e-12)
    # Input box |v| <= 0.5, |omega| <= 1 in deltas.
    np.testing.assert_allclose(p.C[p.input_rows], np.hstack([np.zeros((6, 9)), np.eye(6)]))
    np.testing.assert_allclose(p.l[p.input_rows], [-1.0, -0.5, -1.1, -1.0, -0.75, -1.0])
    np.testing.assert_allclose(p.u[p.input_rows], [0.0, 0.5, 0.9, 0.0, 0.25, 1.0])
    diag = 2 * np.array([1, 2, 0.5, 1, 2, 0.5, 10, 20, 5, 0.1, 0.2, 0.3, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(p.H, np.diag(diag))
    ex = xbar - X_REF
    q, r, pw = np.array([1, 2, 0.5]), np.array([0.1, 0.2, 0.3]), np.array([10, 20, 5])
    g = 2 * np.concatenate([q * ex[0], q * ex[1], pw * ex[2], r * UBAR[0], r * UBAR[1]])
    np.testing.assert_allclose(p.g, g, atol=1e-12)


def test_objective_is_the_mpc_cost_at_any_z(linear_barrier: LinearFactory) -> None:
    p = build_qp(X_T, X_REF, XBAR, UBAR, linear_barrier((0.6, -0.8), 2.0), SMALL)
    z = np.random.default_rng(3).normal(size=p.n_vars)
    x, u = p.unpack(z)
    Q, R, P = (np.array(w) for w in (SMALL.Q, SMALL.R, SMALL.P))
    cost = sum(np.sum(Q * (x[k] - X_REF) ** 2) + np.sum(R * u[k] ** 2) for k in range(2))
    cost += np.sum(P * (x[2] - X_REF) ** 2)
    assert p.objective(z) == pytest.approx(cost, rel=1e-12)


def test_slack_adds_one_penalised_variable_per_safety_row(linear_barrier: LinearFactory) -> None:
    p = build_qp(X_T, X_REF, XBAR, UBAR, linear_barrier((0.6, -0.8), 2.0), SMALL, slack=True)
    assert (p.n_vars, p.n_slack, p.C.shape) == (17, 2, (10, 17))
    np.testing.assert_array_equal(p.C[p.safety_rows][:, p.slack_slice], np.eye(2))
    np.testing.assert_array_equal(p.C[p.slack_rows][:, p.slack_slice], np.eye(2))
    np.testing.assert_array_equal(p.l[p.slack_rows], [0.0, 0.0])
    np.testing.assert_allclose(p.g[p.slack_slice], [1e4, 1e4])
    np.testing.assert_allclose(np.diag(p.H)[p.slack_slice], [2e4, 2e4])


def test_builder_names_the_offending_input(linear_barrier: LinearFactory) -> None:
    barrier = linear_barrier((0.6, -0.8), 2.0)
    with pytest.raises(ControllerError, match="xbar"):
        build_qp(X_T, X_REF, XBAR[:2], UBAR, barrier, SMALL)
    with pytest.raises(ControllerError, match="x_t"):
        build_qp(np.array([np.nan, 0, 0]), X_REF, XBAR, UBAR, barrier, SMALL)
    nan_barrier = linear_barrier((0.6, np.nan), 2.0)
    with pytest.raises(ControllerError, match="barrier h"):
        build_qp(X_T, X_REF, XBAR, UBAR, nan_barrier, SMALL)


def test_infeasible_hard_qp_raises_with_the_problem_attached(linear_barrier: LinearFactory) -> None:
    # Deep inside (h = -5): the DCBF asks h to rise by 0.5 per step, the box allows 0.1.
    s = ControllerSettings(horizon=5)
    x_t = np.array([5.0, 0.0, 0.0])
    ubar = np.zeros((5, 3))
    p = build_qp(x_t, x_t, rollout(x_t, ubar, s.dt), ubar, linear_barrier((1.0, 0.0), -10.0), s)
    with pytest.raises(NoSolutionFoundError) as failure:
        solve_qp(p, max_iter=50)
    assert failure.value.problem is p
    assert failure.value.solution.status != "PROXQP_SOLVED"
    # The same rows with slack: solved; the first row needs 0.5 - 0.1 = 0.4 of slack.
    p_slack = build_qp(
        x_t, x_t, rollout(x_t, ubar, s.dt), ubar, linear_barrier((1.0, 0.0), -10.0), s, slack=True
    )
    sol = solve_qp(p_slack)
    assert sol.max_slack == pytest.approx(0.4, abs=1e-5)
    assert sol.inputs[0, 0] == pytest.approx(0.5, abs=1e-6)


def test_warm_start_from_the_solution_returns_it_at_once() -> None:
    s = ControllerSettings()
    barrier = DiskBarrier(((0.0, 0.0),), (0.5,), slope=3.0, bias=0.75, cutoff=1.8)
    x_t = np.array([-2.5, 0.6, 0.0])
    ubar = np.tile([0.5, 0.0, 0.0], (20, 1))  # passes 0.78 m from the centre, h > 0
    p = build_qp(x_t, np.array([3.0, 0.0, 0.0]), rollout(x_t, ubar, 0.2), ubar, barrier, s)
    cold = solve_qp(p, eps_abs=1e-9, max_iter=1000)
    assert cold.iterations > 5
    warm = solve_qp(p, QpWarmStart(cold.z, cold.y, cold.w), eps_abs=1e-9, max_iter=1000)
    assert warm.iterations <= 1
    np.testing.assert_allclose(warm.z, cold.z, atol=1e-7)
    # A warm start of the wrong size is ignored, not an error.
    wrong = QpWarmStart(cold.z[:-1], cold.y, cold.w)
    assert solve_qp(p, wrong, eps_abs=1e-9, max_iter=1000).iterations == cold.iterations


def test_sparse_backend_solves_the_same_qp() -> None:
    s = ControllerSettings()
    barrier = DiskBarrier(((0.0, 0.0),), (0.5,), slope=3.0, bias=0.75, cutoff=1.8)
    x_t = np.array([-2.5, 0.6, 0.0])
    ubar = np.tile([0.5, 0.0, 0.0], (20, 1))
    p = build_qp(x_t, np.array([3.0, 0.0, 0.0]), rollout(x_t, ubar, 0.2), ubar, barrier, s)
    dense = solve_qp(p, eps_abs=1e-9, max_iter=1000)
    sparse = solve_qp(p, eps_abs=1e-9, max_iter=1000, backend="sparse")
    np.testing.assert_allclose(sparse.z, dense.z, atol=1e-6)
    assert sparse.objective == pytest.approx(dense.objective, rel=1e-8)
    with pytest.raises(ControllerError, match="backend"):
        solve_qp(p, backend="qpoases")  # type: ignore[arg-type]


@settings(max_examples=25, deadline=None)
@given(
    x0=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3, 3)),
    seed=st.integers(0, 2**16),
    controller=st.sampled_from(["cbf", "state"]),
    gamma_bar=st.floats(0.02, 1.0),
)
def test_solution_satisfies_its_own_constraints(
    x0: tuple[float, float, float],
    seed: int,
    controller: Literal["cbf", "state"],
    gamma_bar: float,
) -> None:
    s = ControllerSettings(horizon=8, controller=controller, gamma_bar=gamma_bar)
    rng = np.random.default_rng(seed)
    barrier = DiskBarrier(((0.3, -0.2), (-1.0, 1.5)), (0.5, 0.3), slope=3.0, bias=0.75, cutoff=1.8)
    x_t = np.array(x0)
    ubar = rng.uniform(-0.5, 0.5, size=(8, 3))
    p = build_qp(x_t, np.array([2.0, 1.0, 0.0]), rollout(x_t, ubar, s.dt), ubar, barrier, s,
                 slack=True)  # fmt: skip
    sol = solve_qp(p, eps_abs=1e-8, max_iter=2000)
    assert constraint_violation(p, sol.z) <= 1e-6
    assert np.all(np.abs(sol.inputs) <= np.asarray(s.u_max) + 1e-6)
    np.testing.assert_allclose(sol.states[0], x_t, atol=1e-6)
    np.testing.assert_allclose(sol.states[1:], sol.states[:-1] + s.dt * sol.inputs, atol=1e-6)
    assert np.all(sol.z[p.slack_slice] >= -1e-6)


def recorded_qps(horizon: int = 20, steps: int = 60) -> list[QpProblem]:
    """The hard and slack QPs a closed loop past a disk obstacle really builds."""
    from services.controller.mpc import MpcCbf

    s = ControllerSettings(horizon=horizon)
    barrier = DiskBarrier(((0.0, 0.0),), (0.5,), slope=3.0, bias=0.75, cutoff=1.8)
    mpc = MpcCbf(s)
    out: list[QpProblem] = []
    real = build_qp

    def spy(*args: Any, **kwargs: Any) -> QpProblem:
        p = real(*args, **kwargs)
        out.append(p)
        return p

    import services.controller.mpc as mpc_module

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(mpc_module, "build_qp", spy)
        x = np.array([-3.0, 0.05, 0.0])
        for _ in range(steps):
            x = x + s.dt * mpc.step(x, [3.0, 0.0], barrier).u
    for p in out[::6]:  # and the slack form of some of them
        out.append(real(p.xbar[0], p.x_ref, p.xbar, p.ubar, barrier, s, slack=True))
    return out


def test_condensed_qp_has_the_delta_variable_optimum() -> None:
    """Eliminating the states is exact: on recorded QPs, the condensed solve (mapped back to
    z) has the delta-variable optimum, satisfies its equalities and inequalities, and its
    multipliers satisfy the delta-variable KKT stationarity."""
    problems = recorded_qps()
    assert len(problems) > 50
    for p in problems:
        # the reference at a tight tolerance: at 1e-7 ProxSuite's slack rows are violated
        # by ~1e-10, which the slack penalty (1e4) turns into a 1e-6 lower cost
        ref = solve_qp(p, eps_abs=1e-9, max_iter=50_000, backend="sparse")
        for backend in ("condensed", "condensed_sparse"):  # proxqp dense, proxqp sparse
            got = solve_qp(p, eps_abs=1e-7, max_iter=20000, backend=backend)
            assert got.objective == pytest.approx(ref.objective, rel=1e-5, abs=1e-5)
            np.testing.assert_allclose(got.inputs, ref.inputs, atol=1e-4)
            assert constraint_violation(p, got.z) < 1e-6
            stationarity = p.H @ got.z + p.g + p.A.T @ got.y + p.C.T @ got.w
            assert np.abs(stationarity).max() < 1e-4
        q = condense(p)
        z0 = q.m0 + q.M @ np.zeros(q.H.shape[0])
        assert np.abs(p.A @ z0 - p.b).max() < 1e-12  # z = m0 + M v obeys A z = b for any v
        v = np.random.default_rng(0).normal(size=q.H.shape[0])
        assert np.abs(p.A @ (q.m0 + q.M @ v) - p.b).max() < 1e-12
