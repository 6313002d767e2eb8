"""Typed settings of the controller service (MPC-CBF weights, limits, solver and fail-safe)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from services.foundation.constraints import GammaBar, NonNegative, Positive

Weights = tuple[NonNegative, NonNegative, NonNegative]
PositiveWeights = tuple[Positive, Positive, Positive]


class ControllerSettings(BaseModel):
    """Settings of the MPC-CBF controller (docs/math.md section 3).

    State `x = [x, y, theta]` (m, m, rad) and input `u = [vx, vy, omega]` (m/s, m/s, rad/s),
    both in the world frame. Weights are the diagonals of Q, R, P.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    controller: Literal["cbf", "state"] = "cbf"
    """Safety rows: 'cbf' = discrete-time CBF h(x_k+1) - h(x_k) >= -gamma_bar h(x_k) (the paper's
    MPC-CBF); 'state' = classic-MPC baseline h(x_k) >= 0 for k = 1..T."""
    horizon: int = Field(20, ge=1, le=200)
    """Prediction horizon T (steps)."""
    dt: float = Field(0.2, gt=0.0, le=5.0)
    """Step of the prediction model (s); 5 Hz."""
    Q: Weights = Field((1.0, 1.0, 0.5))
    """Stage state weight diag (1/m^2, 1/m^2, 1/rad^2) on x_k - x_ref, k < T."""
    R: PositiveWeights = Field((0.5, 0.5, 0.1))
    """Stage input weight diag (s^2/m^2, s^2/m^2, s^2/rad^2) on u_k."""
    P: Weights = Field((10.0, 10.0, 2.0))
    """Terminal state weight diag (1/m^2, 1/m^2, 1/rad^2) on x_T - x_ref."""
    u_max: PositiveWeights = Field((0.5, 0.5, 1.0))
    """Symmetric input box |vx|, |vy| <= u_max[0:2] (m/s), |omega| <= u_max[2] (rad/s)."""
    gamma_bar: GammaBar = 0.1
    """DCBF decay gamma_bar in (0, 1]; smaller is more conservative (paper: 0.1 in simulation, 0.03
    on the robot)."""
    slack_linear: Positive = 1.0e4
    """Linear penalty on each safety-row slack (cost per unit of h); exact penalty when larger than
    the rows' multipliers."""
    slack_quadratic: Positive = 1.0e4
    """Quadratic penalty on each safety-row slack (cost per unit of h^2)."""
    slack_tolerance: Positive = 1.0e-5
    """A slack above this (units of h) makes the command status 'slack' instead of 'ok'."""
    recovery_speed: Positive = 0.2
    """Inside an unsafe region (h < 0 at the pose) the controller does not pursue the goal: it backs
    out along grad h at this speed (m/s, clipped to u_max), status 'recover'
    (services/controller/recovery.py)."""
    recovery_min_gradient: Positive = 0.05
    """Recovery brakes (zero command, status 'recover') where |grad h| is below this (1/m): the flat
    inside of an object gives no direction out."""
    recovery_backtracks: int = Field(4, ge=0, le=30)
    """Recovery halves its step up to this many times until h one step ahead grows; when none does
    it brakes."""
    first_step_check: Literal["retries", "always"] = "retries"
    """When the plan's first step must keep its safety row on the barrier itself (not only on the
    linearisation), its velocity scaled down in steps of 5 % until it does: 'retries' = for plans
    solved after a failed hard QP or with slack; 'always' = for every plan."""
    qp_backend: Literal["dense", "sparse", "condensed_daqp"] = "sparse"
    """QP solver: 'sparse' (proxqp.sparse on the delta-variable QP, the default: its result depends
    only on the QP, so a lockstep run repeats bit for bit and a replay reproduces the commands
    exactly), 'dense' (proxqp.dense, diagonal Hessian: its last bits depend on where its work memory
    lies in the process) or 'condensed_daqp' (DAQP, a dual active-set solver, on the condensed
    inputs-only QP: the same optimum within the tolerance, its result depends only on the QP,
    several times faster than 'sparse' (benchmarks/bench_controller.py); it changes trajectories
    within the solver tolerance, so runs differ from the default's)."""
    max_iter: int = Field(100, ge=1, le=100_000)
    """ProxSuite iteration cap per solve. A feasible warm-started QP takes ~5-30; an infeasible one
    otherwise runs for hundreds of ms (~70 us per iteration at T = 20)."""
    cold_start_passes: int = Field(2, ge=0, le=20)
    """Extra re-linearisations about the QP's own solution when there is no previous plan to warm
    start from (first step, new goal, after a fallback)."""
    eps_abs: Positive = 1.0e-6
    """ProxSuite absolute tolerance (residuals)."""
    goal_tolerance: Positive = 0.1
    """Default goal position tolerance (m) when a goal gives none."""
    goal_settle_fraction: float = Field(0.25, gt=0.0, le=1.0)
    """The robot drives to the goal itself, not to the rim of its tolerance: it stops
    ('goal_reached') once within this fraction of the goal's tolerance, or once settled inside the
    tolerance (planned speed below goal_settle_speed)."""
    goal_settle_speed: Positive = 0.02
    """Inside the goal tolerance, a planned speed below this (m/s) counts as settled: the robot
    cannot get closer (e.g. the CBF holds it) and stops."""
    goal_heading_tolerance: Positive = 0.3
    """Goal heading tolerance (rad), used only when the goal gives a heading."""
    pose_timeout: Positive = 0.5
    """Pose older than this (s) stops the robot with status 'stale_input'."""
    grid_timeout: Positive = 3.0
    """Map data older than this (s) stops the robot with status 'stale_map': the age of the library
    the CBF grid was built from (CbfGrid.library_stamp against the pose's stamp, and the wall time
    since that data first arrived), not of the grid message."""
    heading_policy: Literal["travel", "bearing", "hold"] = "travel"
    """Heading reference per stage: 'travel' = direction of the planned velocity (previous plan),
    'bearing' = bearing to the goal, 'hold' = keep the current heading. Near the goal a goal
    heading, if given, takes over."""
    heading_min_speed: Positive = 0.05
    """Below this planned speed (m/s) 'travel' falls back to the bearing to the goal."""
    heading_goal_radius: Positive = 0.5
    """Within this distance of the goal (m) the goal heading (if any) is the reference; without one
    the heading is held."""

    clock: Literal["lockstep", "realtime"] = "lockstep"
    """Node timing: 'lockstep' = the command for pose n waits (up to grid_wait) for the grid derived
    from frame n; 'realtime' = the newest grid is used at once."""
    grid_wait: Positive = Field(1.0, le=60.0)
    """Lockstep: longest wall time (s) a pose waits for the grid with frame_seq >= its own; after it
    the newest grid is used."""

    follow_path: bool = True
    """Follow the global planner's Path/1 (planner/path): the MPC's stage references lie along the
    path; without a fresh path, the goal (today's local behaviour). False: always the goal."""
    path_speed: Positive = 0.5
    """Stage k's reference is k * path_speed * dt m of arc length ahead of the robot's projection on
    the path (m/s); the horizon's reach is T * dt * path_speed."""
    path_wait: Positive = Field(0.5, le=60.0)
    """Lockstep: once the grid of frame n is in, longest wall time (s) the command waits for the
    path of frame n. After a timeout the planner counts as down (no more waiting, goal-directed)
    until a path arrives again."""
    path_timeout: Positive = 3.0
    """Realtime: a path older than this (s, sim or wall) is not followed."""
    stuck_time: Positive = 5.0
    """Status 'stuck' after this long (s of simulation time) without progress along the path (toward
    the goal without one)."""
    stuck_progress: Positive = 0.15
    """A drop of the distance still to go by this much (m) counts as progress."""

    @model_validator(mode="after")
    def _check_slack_tolerance(self) -> ControllerSettings:
        if self.slack_tolerance >= 1.0:
            raise ValueError("slack_tolerance must be < 1 (units of h)")
        return self
