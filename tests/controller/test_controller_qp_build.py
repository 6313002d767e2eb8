"""The QP builder's fast path (cached H and A, C filled straight into CSC order) against the
plain dense build it replaced: the same bits in every matrix and vector, the same CSC arrays
ProxSuite sparse was given before, and so the same solution bit for bit."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pytest
from proxsuite import proxqp
from scipy.sparse import csc_matrix

from services.controller.barrier import (
    Barrier,
    BarrierSample,
    DiskBarrier,
    evaluate_barrier,
    sample_barrier,
)
from services.controller.config import ControllerSettings
from services.controller.errors import NoSolutionFoundError
from services.controller.heading import heading_reference, unwrap_towards
from services.controller.qp import NU, NX, QpProblem, QpSolution, QpWarmStart, build_qp, rollout
from services.controller.solve import solve_qp
from services.foundation.grid_field import GridField

DISK = DiskBarrier(((0.0, 0.0), (1.5, -1.0)), (0.5, 0.3), slope=3.0, bias=0.75, cutoff=1.8)
_xs = np.arange(-4.0, 4.0, 0.05)
GRID = GridField(  # the controller's barrier in the loop: a sampled grid, cut off at 1.8
    (-4.0, -4.0), 0.05, np.minimum(3.0 * np.hypot(*np.meshgrid(_xs, _xs)) - 2.25, 1.8)
)


@dataclass(frozen=True)
class SignedZeroBarrier:
    """h = 0.7 y + 1 with grad (-0.0, 0.7) left of x = 0 and (0.0, 0.0) right of it: rows
    with signed zeros and exact zeros, which the CSC form drops and the dense form keeps."""

    def value_and_gradient(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        left = xy[:, 0] < 0.0
        grad = np.where(left[:, None], [[-0.0, 0.7]], [[0.0, 0.0]])
        return 0.7 * xy[:, 1] + 1.0, grad


def reference_build(
    x_t: np.ndarray,
    x_ref: np.ndarray,
    xbar: np.ndarray,
    ubar: np.ndarray,
    barrier: Barrier,
    settings: ControllerSettings,
    slack: bool,
) -> dict[str, Any]:
    """The builder as it was before the fast path: dense matrices assembled from zeros."""
    T, dt = settings.horizon, settings.dt
    ref = np.asarray(x_ref, dtype=np.float64)
    if ref.shape == (NX,):
        ref = np.broadcast_to(ref, (T + 1, NX))
    n_dx, n_du, n_s = NX * (T + 1), NU * T, (T if slack else 0)
    n = n_dx + n_du + n_s
    dx_cols = np.arange(n_dx).reshape(T + 1, NX)
    du_cols = n_dx + np.arange(n_du).reshape(T, NU)
    xplus = xbar[:-1, :2] + dt * ubar[:, :2]
    h_all, grad_all = evaluate_barrier(barrier, np.vstack([xbar[:, :2], xplus]))
    h_bar, grad_bar = h_all[: T + 1], grad_all[: T + 1]
    h_plus, grad_plus = h_all[T + 1 :], grad_all[T + 1 :]
    Q, R, P = (np.asarray(w) for w in (settings.Q, settings.R, settings.P))
    wx = np.vstack([np.tile(Q, (T, 1)), P])
    ex = xbar - ref
    h_diag = np.concatenate(
        [2.0 * wx.ravel(), np.tile(2.0 * R, T), np.full(n_s, 2.0 * settings.slack_quadratic)]
    )
    g = np.concatenate(
        [2.0 * (wx * ex).ravel(), 2.0 * (R * ubar).ravel(), np.full(n_s, settings.slack_linear)]
    )
    A = np.zeros((n_dx, n))
    A[:, :n_dx] = np.eye(n_dx)
    A[NX:, : n_dx - NX] -= np.eye(n_dx - NX)
    A[NX:, n_dx : n_dx + n_du] = -dt * np.eye(n_du)
    m = n_du + T + n_s
    C = np.zeros((m, n))
    l, u = np.empty(m), np.empty(m)  # noqa: E741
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
    return {
        "H": np.diag(h_diag),
        "g": g,
        "A": A,
        "b": np.concatenate([x_t - xbar[0], (xbar[:-1] + dt * ubar - xbar[1:]).ravel()]),
        "C": C,
        "l": l,
        "u": u,
        "cost_offset": float(np.sum(wx * ex * ex) + np.sum(R * ubar * ubar)),
        "h_bar": h_bar,
        "x_ref": ref,
    }


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Same shape, dtype and bytes (so -0.0 differs from 0.0 and inf, nan compare)."""
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def assert_same_csc(got: csc_matrix, dense: np.ndarray) -> None:
    want = csc_matrix(dense)  # what solve_qp handed ProxSuite sparse before
    assert type(got) is csc_matrix and got.shape == want.shape
    got.check_format(full_check=True)  # canonical, as scipy's constructor would demand
    for name in ("data", "indices", "indptr"):
        assert same_bits(getattr(got, name), getattr(want, name)), name


