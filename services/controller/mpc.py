"""Receding-horizon MPC-CBF: operating point, heading policy, retries, recovery, braking.

Each `MpcCbf.step` first looks at h at the current pose. Inside an unsafe region (h < 0) it
does not solve for the goal: it backs out along grad h (`services.controller.recovery`,
status 'recover'). Otherwise it linearises about the previous plan shifted one step (last
input repeated, re-simulated from the current pose) and solves the hard QP. Without a
previous plan (first step, new goal, after a fallback or a recovery), or when the hard QP
about it is infeasible, the operating point is standing still at the current pose, followed
by `cold_start_passes` re-linearisations about the QP's own solution (a standstill
linearisation sees only the gradient at the pose, none at all on a cut-off plateau; the
passes let the plan see the obstacles ahead; a pass whose hard QP fails keeps the plan of
the pass before). Linearised at standstill, braking satisfies every safety row whenever
h >= 0 (each row reads 0 >= -gamma_bar h(x_t), or 0 >= -h(x_t) for the state rows), so
that hard QP is feasible. An infeasible hard QP about the previous plan is an artefact of
that operating point: when the plan runs through an object, rows about its stages inside the
object's flat interior (grad h = 0) cannot be met by any input, and rows about stages beyond
it extrapolate the far side's gradient back to the robot; a slack QP about such a plan
(measured in the pilot evaluation) pays those rows and drives on along the old plan into the
object. Only when the standstill hard QP fails too (a solver failure) is the slack QP solved
(status 'slack'), and when that fails the robot brakes (zero velocity, 'fallback').

The heading policy is `services.controller.heading`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from services.controller.barrier import (
    Barrier,
    BarrierSample,
    evaluate_barrier,
    sample_barrier,
)
from services.controller.config import ControllerSettings
from services.controller.errors import ControllerError, NoSolutionFoundError
from services.controller.heading import heading_reference
from services.controller.qp import NU, NX, QpProblem, QpSolution, QpWarmStart, build_qp, rollout
from services.controller.recovery import first_step_scale, recovery_command
from services.controller.solve import solve_qp
from services.foundation.arrays import FloatArray

MpcStatus = Literal["ok", "slack", "fallback", "recover"]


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
    """'ok' (hard QP solved), 'slack' (a safety row needed slack), 'fallback' (braking),
    'recover' (h < 0 at the pose: a step out along grad h, or braking where there is none;
    `qp_status` says which)."""
    solve_ms: float
    """Build + solve wall time of this step, all attempts (ms)."""
    iterations: int
    """Solver iterations over all attempts."""
    max_slack: float
    """Largest slack used (units of h); 0 unless status is 'slack'."""
    qp_status: str
    """Status of the last solver attempt (ProxSuite name), the build error on fallback, or
    'recover: ascent|flat|no_ascent' (`services.controller.recovery.Recovery.kind`)."""
    rounds: int = 1
    """Linearisations solved this step: 1 about the previous plan, 1 + cold_start_passes
    without one, 2 + cold_start_passes when the one about the previous plan failed (fewer
    when a pass fails hard and with slack: the passes stop there); 0 on recovery."""
    slack_retries: int = 0
    """Hard QPs that failed and were retried this step (about standstill after the previous
    plan's, with slack after the standstill one's)."""
    step_scale: float = 1.0
    """Factor (1, 0.95, ..., 0) the plan's first velocity was scaled by so that the first
    step keeps its safety row on the barrier itself (`recovery.first_step_scale`)."""


class MpcCbf:
    """The paper's MPC-CBF (or the classic-MPC baseline), holding its previous plan."""

    def __init__(self, settings: ControllerSettings) -> None:
        self.settings = settings
        self._u_max: FloatArray = np.asarray(settings.u_max, dtype=np.float64)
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
        if x.shape != (NX,) or not np.isfinite(x).all():
            raise ControllerError(f"x_t must be 3 finite numbers, got {x.tolist()}")
        g = np.asarray(goal, dtype=np.float64).ravel()
        if g.shape not in ((2,), (3,)) or not np.isfinite(g).all():
            raise ControllerError(f"goal must be [x, y] or [x, y, theta], got {g.tolist()}")
        if (
            self._goal is None
            or self._goal.shape != g.shape
            or not ((self._goal == g).all() or np.allclose(self._goal, g))
        ):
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
        self._rounds = self._retries = 0
        try:
            at_pose = sample_barrier(barrier, x)
        except ControllerError as error:
            return self._fallback(x, barrier, start, 0, f"build: {error}")
        if float(at_pose.h[0]) < 0.0:
            return self._recover(x, barrier, start)
        iterations = 0
        qp_status = ""
        if self._inputs is not None:
            try:
                problem, solution, iterations, qp_status = self._solve(
                    x, g, self._operating_inputs(), barrier, at_pose, True, ref, slack=False
                )
            except ControllerError as error:
                return self._fallback(x, barrier, start, iterations, f"build: {error}")
            self._rounds += 1
            if solution is not None:
                return self._accept(problem, solution, barrier, start, iterations)
            self._retries += 1
            self.reset()  # the old plan's operating point admits no safe plan: start afresh
        ubar = np.zeros((s.horizon, NU))
        accepted: tuple[QpProblem, QpSolution] | None = None
        for attempt in range(1 + s.cold_start_passes):
            try:
                problem, solution, its, qp_status = self._solve(
                    x, g, ubar, barrier, at_pose, attempt == 0, ref, slack=False
                )
                iterations += its
                if solution is None:
                    self._retries += 1
                    problem, solution, its, qp_status = self._solve(
                        x, g, ubar, barrier, at_pose, attempt == 0, ref, slack=True
                    )
                    iterations += its
            except ControllerError as error:
                return self._fallback(x, barrier, start, iterations, f"build: {error}")
            self._rounds += 1
            if solution is None:
                break  # keep the plan of the pass before, if any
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
        at_pose: BarrierSample,
        shift: bool,
        reference: FloatArray | None,
        *,
        slack: bool,
    ) -> tuple[QpProblem, QpSolution | None, int, str]:
        """Linearise about ubar (re-simulated from x) and solve the hard or the slack QP.

        ``at_pose`` is the barrier at x, evaluated once per step (xbar_0 = x).

        Returns the problem, its solution (None when the solver failed), the iterations
        spent and the solver status. Raises ControllerError if building fails.
        """
        s = self.settings
        xbar = rollout(x, ubar, s.dt)
        x_ref = np.empty((s.horizon + 1, NX))
        x_ref[:, :2] = goal[:2] if reference is None else reference
        aim = goal[:2] if reference is None else reference[-1]
        x_ref[:, 2] = heading_reference(s, x, xbar, ubar, goal, aim)
        problem = build_qp(x, x_ref, xbar, ubar, barrier, s, slack=slack, at_start=at_pose)
        try:
            solution = solve_qp(
                problem,
                self._warm_start(problem, shift),
                max_iter=s.max_iter,
                eps_abs=s.eps_abs,
                backend=s.qp_backend,
            )
        except NoSolutionFoundError as failure:
            return problem, None, failure.solution.iterations, failure.solution.status
        return problem, solution, solution.iterations, solution.status

    def _operating_inputs(self) -> FloatArray:
        """Previous plan's inputs shifted one step, last repeated, clipped to the box."""
        T = self.settings.horizon
        if self._inputs is None or self._inputs.shape != (T, NU):
            return np.zeros((T, NU))
        shifted = np.empty((T, NU))
        shifted[:-1] = self._inputs[1:]
        shifted[-1] = self._inputs[-1]
        return np.clip(shifted, -self._u_max, self._u_max, out=shifted)

    def _warm_start(self, problem: QpProblem, shift: bool) -> QpWarmStart | None:
        """The warm start: zero primal and the previous multipliers.

        Zero primal (the operating point is the previous plan) and its multipliers, shifted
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
        if y.shape != (NX * (T + 1),) or w.shape != (problem.C_csc.shape[0],):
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
        inputs = np.clip(solution.inputs, -self._u_max, self._u_max)
        states = rollout(problem.xbar[0], inputs, problem.dt)  # xbar_0 is the pose x_t
        scale = 1.0
        try:
            h, _ = evaluate_barrier(barrier, states[:, :2])
            certify = (
                self._retries > 0
                or problem.n_slack > 0
                or self.settings.first_step_check == "always"
            )
            bound = (1.0 - self.settings.gamma_bar) * h[0] if problem.kind == "cbf" else 0.0
            if certify and h[1] < bound:
                # the linearisation let the first step break its row on the barrier itself
                scale, _ = first_step_scale(
                    states[0], inputs[0], float(h[0]), barrier, self.settings
                )
                inputs[0, :2] *= scale
                states = rollout(problem.xbar[0], inputs, problem.dt)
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
            step_scale=scale,
        )

    def _recover(self, x: FloatArray, barrier: Barrier, start: float) -> MpcResult:
        """Recovery inside the unsafe region: one checked step out along grad h.

        H < 0 at x: one checked step out along grad h (or braking), no goal, no QP. The
        plan is that step, then standing still (the next step decides again).
        """
        self.reset()
        try:
            rec = recovery_command(x, barrier, self.settings)
        except ControllerError as error:
            return self._fallback(x, barrier, start, 0, f"recover: {error}")
        T = self.settings.horizon
        inputs = np.zeros((T, NU))
        inputs[0] = rec.u
        states = rollout(x, inputs, self.settings.dt)
        try:
            h, _ = evaluate_barrier(barrier, states[:, :2])
        except ControllerError:
            h = np.full(T + 1, np.nan)
        return MpcResult(
            u=rec.u.copy(),
            states=states,
            inputs=inputs,
            h=h,
            status="recover",
            solve_ms=1e3 * (time.perf_counter() - start),
            iterations=0,
            max_slack=0.0,
            qp_status=f"recover: {rec.kind}",
            rounds=0,
            slack_retries=0,
        )

    def _fallback(
        self, x: FloatArray, barrier: Barrier, start: float, iterations: int, qp_status: str
    ) -> MpcResult:
        """Brake: zero velocity (keeps h constant for a single integrator).

        Brake: zero velocity. For a single integrator this keeps h(x) constant, so the DCBF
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


def _shift_blocks(v: FloatArray, block: int) -> FloatArray:
    """Drop the first block of `v`, repeat the last one."""
    if v.size <= block:
        return v.copy()
    return np.concatenate([v[block:], v[-block:]])
