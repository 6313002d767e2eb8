"""The controller's bus shell: pose, grid, goal and live settings in; one VelocityCommand per
pose (and a Plan whenever a QP was solved) out.

Inputs: PoseEstimate/1 on ``perception/pose``, CbfGrid/2 on ``cbf/grid``, Goal/1 on ``goal``,
Path/1 on ``planner/path``, SettingsUpdate/1 on ``settings/controller``. Outputs:
VelocityCommand/1 on ``controller/cmd_vel`` and Plan/1 on ``controller/plan``. Subscription
callbacks only hand messages over; every computation happens in the node's loop.

Timing (ARCHITECTURE.md "Time"):

* One command per received pose. Its header carries the pose's ``frame_seq`` and ``stamp``
  (the simulator in lockstep applies the command whose ``frame_seq`` is its last frame), its
  body the pose's ``seq`` (``pose_seq``) and the used grid's ``seq`` (``grid_seq``, -1 none).
* ``clock = "lockstep"`` (default): the command for the pose of frame n waits, up to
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

Fail-safe (ARCHITECTURE.md "Reliability rules"), every stop is a zero command:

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

Global path (``follow_path``, default on; `services.controller.path`): the MPC's stage
references lie along the planner's path, k * ``path_speed`` * dt ahead of the robot's
projection. In lockstep the command for frame n waits, once grid n is in, up to ``path_wait``
s for the path of frame n (derived from grid n); a timeout (``path_wait_timeouts``) marks the
planner down, and until a path arrives again no command waits for one. A path is followed only
if its status is ``ok``, it was planned to the current goal and it is fresh (lockstep: of this
frame; realtime: younger than ``path_timeout``); otherwise the reference is the goal, as
without a planner. Which one each command used is counted (``reference.path``,
``reference.goal``) and shown by the gauge ``following_path`` (1/0).

Progress: the distance still to go (along the path, or to the goal) must drop by
``stuck_progress`` every ``stuck_time`` s of simulation time; otherwise a solved command's
status is ``stuck`` (it still moves; the planner answers by replanning around the region).
The count restarts with a new goal, a switch between path and goal, a new path that was not
just an ``age`` replan, and every stop.

A new goal resets the MPC's warm start (`MpcCbf.step` compares goals); every stop resets it
too. A new grid replaces the barrier at once. Live settings are applied all-or-nothing: the
update's dotted keys (``Q.0`` sets one weight, a string like ``"[1, 1, 0.5]"`` a whole tuple)
are re-validated strictly as a whole ControllerSettings, a rejection is logged and counted in
``settings_rejected``; an accepted update rebuilds the MPC. Updates queue up (none is lost)
and are applied in order before the next command.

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
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError

from schemas.keys import CBF_GRID, CMD_VEL, GOAL, PATH, PLAN, POSE, settings_topic
from schemas.messages import (
    CbfGrid,
    CommandStatus,
    Goal,
    Path,
    Plan,
    PoseEstimate,
    SettingsUpdate,
    SettingValue,
    VelocityCommand,
)
from services.bus import Bus, Latest, Queue
from services.controller.config import ControllerSettings
from services.controller.errors import ControllerError
from services.controller.failsafe import GoalSpec, decide, goal_reached
from services.controller.mpc import MpcCbf, MpcResult
from services.controller.path import PathGeometry, PathTracker, ProgressMonitor
from services.foundation.errors import GridFieldError
from services.foundation.grid_field import GridField
from services.runtime import SettingsError, apply_override, parse_value, validation_reason

log = logging.getLogger("semnav.controller")

ZERO = np.zeros(3)
MAX_WAIT = 0.1
"""Longest single wait of the loop (s), so that a stop request is noticed promptly."""


def updated_settings(
    settings: ControllerSettings, values: Mapping[str, SettingValue]
) -> ControllerSettings:
    """`settings` with every dotted key of `values` applied, re-validated strictly as a whole
    (so ``True`` is not a number and ``"0.5"`` not a float).

    ``"Q.1": 2.0`` replaces one element of a tuple field; a string value for a tuple field is
    parsed as a TOML literal (``"Q": "[1, 1, 0.5]"``). Raises SettingsError naming the
    offending key or field; nothing is applied then.
    """
    data: dict[str, Any] = settings.model_dump()
    for key, value in values.items():
        _override(data, key, value)
    try:
        return ControllerSettings.model_validate(data, strict=True)
    except ValidationError as exc:
        raise SettingsError(validation_reason(exc)) from None


def _lookup(data: Mapping[str, Any], parts: list[str]) -> Any:
    node: Any = data
    for p in parts:
        if not isinstance(node, Mapping) or p not in node:
            return None
        node = node[p]
    return node


def _override(data: dict[str, Any], key: str, value: SettingValue) -> None:
    parts = key.split(".")
    if len(parts) >= 2 and parts[-1].isdigit():
        container = _lookup(data, parts[:-1])
        if isinstance(container, list | tuple):
            index = int(parts[-1])
            if index >= len(container):
                raise SettingsError(f"{key}: index {index} out of range (length {len(container)})")
            items = list(container)
            items[index] = value
            apply_override(data, ".".join(parts[:-1]), tuple(items))
            return
    current = _lookup(data, parts)
    if isinstance(current, list | tuple) and isinstance(value, str):
        parsed = parse_value(value)
        apply_override(data, key, tuple(parsed) if isinstance(parsed, list) else parsed)
    else:
        apply_override(data, key, value)


@dataclass(frozen=True)
class ReceivedPose:
    """A pose and when it arrived (monotonic wall time, s)."""

    msg: PoseEstimate
    received: float


@dataclass(frozen=True)
class ReceivedGrid:
    """A grid, its sampler, when it arrived and when its map data first arrived (monotonic
    wall time, s: a grid re-sent or rebuilt from the same library keeps the data's time).
    """

    msg: CbfGrid
    field: GridField
    received: float
    data_received: float


def map_data(grid: CbfGrid) -> tuple[str, int, float, int]:
    """What identifies the map data of a grid: the library it was built from."""
    return (grid.library_source, grid.library_seq, grid.library_stamp, grid.library_frame_seq)


@dataclass(frozen=True)
class ReceivedPath:
    """A path, its geometry (None unless status ok) and when it arrived (monotonic, s)."""

    msg: Path
    geometry: PathGeometry | None
    received: float


class ControllerNode:
    """The controller's loop state: newest inputs, the MPC, publishers; `run` is the loop."""

    def __init__(
        self,
        bus: Bus,
        settings: ControllerSettings,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.bus = bus
        self.settings = settings
        self.mpc = MpcCbf(settings)
        self._clock = clock
        self._poses: Latest[PoseEstimate] = bus.latest(POSE)
        self._grids: Latest[CbfGrid] = bus.latest(CBF_GRID)
        self._goals: Latest[Goal] = bus.latest(GOAL)
        self._paths: Latest[Path] = bus.latest(PATH)
        self._updates: Queue[SettingsUpdate] = bus.queue(settings_topic(bus.service), maxlen=64)
        self._cmd_pub = bus.publisher(CMD_VEL)
        self._plan_pub = bus.publisher(PLAN)
        self.goal: GoalSpec | None = None
        self.grid: ReceivedGrid | None = None
        self.last_pose: PoseEstimate | None = None
        self._pending: ReceivedPose | None = None
        self._fresh_since = clock()
        self._next_stale: float | None = None
        self._goal_held = False
        """The current goal was reached and the pose has stayed inside its tolerance since."""
        self._map_problem: str | None = None
        """Why the last command stopped on the map ('stale_map'), for status and logs."""
        self.path: ReceivedPath | None = None
        self._tracker: PathTracker | None = None
        self._progress = ProgressMonitor(settings.stuck_time, settings.stuck_progress)
        self._ref_mode: tuple[str, float] | None = None
        self._planner_down = False
        self._path_wait_from: float | None = None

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
        """Take new inputs; answer the waiting pose when its grid is ready, or publish the
        stale-pose stop when due; otherwise wait for input until the next deadline.
        """
        now = self._clock()
        self._take_inputs(now)
        if self._pending is not None:
            if self._grid_ready(self._pending, now) and self._path_ready(self._pending, now):
                pose, self._pending = self._pending, None
                self._path_wait_from = None
                self._answer(pose.msg, now)
                return
            deadline = self._pending.received + self.settings.grid_wait
            if self._path_wait_from is not None:
                deadline = self._path_wait_from + self.settings.path_wait
        else:
            deadline = self._stale_due()
            if now >= deadline:
                self._publish_stale()
                self._next_stale = now + self.settings.dt
                deadline = self._next_stale
        self.bus.wait(min(max(deadline - now, 0.0), MAX_WAIT))

    # -- inputs ------------------------------------------------------------------------------

    def _take_inputs(self, now: float) -> None:
        # The pose first: whatever arrived before it (settings, goal, grid) is then seen too.
        pose = self._poses.take()
        for update in self._updates.drain():
            self._apply_settings(update)
        goal = self._goals.take()
        if goal is not None:
            self._set_goal(goal)
        grid = self._grids.take()
        if grid is not None:
            self._set_grid(grid, now)
        path = self._paths.take()
        if path is not None:
            self._set_path(path, now)
        if pose is not None:
            if self._pending is not None:
                self.bus.status.count("poses_superseded")
            self._pending = ReceivedPose(pose, now)
            self.last_pose = pose
            self._fresh_since = now
            self._next_stale = None

    def _apply_settings(self, update: SettingsUpdate) -> None:
        try:
            if update.service != self.bus.service:
                raise SettingsError(f"service: update is for {update.service!r}")
            new = updated_settings(self.settings, update.values)
        except SettingsError as exc:
            self.bus.status.count("settings_rejected")
            log.warning("settings update %s rejected: %s", dict(update.values), exc)
            return
        self.settings = new
        self.mpc = MpcCbf(new)
        self._progress = ProgressMonitor(new.stuck_time, new.stuck_progress)
        self.bus.status.count("settings_applied")
        log.info("settings updated: %s", dict(update.values))

    def _set_goal(self, goal: Goal) -> None:
        try:
            spec = GoalSpec(x=goal.x, y=goal.y, theta=goal.theta, tolerance=goal.tolerance)
        except ControllerError as exc:
            self.bus.status.count("goal_rejected")
            log.warning("goal rejected: %s", exc)
            return
        if spec != self.goal:  # the same goal again (a latched re-delivery) changes nothing
            self._goal_held = False
            self._progress.reset()
            log.info("goal (%.2f, %.2f) from %s", spec.x, spec.y, goal.source or "?")
        self.goal = spec

    def _set_grid(self, grid: CbfGrid, now: float) -> None:
        try:
            field = GridField(grid.origin, grid.resolution, grid.h)
        except GridFieldError as exc:
            self.bus.status.count("grid_rejected")
            log.warning("grid %d rejected: %s", grid.seq, exc)
            return
        old = self.grid
        same_data = old is not None and map_data(old.msg) == map_data(grid)
        self.grid = ReceivedGrid(grid, field, now, old.data_received if old and same_data else now)

    def _grid_ready(self, pose: ReceivedPose, now: float) -> bool:
        if self.settings.clock == "realtime":
            return True
        if self.grid is not None and self.grid.msg.frame_seq >= pose.msg.frame_seq:
            return True
        if now - pose.received >= self.settings.grid_wait:
            self.bus.status.count("grid_wait_timeouts")
            return True
        return False

    # -- global path (reference and progress) ------------------------------------------------

    def _set_path(self, path: Path, now: float) -> None:
        geometry = None
        if path.status == "ok":
            try:
                geometry = PathGeometry.of(path.waypoints)
            except ControllerError as exc:
                self.bus.status.count("path_rejected")
                log.warning("path %d rejected: %s", path.seq, exc)
                return
        self.path = ReceivedPath(path, geometry, now)
        self._planner_down = False

    def _path_ready(self, pose: ReceivedPose, now: float) -> bool:
        """Lockstep: has the path of the pose's frame come (or is there no point waiting)?"""
        s = self.settings
        if not s.follow_path or s.clock == "realtime" or self.goal is None or self._planner_down:
            return True
        if self.grid is None or self.grid.msg.frame_seq < pose.msg.frame_seq:
            return True  # no fresh grid: the command is a stop anyway
        if self.path is not None and self.path.msg.frame_seq >= pose.msg.frame_seq:
            return True
        if self._path_wait_from is None:
            self._path_wait_from = now
        if now - self._path_wait_from >= s.path_wait:
            self.bus.status.count("path_wait_timeouts")
            self._planner_down = True
            log.warning(
                "no path for frame %d within %.2f s: following the goal until a path arrives",
                pose.msg.frame_seq,
                s.path_wait,
            )
            return True
        return False

    def _usable_path(self, pose: PoseEstimate, now: float) -> ReceivedPath | None:
        """The path to follow for this pose, or None (then the goal is the reference)."""
        s, p, goal = self.settings, self.path, self.goal
        if not s.follow_path or p is None or p.geometry is None or goal is None:
            return None
        if p.msg.goal is None or math.hypot(p.msg.goal[0] - goal.x, p.msg.goal[1] - goal.y) > 1e-3:
            return None
        if s.clock == "lockstep":
            return p if p.msg.frame_seq >= pose.frame_seq else None
        fresh = now - p.received <= s.path_timeout and pose.stamp - p.msg.stamp <= s.path_timeout
        return p if fresh else None

    def _reference(
        self, pose: PoseEstimate, x: np.ndarray, now: float
    ) -> tuple[np.ndarray | None, float]:
        """Stage references (T+1,2) along the path (None: the goal) and the distance still
        to go (m) for the progress monitor.
        """
        s = self.settings
        assert self.goal is not None
        p = self._usable_path(pose, now)
        if p is None or p.geometry is None:
            mode: tuple[str, float] = ("goal", 0.0)
            if mode != self._ref_mode:
                self._progress.reset()
            self._ref_mode, self._tracker = mode, None
            self.bus.status.count("reference.goal")
            self.bus.status.set("following_path", 0)
            return None, math.hypot(x[0] - self.goal.x, x[1] - self.goal.y)
        mode = ("path", p.msg.planned_stamp)
        if mode != self._ref_mode or self._tracker is None:
            if self._ref_mode is None or self._ref_mode[0] != "path" or p.msg.reason != "age":
                self._progress.reset()
            self._tracker = PathTracker(p.geometry)
        self._ref_mode = mode
        step = s.path_speed * s.dt
        s0 = self._tracker.update(x[:2], step * s.horizon)
        self.bus.status.count("reference.path")
        self.bus.status.set("following_path", 1)
        return self._tracker.reference(s0, step, s.horizon), self._tracker.remaining(s0)

    def _progress_status(self, status: CommandStatus, t: float, to_go: float) -> CommandStatus:
        """'stuck' for a solved command when the distance to go has not dropped."""
        stuck = self._progress.update(t, to_go)
        return "stuck" if stuck and status in ("ok", "slack") else status

    def _stale_due(self) -> float:
        if self._next_stale is not None:
            return self._next_stale
        return self._fresh_since + self.settings.pose_timeout

    # -- outputs -----------------------------------------------------------------------------

    def _answer(self, pose: PoseEstimate, now: float) -> None:
        """The command for one pose: a stop (zero) or one MPC step, plus its Plan."""
        s = self.settings
        x = np.array([pose.x, pose.y, pose.theta])
        grid = self.grid
        map_stamp = None
        age = 0.0
        if grid is not None:
            # the age of the map *data* (the library the grid was built from) on one clock:
            # the larger of its sim age and the wall time since that data first arrived
            age = max(pose.stamp - grid.msg.library_stamp, now - grid.data_received)
            map_stamp = now - age
        goal = self.goal
        if goal is None or not goal_reached(x, goal, s):
            self._goal_held = False
        # The pose being answered is fresh (pose staleness is the timer's business).
        reason = decide(
            now,
            now,
            map_stamp,
            goal,
            x,
            s,
            map_degraded=None if grid is None else grid.msg.degraded,
            goal_held=self._goal_held,
        )
        if (
            reason is None
            and s.clock == "lockstep"
            and grid is not None
            and grid.msg.frame_seq < pose.frame_seq
        ):
            reason = "stale_input"  # this frame's grid did not come within grid_wait
        self._note_map(reason, grid, age)
        self._fresh_since = now
        if reason is not None:
            self._goal_held = reason == "goal_reached"
            self.mpc.reset()
            self._progress.reset()
            self._publish_command(pose, ZERO, reason, 0.0, self._h_at(x))
            return
        assert grid is not None and goal is not None  # decide checked both
        reference, to_go = self._reference(pose, x, now)
        result = self.mpc.step(x, goal.as_array(), grid.field, reference)
        h0 = float(result.h[0])
        self.bus.status.set("solve_us_last", round(1e3 * result.solve_ms))
        self.bus.status.count("qp_rounds", result.rounds)
        self.bus.status.count("qp_slack_retries", result.slack_retries)
        if (
            result.status != "fallback"
            and goal_reached(x, goal, s)
            and float(np.hypot(result.u[0], result.u[1])) < s.goal_settle_speed
        ):
            # settled inside the tolerance: the plan gets no closer (the CBF holds it)
            self._goal_held = True
            self.mpc.reset()
            self._progress.reset()
            self._publish_command(
                pose, ZERO, "goal_reached", result.solve_ms, h0 if math.isfinite(h0) else None
            )
            return
        status = self._progress_status(result.status, pose.stamp, to_go)
        self._publish_command(
            pose, result.u, status, result.solve_ms, h0 if math.isfinite(h0) else None
        )
        if result.status != "fallback" and np.all(np.isfinite(result.h)):
            self._publish_plan(pose, result)

    def _note_map(self, reason: str | None, grid: ReceivedGrid | None, age: float) -> None:
        """Keep why the robot stops on the map in the status (``last_error``) and log each
        change once; the CBF's ``degraded`` reason is passed on as it is.
        """
        problem = None
        if reason == "stale_map" and grid is not None:
            g = grid.msg
            problem = (
                f"stale_map: grid {g.seq} not built from the newest library: cbf "
                f"degraded: {g.degraded}"
                if g.degraded is not None
                else f"stale_map: map data {age:.2f} s old (library {g.library_seq} of "
                f"frame {g.library_frame_seq}, t = {g.library_stamp:.2f} s) > "
                f"grid_timeout {self.settings.grid_timeout} s"
            )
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
            self._progress.reset()
        pose = self.last_pose
        x = None if pose is None else np.array([pose.x, pose.y, pose.theta])
        self._publish_command(pose, ZERO, "stale_input", 0.0, None if x is None else self._h_at(x))

    def _emergency_stop(self) -> None:
        """After an exception: zero command with status 'fallback' for the pose in hand."""
        pose = self._pending.msg if self._pending is not None else self.last_pose
        self._pending = None
        self._fresh_since = self._clock()
        try:
            self.mpc.reset()
            self._publish_command(pose, ZERO, "fallback", 0.0, None, degraded=True)
        except Exception as exc:
            self.bus.status.error("failsafe", exc)

    def _publish_command(
        self,
        pose: PoseEstimate | None,
        u: np.ndarray,
        status: CommandStatus,
        solve_ms: float,
        h: float | None,
        *,
        degraded: bool = False,
    ) -> None:
        """Publish one command; counters and state are updated first, so that whoever sees
        the command sees them too.
        """
        grid = self.grid
        self.bus.status.count(f"status.{status}")
        degraded = degraded or status in ("stale_input", "stale_map")
        self.bus.status.state = "degraded" if degraded else "running"
        self._cmd_pub.put(
            VelocityCommand(
                stamp=0.0 if pose is None else pose.stamp,
                frame_seq=-1 if pose is None else pose.frame_seq,
                vx=float(u[0]),
                vy=float(u[1]),
                omega=float(u[2]),
                status=status,
                solve_ms=max(float(solve_ms), 0.0),
                h=h,
                pose_seq=-1 if pose is None else pose.seq,
                grid_seq=-1 if grid is None else grid.msg.seq,
            )
        )
        self.bus.status.tick()

    def _publish_plan(self, pose: PoseEstimate, result: MpcResult) -> None:
        s = self.mpc.settings
        self.bus.status.count("plans")
        self._plan_pub.put(
            Plan(
                stamp=pose.stamp,
                frame_seq=pose.frame_seq,
                states=np.ascontiguousarray(result.states, dtype=np.float64),
                inputs=np.ascontiguousarray(result.inputs, dtype=np.float64),
                h=np.ascontiguousarray(result.h, dtype=np.float64),
                dt=s.dt,
                gamma=s.gamma_bar,
                controller=s.controller,
            )
        )

    def _h_at(self, x: np.ndarray) -> float | None:
        if self.grid is None:
            return None
        value = float(self.grid.field.value(x[None, :2])[0])
        return value if math.isfinite(value) else None


def run(bus: Bus, settings: ControllerSettings, stop: threading.Event) -> None:
    """Service entry point (`services.runtime.service_main`)."""
    node = ControllerNode(bus, settings)
    bus.start()
    log.info(
        "controller %s, clock %s, T %d, dt %.3g s, gamma_bar %.3g",
        settings.controller,
        settings.clock,
        settings.horizon,
        settings.dt,
        settings.gamma_bar,
    )
    node.run(stop)
