"""Receding-horizon MPC-CBF: operating point, heading policy, slack retry, braking fallback.

Each `MpcCbf.step` linearises about the previous plan shifted one step (last input repeated,
re-simulated from the current pose), solves the hard QP, retries with slack on the safety rows
when that fails, and brakes (zero velocity) when even the slack QP fails. Without a previous
plan (first step, new goal, after a fallback) the operating point is standing still, where a
cut-off barrier has no gradient; `cold_start_passes` extra re-linearisations about the QP's
own solution then let the first plan see the obstacles ahead.

Heading policy (the omni base drives in any direction, the camera looks along +x of the base):
theta does not enter h, so the heading is a pure tracking task inside the same QP. The
reference heading of stage k is, by default ('travel'), the direction of the planned velocity
of stage k in the previous plan, so the camera looks where the robot is about to go, including
while it turns aside around an obstacle; with no previous plan or a planned speed below
`heading_min_speed` it is the bearing to the goal. Within `heading_goal_radius` of the goal the
goal heading takes over when the goal has one (else the last heading from outside is kept).
References are unwrapped next to the current heading, so the robot never turns the long way.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from services.controller.barrier import Barrier, evaluate_barrier
from services.controller.config import ControllerSettings
from services.controller.errors import ControllerError, NoSolutionFoundError
from services.controller.qp import (
    NU,
    NX,
    QpProblem,
    QpSolution,
    QpWarmStart,
    build_qp,
    rollout,
    solve_qp,
)

FloatArray = NDArray[np.float64]
MpcStatus = Literal["ok", "slack", "fallback"]


@dataclass(frozen=True, eq=False)
class MpcResult:
    """Outcome of one MPC step; `u` is the command to apply now."""

    u: FloatArray
    """Command (3,) world frame: vx, vy (m/s), omega (rad/s); zero on fallback."""
    states: FloatArray
    """Planned states (T+1,3) world frame (m, m, rad); row 0 is the current pose."""
    inputs: FloatArray
    """Planned inputs (T,3) world frame (m/s, m/s, rad/s); row 0 is `u`."""
    h: FloatArray
    """Barrier along the plan (T+1,); h[0] is at the current pose (nan if h failed there)."""
    status: MpcStatus
    """'ok' (hard QP solved), 'slack' (a safety row needed slack), 'fallback' (braking)."""
    solve_ms: float
    """Build + solve wall time of this step, all attempts (ms)."""
    iterations: int
    """Solver iterations over all attempts."""
    max_slack: float
    """Largest slack used (units of h); 0 unless status is 'slack'."""
    qp_status: str
    """Status of the last solver attempt (ProxSuite name), or the build error on fallback."""
    rounds: int = 1
    """Linearisations solved this step (1, or 1 + cold_start_passes without a previous plan)."""
    slack_retries: int = 0
    """Hard QPs that failed and were solved again with slack this step."""


class MpcCbf:
    """The paper's MPC-CBF (or the classic-MPC baseline), holding its previous plan."""

    def __init__(self, settings: ControllerSettings) -> None:
        self.settings = settings
        self._inputs: FloatArray | None = None
        self._solution: QpSolution | None = None
        self._goal: FloatArray | None = None
        self._rounds = 0
        self._retries = 0

    def reset(self) -> None:
        """Forget the previous plan (new goal, new map, after a stop)."""
        self._inputs = None
        self._solution = None

    def step(
        self,
        x_t: ArrayLike,
        goal: ArrayLike,
        barrier: Barrier,
        reference: ArrayLike | None = None,
    ) -> MpcResult:
        """One control cycle.

        x_t (3,) current pose [x, y, theta] world frame (m, m, rad); goal [x, y] or
        [x, y, theta] world frame; barrier: the current CBF. reference: optional (T+1,2)
        positions [x, y] (m) that stage k is pulled toward instead of the goal (the global
        path, ``services.controller.path``); the heading's bearing then aims at its last
        point. A goal different from the previous call's resets the warm start. Never
        raises for a solver failure: that is 'fallback'.
        """
        s = self.settings
        x = np.asarray(x_t, dtype=np.float64)
        if x.shape != (NX,) or not np.all(np.isfinite(x)):
            raise ControllerError(f"x_t must be 3 finite numbers, got {x.tolist()}")
        g = np.asarray(goal, dtype=np.float64).ravel()
        if g.shape not in ((2,), (3,)) or not np.all(np.isfinite(g)):
            raise ControllerError(f"goal must be [x, y] or [x, y, theta], got {g.tolist()}")
        if self._goal is None or self._goal.shape != g.shape or not np.allclose(self._goal, g):
            self.reset()
            self._goal = g
        ref = None
        if reference is not None:
            ref = np.asarray(reference, dtype=np.float64)
            if ref.shape != (s.horizon + 1, 2) or not np.all(np.isfinite(ref)):
                raise ControllerError(
                    f"reference must be ({s.horizon + 1}, 2) finite positions, got {ref.shape}"
                )

        start = time.perf_counter()
        cold = self._inputs is None
        ubar = self._operating_inputs()
        iterations = 0
        qp_status = ""
        self._rounds = self._retries = 0
        accepted: tuple[QpProblem, QpSolution] | None = None
        for attempt in range(1 + (s.cold_start_passes if cold else 0)):
            try:
                problem, solution, its, qp_status = self._solve(
                    x, g, ubar, barrier, attempt == 0, ref
                )
            except ControllerError as error:
                return self._fallback(x, barrier, start, iterations, f"build: {error}")
            self._rounds += 1
            iterations += its
            if solution is None:
                break
            accepted = (problem, solution)
            self._solution = solution
            ubar = solution.inputs
        if accepted is None:
            return self._fallback(x, barrier, start, iterations, qp_status)
        return self._accept(*accepted, barrier, start, iterations)

    # -- internals -------------------------------------------------------------------------

    def _solve(
        self,
        x: FloatArray,
        goal: FloatArray,
        ubar: FloatArray,
        barrier: Barrier,
        shift: bool,
        reference: FloatArray | None = None,
    ) -> tuple[QpProblem, QpSolution | None, int, str]:
        """Linearise about ubar (re-simulated from x); hard QP, then the slack QP.

        Returns the last problem, its solution (None when both attempts failed), the
        iterations spent and the last solver status. Raises ControllerError if building fails.
        """
        s = self.settings
        xbar = rollout(x, ubar, s.dt)
        x_ref = np.empty((s.horizon + 1, NX))
        x_ref[:, :2] = goal[:2] if reference is None else reference
        aim = goal[:2] if reference is None else reference[-1]
        x_ref[:, 2] = self._heading_reference(x, xbar, ubar, goal, aim)
        iterations = 0
        status = ""
        for slack in (False, True):
            problem = build_qp(x, x_ref, xbar, ubar, barrier, s, slack=slack)
            try:
                solution = solve_qp(
                    problem,
                    self._warm_start(problem, shift),
                    max_iter=s.max_iter,
                    eps_abs=s.eps_abs,
                    backend=s.qp_backend,
                )
            except NoSolutionFoundError as failure:
                iterations += failure.solution.iterations
                status = failure.solution.status
                if not slack:
                    self._retries += 1
                continue
            return problem, solution, iterations + solution.iterations, solution.status
        return problem, None, iterations, status

    def _operating_inputs(self) -> FloatArray:
        """Previous plan's inputs shifted one step, last repeated, clipped to the box."""
        T = self.settings.horizon
        if self._inputs is None or self._inputs.shape != (T, NU):
            return np.zeros((T, NU))
        u_max = np.asarray(self.settings.u_max)
        shifted = np.vstack([self._inputs[1:], self._inputs[-1:]])
        return np.clip(shifted, -u_max, u_max)

    def _heading_reference(
        self,
        x: FloatArray,
        xbar: FloatArray,
        ubar: FloatArray,
        goal: FloatArray,
        aim: FloatArray | None = None,
    ) -> FloatArray:
        """Reference heading per stage (T+1,), unwrapped next to the current heading; the
        bearing is toward ``aim`` [x, y] (the goal unless given).
        """
        s = self.settings
        to_goal = goal[:2] - xbar[:, :2]
        to_aim = to_goal if aim is None else aim[:2] - xbar[:, :2]
        bearing = np.arctan2(to_aim[:, 1], to_aim[:, 0])
        if s.heading_policy == "hold":
            target = np.full(xbar.shape[0], x[2])
        elif s.heading_policy == "bearing":
            target = bearing
        else:
            v = np.vstack([ubar[:, :2], ubar[-1:, :2]])
            speed = np.linalg.norm(v, axis=1)
            travel = np.arctan2(v[:, 1], v[:, 0])
            target = np.where(speed >= s.heading_min_speed, travel, bearing)
        near = np.linalg.norm(to_goal, axis=1) <= s.heading_goal_radius
        if goal.shape == (3,):
            target = np.where(near, goal[2], target)
        else:
            # No goal heading: stages near the goal keep the last reference from outside
            # (the current heading if the robot is already there).
            values = np.concatenate([[x[2]], target])
            keep = np.concatenate([[True], ~near])
            last = np.maximum.accumulate(np.where(keep, np.arange(values.size), 0))
            target = values[last][1:]
        return _unwrap_towards(float(x[2]), target)

    def _warm_start(self, problem: QpProblem, shift: bool) -> QpWarmStart | None:
        """Zero primal (the operating point is the previous plan) and its multipliers, shifted
        one step when the operating point is the shifted plan.
        """
        prev = self._solution
        if prev is None or prev.z.shape != (problem.n_vars,):
            return None
        if not shift:
            return QpWarmStart(z=np.zeros(problem.n_vars), y=prev.y, w=prev.w)
        T = problem.horizon
        y = _shift_blocks(prev.y, NX)
        w = prev.w.copy()
        w[problem.input_rows] = _shift_blocks(prev.w[problem.input_rows], NU)
        w[problem.safety_rows] = _shift_blocks(prev.w[problem.safety_rows], 1)
        if problem.n_slack:
            w[problem.slack_rows] = _shift_blocks(prev.w[problem.slack_rows], 1)
        if y.shape != (NX * (T + 1),) or w.shape != (problem.C.shape[0],):
            return None
        return QpWarmStart(z=np.zeros(problem.n_vars), y=y, w=w)

    def _accept(
        self,
        problem: QpProblem,
        solution: QpSolution,
        barrier: Barrier,
        start: float,
        iterations: int,
    ) -> MpcResult:
        u_max = np.asarray(self.settings.u_max)
        inputs = np.clip(solution.inputs, -u_max, u_max)
        states = rollout(problem.xbar[0], inputs, problem.dt)  # xbar_0 is the pose x_t
        try:
            h, _ = evaluate_barrier(barrier, states[:, :2])
        except ControllerError:
            h = np.full(states.shape[0], np.nan)
        self._inputs = inputs
        self._solution = solution
        slack_used = problem.n_slack > 0 and solution.max_slack > self.settings.slack_tolerance
        return MpcResult(
            u=inputs[0].copy(),
            states=states,
            inputs=inputs,
            h=h,
            status="slack" if slack_used else "ok",
            solve_ms=1e3 * (time.perf_counter() - start),
            iterations=iterations,
            max_slack=solution.max_slack if slack_used else 0.0,
            qp_status=solution.status,
            rounds=self._rounds,
            slack_retries=self._retries,
        )

    def _fallback(
        self, x: FloatArray, barrier: Barrier, start: float, iterations: int, qp_status: str
    ) -> MpcResult:
        """Brake: zero velocity. For a single integrator this keeps h(x) constant, so the DCBF
        condition h(x+) - h(x) >= -gamma_bar h(x) holds wherever h(x) >= 0.
        """
        self.reset()
        T = self.settings.horizon
        states = np.tile(x, (T + 1, 1))
        try:
            h0, _ = evaluate_barrier(barrier, x[None, :2])
            h = np.full(T + 1, h0[0])
        except ControllerError:
            h = np.full(T + 1, np.nan)
        return MpcResult(
            u=np.zeros(NU),
            states=states,
            inputs=np.zeros((T, NU)),
            h=h,
            status="fallback",
            solve_ms=1e3 * (time.perf_counter() - start),
            iterations=iterations,
            max_slack=0.0,
            qp_status=qp_status,
            rounds=self._rounds,
            slack_retries=self._retries,
        )


def _unwrap_towards(theta: float, target: FloatArray) -> FloatArray:
    """Each target angle shifted by a multiple of 2 pi to lie within pi of the previous one,
    starting from theta.
    """
    chain = np.unwrap(np.concatenate([[theta], target]))
    return chain[1:]


def _shift_blocks(v: FloatArray, block: int) -> FloatArray:
    """Drop the first block of `v`, repeat the last one."""
    if v.size <= block:
        return v.copy()
    return np.concatenate([v[block:], v[-block:]])
