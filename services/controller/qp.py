"""Build the linearised MPC-CBF QP (docs/math.md section 3); :mod:`.solve` solves it.

Decision vector (delta variables about an operating trajectory xbar (T+1,3), ubar (T,3)):

    z = [dx_0 .. dx_T (3(T+1)),  du_0 .. du_{T-1} (3T),  s_1 .. s_T (slack, optional)]

ProxSuite's form: `min 1/2 z'Hz + g'z  s.t.  A z = b,  l <= C z <= u`. Rows of C, in order:
the input box (3T rows, du_k), the safety rows (T rows, CBF or state), then `s >= 0` when the
problem has slack. Each safety row j gets `+ s_j` on its left side, and the cost
`slack_linear * s_j + slack_quadratic * s_j^2`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np
from scipy.sparse import csc_matrix

from services.controller.barrier import Barrier, BarrierSample, evaluate_barrier
from services.controller.config import ControllerSettings
from services.controller.errors import ControllerError
from services.controller.qp_layout import (
    NU,
    NX,
    CLayout,
    c_layout_of,
    c_matrix,
    equalities,
    weights_of,
)
from services.foundation.arrays import FloatArray

__all__ = ["NU", "NX", "QpBackend", "QpProblem", "QpSolution", "QpWarmStart", "build_qp"]

QpBackend = Literal["dense", "sparse", "condensed", "condensed_sparse", "condensed_daqp"]
"""Solvers of `solve_qp` (the controller's setting offers those a controller may use)."""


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
    c_layout: CLayout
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
    w = weights_of(T, settings.Q, settings.R, settings.P, settings.u_max,
                 settings.slack_quadratic, n_s)  # fmt: skip
    layout = c_layout_of(T, settings.controller, slack)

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
    A, A_csc = equalities(T, dt, n)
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
        C_csc=c_matrix(layout, entries),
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


def _as_array(name: str, value: FloatArray, shape: tuple[int, ...]) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ControllerError(f"{name} has shape {arr.shape}, expected {shape}")
    if not np.isfinite(arr).all():
        raise ControllerError(f"{name} is not finite")
    return arr