def assert_same_problem(p: QpProblem, ref: dict[str, Any]) -> None:
    for name in ("H", "g", "A", "b", "C", "l", "u", "h_bar", "x_ref"):
        assert same_bits(getattr(p, name), ref[name]), name
    assert p.cost_offset == ref["cost_offset"]
    assert_same_csc(p.H_csc, ref["H"])
    assert_same_csc(p.A_csc, ref["A"])
    assert_same_csc(p.C_csc, ref["C"])


def test_rollout_is_bit_identical_to_the_plain_expression() -> None:
    rng = np.random.default_rng(3)
    for T in (1, 2, 20, 40):
        x_t, inputs = rng.normal(size=NX), rng.normal(size=(T, NU))
        plain = np.vstack([x_t, x_t + 0.2 * np.cumsum(inputs, axis=0)])
        assert same_bits(rollout(x_t, inputs, 0.2), plain)


def test_heading_unwrap_is_bit_identical_to_numpy_unwrap() -> None:
    rng = np.random.default_rng(5)
    edges = [np.pi, -np.pi, 2 * np.pi, 3 * np.pi, 0.0, -0.0, 1e-300]
    for i in range(400):
        theta = float(rng.choice(edges)) if i % 4 == 0 else float(rng.uniform(-20, 20))
        target = rng.uniform(-10, 10, size=int(rng.integers(1, 42)))
        if i % 3 == 0:  # differences of exactly pi and of multiples of it
            target = theta + np.cumsum(rng.choice([np.pi, -np.pi, 2 * np.pi, 0.5], target.size))
        plain = np.unwrap(np.concatenate([[theta], target]))[1:]
        assert same_bits(unwrap_towards(theta, target), plain)


def reference_heading(
    s: ControllerSettings,
    x: np.ndarray,
    xbar: np.ndarray,
    ubar: np.ndarray,
    goal: np.ndarray,
    aim: np.ndarray | None,
) -> np.ndarray:
    """heading_reference written plainly: np.linalg.norm, np.vstack, np.unwrap, and the
    near-goal hold stage by stage."""
    to_goal = goal[:2] - xbar[:, :2]
    to_aim = to_goal if aim is None else aim[:2] - xbar[:, :2]
    bearing = np.arctan2(to_aim[:, 1], to_aim[:, 0])
    v = np.vstack([ubar[:, :2], ubar[-1:, :2]])
    travel = np.where(
        np.linalg.norm(v, axis=1) >= s.heading_min_speed, np.arctan2(v[:, 1], v[:, 0]), bearing
    )
    policies = {"hold": np.full(xbar.shape[0], x[2]), "bearing": bearing, "travel": travel}
    target = policies[s.heading_policy].copy()
    near = np.linalg.norm(to_goal, axis=1) <= s.heading_goal_radius
    if goal.shape == (3,):
        target = np.where(near, goal[2], target)
    else:  # a stage near the goal keeps the reference of the last stage outside
        held = x[2]
        for k in range(target.size):
            if near[k]:
                target[k] = held
            held = target[k]
    return np.unwrap(np.concatenate([[float(x[2])], target]))[1:]


@pytest.mark.parametrize("policy", ["travel", "bearing", "hold"])
def test_heading_reference_is_bit_identical_to_the_plain_one(
    policy: Literal["travel", "bearing", "hold"],
) -> None:
    rng = np.random.default_rng(11)
    for i in range(150):
        T = int(rng.integers(1, 25))
        s = ControllerSettings(horizon=T, heading_policy=policy)
        x = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-9, 9)])
        ubar = rng.uniform(-0.5, 0.5, size=(T, NU)) * (rng.random((T, 1)) < 0.8)
        xbar = rollout(x, ubar, s.dt)
        goal = xbar[int(rng.integers(0, T + 1)), :2] + rng.normal(scale=0.3, size=2)
        if i % 2:
            goal = np.array([*goal, rng.uniform(-4, 4)])
        aim = None if i % 3 else rng.uniform(-3, 3, size=2)
        got = heading_reference(s, x, xbar, ubar, goal, aim)
        assert same_bits(got, reference_heading(s, x, xbar, ubar, goal, aim))


def operating_points(seed: int, T: int, dt: float) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    x_t = np.array([rng.uniform(-3, 3), rng.uniform(-2, 2), rng.uniform(-3, 3)])
    ubar = rng.uniform(-0.6, 0.6, size=(T, NU))
    ubar[rng.random(T) < 0.2] = 0.0  # stages standing still
    xbar = rollout(x_t, ubar, dt)
    xbar[1:] += rng.normal(scale=1e-3, size=(T, NX)) * (rng.random() < 0.5)  # defects
    x_ref = (
        rng.uniform(-3, 3, size=NX) if rng.random() < 0.5 else rng.uniform(-3, 3, size=(T + 1, NX))
    )
    return x_t, x_ref, xbar, ubar


