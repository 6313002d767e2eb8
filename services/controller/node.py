"""The controller's bus shell: pose, grid, goal, path and settings in; commands out.

One VelocityCommand per pose (and a Plan whenever a QP was solved) goes out.

Inputs: PoseEstimate/1 on ``perception/pose``, CbfGrid/2 on ``cbf/grid``, Goal/1 on ``goal``,
Path/1 on ``planner/path``, SettingsUpdate/1 on ``settings/controller``. Outputs:
VelocityCommand/1 on ``controller/cmd_vel`` and Plan/1 on ``controller/plan``. Subscription
callbacks only hand messages over; every computation happens in the node's loop.

Timing (docs/architecture.md, "How a frame travels to a command"):

* One command per received pose. Its header carries the pose's ``frame_seq`` and ``stamp``
  (the simulator in lockstep applies the command whose ``frame_seq`` is its last frame), its
  body the pose's ``seq`` (``pose_seq``) and the used grid's ``seq`` (``grid_seq``, -1 none).
* ``clock = "lockstep"`` (default; the rule: `services.runtime.lockstep`): the command for
  the pose of frame n waits, up to
  ``grid_wait`` s of wall time, for a grid with ``frame_seq >= n`` (the grid derived from the
  same frame, which arrives once the mapper and the CBF service have processed frame n); after
  the wait (counted in ``grid_wait_timeouts``) the pose is answered with a zero
  ``stale_input`` command: in lockstep the frame's grid is the fresh map, and one that did not
  come means the map pipeline (perception, mapper, CBF) is down or stalled, so the robot does
  not drive on an older map (a killed or frozen mapper would otherwise move it for up to
  ``grid_timeout`` s of wall time, several steps).
  ``clock = "realtime"``: the newest grid is used at once.
* While a pose waits, the loop keeps taking poses, grids, goals and settings: a newer pose
  supersedes the waiting one (counted in ``poses_superseded``; the older pose gets no command).

Fail-safe (docs/architecture.md, "Reliability, in one place"), every stop is a zero command:

* ``stale_input`` (pose): no pose arrived for ``pose_timeout`` s of wall time, counted from
  the later of the last pose's receipt and the command that answered it (a pose waiting for its
  grid suspends the count, the wait is bounded by ``grid_wait``). The node then publishes a
  zero command on a timer, every ``dt`` s, until a pose arrives; its header carries the last
  pose's ``frame_seq`` and ``stamp`` (-1 and 0.0 before the first pose). A command answering a
  pose treats that pose as fresh.
* ``stale_input`` (grid, lockstep): the grid of the pose's frame did not come within
  ``grid_wait`` (above): the map pipeline is down or stalled.
* ``stale_map``: the grid is not built from the newest library (its ``degraded`` is set:
  the CBF rejected the newest library or failed to build it, and sent its last good grid
  again), or the map *data* is older than ``grid_timeout``. The age is that of the library
  the grid was built from: the larger of the pose's stamp minus ``library_stamp``
  (simulation seconds: deterministic in lockstep) and the wall time since a grid of that
  library first arrived (a grid re-sent or rebuilt from the same library does not renew
  it). The header of the grid (stamp, frame_seq: the newest library received) never
  counts as map age. The reason (the CBF's, or the age) is kept in ``last_error``.
* ``no_map`` until a grid exists, ``no_goal`` until a goal exists.
* ``goal_reached``: the robot drives to the goal itself, not to the rim of its tolerance
  circle. It stops once within ``goal_settle_fraction`` of the goal's tolerance (goal
  heading, if any, met), or once settled inside the tolerance (the MPC's planned speed
  below ``goal_settle_speed``: the robot gets no closer, e.g. the CBF holds it back).
  Having stopped it holds still while its estimate stays inside the tolerance (estimate
  jitter does not restart it). This is the controller's own belief from its estimated
  pose; whether a run reached its goal is judged on the true pose by the simulator and
  ``semnav run`` (README, "Running an experiment").
  `services.controller.failsafe.decide` orders these checks.
* Any exception in the loop is counted (``errors``, ``last_error``) and answered with a zero
  command with status ``fallback``, and the loop goes on.

Global path (``follow_path``, default on): the MPC follows the planner's path when one is
usable, else the goal, and watches progress (`services.controller.following`: the rules, and
when a solved command is ``stuck``). In lockstep the command for frame n waits, once grid n
is in, up to ``path_wait`` s for the path of frame n (`services.controller.waiting`); a
timeout (``path_wait_timeouts``) marks the planner down, and until a path arrives again no
command waits for one. Which reference each command used is counted (``reference.path``,
``reference.goal``) and shown by the gauge ``following_path`` (1/0).

A new goal resets the MPC's warm start (`MpcCbf.step` compares goals); every stop resets it
too. A new grid replaces the barrier at once. Live settings (`services.runtime.LiveSettings`)
are applied all-or-nothing: the update's dotted keys (``Q.0`` sets one weight, a string like
``"[1, 1, 0.5]"`` a whole tuple) are re-validated strictly as a whole ControllerSettings, a
rejection is counted in ``settings_rejected`` with its reason in ``last_error`` (logged once);
an accepted update rebuilds the MPC. Updates queue up (none is lost) and are applied in order
before the next command. A refused goal, grid or path is counted (``goal_rejected``,
``grid_rejected``, ``path_rejected``) the same way.

Counters: ``status.<status>`` per command, ``solve_us_last`` (build + solve of the last MPC
step, microseconds), ``plans``, ``settings_applied``, ``settings_rejected``,
``goal_rejected``, ``grid_rejected``, ``grid_wait_timeouts``, ``poses_superseded``,
``path_rejected``, ``path_wait_timeouts``, ``reference.path``, ``reference.goal``,
``following_path``.
ServiceStatus ``state`` is ``degraded`` while the inputs or the map are stale or after an
exception.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

import numpy as np

from schemas.keys import CBF_GRID, CMD_VEL, GOAL, PATH, PLAN, POSE
from schemas.messages import CbfGrid, CommandStatus, Goal, Path, PoseEstimate
from services.bus import Bus, Latest
from services.controller.config import ControllerSettings
from services.controller.errors import ControllerError
from services.controller.failsafe import GoalSpec, goal_reached
from services.controller.following import PathFollowing, pose_state
from services.controller.inputs import ReceivedGrid, ReceivedPath, ReceivedPose
from services.controller.messages import command_message, plan_message
from services.controller.mpc import MpcCbf, MpcResult
from services.controller.stops import stop_reason
from services.controller.waiting import PoseWait, StaleTimer
from services.foundation.arrays import FloatArray
from services.foundation.errors import GridFieldError
from services.runtime import LiveNode, start_node

log = logging.getLogger("semnav.controller")

ZERO = np.zeros(3)
MAX_WAIT = 0.1
"""Longest single wait of the loop (s), so that a stop request is noticed promptly."""


class ControllerNode(LiveNode[ControllerSettings]):
    """The controller's loop state: newest inputs, the MPC, publishers; `run` is the loop."""

    def __init__(
        self,
        bus: Bus,
        settings: ControllerSettings,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(bus, settings)
        self.mpc = MpcCbf(settings)
        self._clock = clock
        self._poses: Latest[PoseEstimate] = bus.latest(POSE)
        self._grids: Latest[CbfGrid] = bus.latest(CBF_GRID)
        self._goals: Latest[Goal] = bus.latest(GOAL)
        self._paths: Latest[Path] = bus.latest(PATH)
        self._cmd_pub = bus.publisher(CMD_VEL)
        self._plan_pub = bus.publisher(PLAN)
        self.goal: GoalSpec | None = None
        self.grid: ReceivedGrid | None = None
        self.last_pose: PoseEstimate | None = None
        self.following = PathFollowing(settings)
        self.waiting = PoseWait(clock)
        """The pose waiting for its command (lockstep: for its frame's grid and path)."""
        self.stale = StaleTimer(clock())
        """When the stale-pose stop is due."""
        self._goal_held = False
        """The current goal was reached and the pose has stayed inside its tolerance since."""
        self._map_problem: str | None = None
        """Why the last command stopped on the map ('stale_map'), for status and logs."""

    def describe(self) -> str:
        """The start-up line of the log."""
        s = self.settings
        return (
            f"controller {s.controller}, clock {s.clock}, T {s.horizon:d}, dt {s.dt:.3g} s, "
            f"gamma_bar {s.gamma_bar:.3g}"
        )

    # -- loop --------------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Serve until `stop` is set; never raises for a bad input or a failed step."""
        while not stop.is_set():
            try:
                self.cycle()
            except Exception as exc:  # the robot must not keep driving: stop it, go on
                self.bus.status.error("cycle", exc)
                self._emergency_stop()
                self.bus.wait(min(self.settings.dt, MAX_WAIT))

    def cycle(self) -> None:
        """One turn of the loop: take new inputs, then answer or stop or wait.

        The waiting pose is answered when its grid (and path) are ready; without one the
        stale-pose stop goes out when due; otherwise the loop waits for input until the
        next deadline.
        """
        now = self._clock()
        self._take_inputs(now)
        pending = self.waiting.pose
        if pending is not None:
            if self._grid_ready(now) and self._path_ready(pending, now):
                self.waiting.take()
                self._answer(pending.msg, now)
                return
            deadline = self.waiting.deadline
        else:
            deadline = self.stale.due(self.settings.pose_timeout)
            if now >= deadline:
                self._publish_stale()
                deadline = self.stale.stopped(now, self.settings.dt)
        self.bus.wait(min(max(deadline - now, 0.0), MAX_WAIT))

    # -- inputs ------------------------------------------------------------------------------

    def _take_inputs(self, now: float) -> None:
        # The pose first: whatever arrived before it (settings, goal, grid) is then seen too.
        pose = self._poses.take()
        new = self.live.poll()
        if new is not None:
            self.mpc = MpcCbf(new)
            self.following.configure(new)
        goal = self._goals.take()
        if goal is not None:
            self._set_goal(goal)
        grid = self._grids.take()
        if grid is not None:
            try:
                self.grid = ReceivedGrid.of(grid, now, self.grid)
            except GridFieldError as exc:
                self.bus.status.refuse("grid", f"grid {grid.seq}: {exc}")
        path = self._paths.take()
        if path is not None:
            try:
                self.following.receive(ReceivedPath.of(path, now))
            except ControllerError as exc:
                self.bus.status.refuse("path", f"path {path.seq}: {exc}")
        if pose is not None:
            if self.waiting.start(ReceivedPose(pose, now), self.settings.grid_wait):
                self.bus.status.count("poses_superseded")
            self.last_pose = pose
            self.stale.pose_arrived(now)

    def _set_goal(self, goal: Goal) -> None:
        try:
            spec = GoalSpec(x=goal.x, y=goal.y, theta=goal.theta, tolerance=goal.tolerance)
        except ControllerError as exc:
            self.bus.status.refuse("goal", str(exc))
            return
        if spec != self.goal:  # the same goal again (a latched re-delivery) changes nothing
            self._goal_held = False
            self.following.progress.reset()
            log.info("goal (%.2f, %.2f) from %s", spec.x, spec.y, goal.source or "?")
        self.goal = spec

    def _grid_ready(self, now: float) -> bool:
        """Has the grid of the pose's frame come (or has the wait for it timed out)?"""
        if self.settings.clock == "realtime":
            return True
        newest = None if self.grid is None else self.grid.msg.frame_seq
        verdict = self.waiting.grid_verdict(newest, now)
        if verdict == "timed_out":
            self.bus.status.count("grid_wait_timeouts")
        return verdict != "waiting"

    def _path_ready(self, pose: ReceivedPose, now: float) -> bool:
        """Lockstep: has the path of the pose's frame come (or is there no point waiting)?"""
        s, n = self.settings, pose.msg.frame_seq
        if (
            not s.follow_path
            or s.clock == "realtime"
            or self.goal is None
            or self.following.planner_down
        ):
            return True
        if self.grid is None or self.grid.msg.frame_seq < n:
            return True  # no fresh grid: the command is a stop anyway
        path = self.following.path
        newest = None if path is None else path.msg.frame_seq
        verdict = self.waiting.path_verdict(newest, s.path_wait, now)
        if verdict == "timed_out":
            self.bus.status.count("path_wait_timeouts")
            self.following.planner_down = True
            log.warning(
                "no path for frame %d within %.2f s: following the goal until a path arrives",
                n,
                s.path_wait,
            )
        return verdict != "waiting"

    # -- outputs -----------------------------------------------------------------------------

    def _answer(self, pose: PoseEstimate, now: float) -> None:
        """The command for one pose: a stop (zero) or one MPC step, plus its Plan."""
        s = self.settings
        x = pose_state(pose)
        grid, goal = self.grid, self.goal
        if goal is None or not goal_reached(x, goal, s):
            self._goal_held = False
        reason, age = stop_reason(pose, x, grid, goal, s, now, self._goal_held)
        self._note_map(reason, grid, age)
        self.stale.answered(now)
        if reason is not None:
            self._goal_held = reason == "goal_reached"
            self._stop(pose, reason, 0.0, self._h_at(x))
            return
        assert grid is not None and goal is not None  # decide checked both
        ref = self.following.reference(pose, x, goal, s, now)
        self.bus.status.count(f"reference.{ref.kind}")
        self.bus.status.set("following_path", int(ref.kind == "path"))
        result = self.mpc.step(x, goal.as_array(), grid.field, ref.points)
        h0 = float(result.h[0])
        h = h0 if math.isfinite(h0) else None
        self.bus.status.set("solve_us_last", round(1e3 * result.solve_ms))
        self.bus.status.count("qp_rounds", result.rounds)
        self.bus.status.count("qp_slack_retries", result.slack_retries)
        if (
            result.status not in ("fallback", "recover")
            and goal_reached(x, goal, s)
            and float(np.hypot(result.u[0], result.u[1])) < s.goal_settle_speed
        ):
            # settled inside the tolerance: the plan gets no closer (the CBF holds it)
            self._goal_held = True
            self._stop(pose, "goal_reached", result.solve_ms, h)
            return
        status = self.following.status(result.status, pose.stamp, ref.to_go)
        self._publish_command(pose, result.u, status, result.solve_ms, h)
        if result.status != "fallback" and np.all(np.isfinite(result.h)):
            self._publish_plan(pose, result)

    def _stop(
        self, pose: PoseEstimate, reason: CommandStatus, solve_ms: float, h: float | None
    ) -> None:
        """A zero command for ``pose``: the MPC's warm start and the progress count reset."""
        self.mpc.reset()
        self.following.progress.reset()
        self._publish_command(pose, ZERO, reason, solve_ms, h)

    def _note_map(self, reason: str | None, grid: ReceivedGrid | None, age: float) -> None:
        """Keep why the robot stops on the map in the status (``last_error``).

        Each change is logged once; the CBF's ``degraded`` reason is passed on as it is.
        """
        problem = None
        if reason == "stale_map" and grid is not None:
            problem = grid.stale_map_reason(age, self.settings.grid_timeout)
        if problem is not None:
            self.bus.status.last_error = problem[:500]
            if self._map_problem is None:
                log.warning("%s", problem)
        elif self._map_problem is not None:
            log.info("map fresh again")
        self._map_problem = problem

    def _publish_stale(self) -> None:
        if self.settings.clock == "realtime":
            # In lockstep the world waits for the next pose's command, so the plan (and the
            # progress monitor) stay valid across the pause; forgetting them would make the
            # next command depend on wall time (a slow step under load), and the run on more
            # than its seed.
            self.mpc.reset()
            self.following.progress.reset()
        pose = self.last_pose
        h = None if pose is None else self._h_at(pose_state(pose))
        self._publish_command(pose, ZERO, "stale_input", 0.0, h)

    def _emergency_stop(self) -> None:
        """After an exception: zero command with status 'fallback' for the pose in hand."""
        pending = self.waiting.take()
        pose = pending.msg if pending is not None else self.last_pose
        self.stale.answered(self._clock())
        try:
            self.mpc.reset()
            self._publish_command(pose, ZERO, "fallback", 0.0, None, degraded=True)
        except Exception as exc:
            self.bus.status.error("failsafe", exc)

    def _publish_command(
        self,
        pose: PoseEstimate | None,
        u: FloatArray,
        status: CommandStatus,
        solve_ms: float,
        h: float | None,
        *,
        degraded: bool = False,
    ) -> None:
        """Publish one command; counters and state are updated first.

        Whoever sees the command then sees them too.
        """
        self.bus.status.count(f"status.{status}")
        degraded = degraded or status in ("stale_input", "stale_map")
        self.bus.status.state = "degraded" if degraded else "running"
        grid_seq = -1 if self.grid is None else self.grid.msg.seq
        self._cmd_pub.put(command_message(pose, u, status, solve_ms, h, grid_seq))
        self.bus.status.tick()

    def _publish_plan(self, pose: PoseEstimate, result: MpcResult) -> None:
        self.bus.status.count("plans")
        self._plan_pub.put(plan_message(pose, result, self.mpc.settings))

    def _h_at(self, x: FloatArray) -> float | None:
        if self.grid is None:
            return None
        value = float(self.grid.field.value(x[None, :2])[0])
        return value if math.isfinite(value) else None


def run(bus: Bus, settings: ControllerSettings, stop: threading.Event) -> None:
    """Service entry point (`services.runtime.service_main`)."""
    start_node(bus, ControllerNode(bus, settings), stop)