@pytest.mark.parametrize("controller", ["cbf", "state"])
@pytest.mark.parametrize("slack", [False, True])
@pytest.mark.parametrize(
    "barrier", [DISK, GRID, SignedZeroBarrier()], ids=["disk", "grid", "signed_zero"]
)
def test_build_is_bit_identical_to_the_plain_dense_build(
    controller: Literal["cbf", "state"], slack: bool, barrier: Barrier
) -> None:
    zeros_seen = 0
    for seed in range(40):
        T = (1, 3, 8, 20)[seed % 4]
        s = ControllerSettings(
            horizon=T,
            dt=(0.2, 0.1)[seed % 2],
            controller=controller,
            gamma_bar=(0.1, 1.0, 0.03)[seed % 3],
            Q=(1.0, 0.0, 0.5) if seed % 5 == 0 else (1.0, 1.0, 0.5),  # a zero weight in H
        )
        x_t, x_ref, xbar, ubar = operating_points(seed, T, s.dt)
        p = build_qp(x_t, x_ref, xbar, ubar, barrier, s, slack=slack)
        ref = reference_build(x_t, x_ref, xbar, ubar, barrier, s, slack)
        assert_same_problem(p, ref)
        zeros_seen += int(p.C_csc.nnz < p.c_entries.size)
        # the barrier at xbar_0 handed in (as the step does) instead of evaluated again
        at_start = sample_barrier(barrier, xbar[0])
        assert_same_problem(
            build_qp(x_t, x_ref, xbar, ubar, barrier, s, slack=slack, at_start=at_start), ref
        )
        elsewhere = BarrierSample(xbar[0, :2] + 0.1, at_start.h + 1.0, at_start.grad_h)
        assert_same_problem(  # a sample of another point is not used
            build_qp(x_t, x_ref, xbar, ubar, barrier, s, slack=slack, at_start=elsewhere), ref
        )
    assert zeros_seen > 0  # the path that drops exact zeros was exercised


def recorded_operating_points() -> list[tuple[np.ndarray, ...]]:
    """Every build of a closed loop past a disk obstacle (T = 20), with its arguments."""
    import services.controller.mpc as mpc_module
    from services.controller.mpc import MpcCbf

    s = ControllerSettings(horizon=20)
    barrier = DiskBarrier(((0.0, 0.0),), (0.5,), slope=3.0, bias=0.75, cutoff=1.8)
    calls: list[tuple[np.ndarray, ...]] = []
    real = build_qp

    def spy(*args: Any, **kwargs: Any) -> QpProblem:
        calls.append(tuple(np.array(a, copy=True) for a in args[:4]))
        return real(*args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(mpc_module, "build_qp", spy)
        mpc, x = MpcCbf(s), np.array([-3.0, 0.05, 0.0])
        for _ in range(60):
            x = x + s.dt * mpc.step(x, [3.0, 0.0], barrier).u
    return calls


def reference_sparse_solve(
    ref: dict[str, Any], s: ControllerSettings, warm: QpWarmStart | None
) -> tuple[np.ndarray, np.ndarray]:
    """ProxSuite sparse on CSC copies of the plain build, as solve_qp called it before."""
    qp = proxqp.sparse.QP(ref["H"].shape[0], ref["A"].shape[0], ref["C"].shape[0])
    qp.settings.eps_abs, qp.settings.eps_rel = s.eps_abs, 0.0
    qp.settings.max_iter, qp.settings.verbose = s.max_iter, False
    if warm is not None:
        qp.settings.initial_guess = proxqp.InitialGuess.WARM_START
    qp.init(*(csc_matrix(ref["H"]), ref["g"], csc_matrix(ref["A"]), ref["b"]),
            csc_matrix(ref["C"]), ref["l"], ref["u"], compute_preconditioner=False)  # fmt: skip
    if warm is None:
        qp.solve()
    else:
        qp.solve(warm.z, warm.y, warm.w)
    return np.array(qp.results.x), np.array(qp.results.z)


def test_recorded_qps_are_bit_identical_and_solve_to_the_same_bits() -> None:
    """On the QPs a closed loop builds (and the slack form of every seventh): the same
    problem as the plain build, and ProxSuite sparse (the default backend) returns the very
    solution it returned on the plain build's CSC copies, cold and warm-started."""
    s = ControllerSettings(horizon=20)
    barrier = DiskBarrier(((0.0, 0.0),), (0.5,), slope=3.0, bias=0.75, cutoff=1.8)
    calls = recorded_operating_points()
    assert len(calls) > 50
    previous: QpSolution | None = None
    warm_solves = 0
    for i, (x_t, x_ref, xbar, ubar) in enumerate(calls):
        slack = i % 7 == 0
        p = build_qp(x_t, x_ref, xbar, ubar, barrier, s, slack=slack)
        ref = reference_build(x_t, x_ref, xbar, ubar, barrier, s, slack)
        assert_same_problem(p, ref)
        warm = None
        if previous is not None and previous.z.shape == (p.n_vars,):
            warm = QpWarmStart(np.zeros(p.n_vars), previous.y, previous.w)
            warm_solves += 1
        z, w = reference_sparse_solve(ref, s, warm)
        try:
            got = solve_qp(p, warm, max_iter=s.max_iter, eps_abs=s.eps_abs, backend="sparse")
        except NoSolutionFoundError as failure:
            got = failure.solution
        assert same_bits(got.z, z)
        assert same_bits(got.w, w)
        previous = got
    assert warm_solves > 40
