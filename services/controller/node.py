"""The controller's bus shell: pose, grid, goal and live settings in; one VelocityCommand per
pose (and a Plan whenever a QP was solved) out.

Inputs: PoseEstimate/1 on ``perception/pose``, CbfGrid/1 on ``cbf/grid``, Goal/1 on ``goal``,
SettingsUpdate/1 on ``settings/controller``. Outputs: VelocityCommand/1 on
``controller/cmd_vel`` and Plan/1 on ``controller/plan``. Subscription callbacks only hand
messages over; every computation happens in the node's loop.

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
* ``stale_input`` (grid): the grid's age exceeds ``grid_timeout``, the age being the larger of
  the pose's stamp minus the grid's stamp (simulation seconds: deterministic in lockstep) and
  the wall time since the grid arrived; in lockstep also a grid older than the pose's frame
  after ``grid_wait`` (above).
* ``no_map`` until a grid exists, ``no_goal`` until a goal exists, ``goal_reached`` within the
  goal's tolerance (`services.controller.failsafe.decide` orders these checks).
* Any exception in the loop is counted (``errors``, ``last_error``) and answered with a zero
  command with status ``fallback``, and the loop goes on.

A new goal resets the MPC's warm start (`MpcCbf.step` compares goals); every stop resets it
too. A new grid replaces the barrier at once. Live settings are applied all-or-nothing: the
update's dotted keys (``Q.0`` sets one weight, a string like ``"[1, 1, 0.5]"`` a whole tuple)
are re-validated strictly as a whole ControllerSettings, a rejection is logged and counted in
``settings_rejected``; an accepted update rebuilds the MPC. Updates queue up (none is lost)
and are applied in order before the next command.

Counters: ``status.<status>`` per command, ``solve_us_last`` (build + solve of the last MPC
step, microseconds), ``plans``, ``settings_applied``, ``settings_rejected``,
``goal_rejected``, ``grid_rejected``, ``grid_wait_timeouts``, ``poses_superseded``.
ServiceStatus ``state`` is ``degraded`` while the inputs are stale or after an exception.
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

from schemas.messages import (
    CbfGrid,
    CommandStatus,
    Goal,
    Plan,
    PoseEstimate,
    SettingsUpdate,
    SettingValue,
    VelocityCommand,
)
from services.bus import Bus, Latest, Queue
from services.cbf.errors import CbfError
from services.cbf.sampling import GridField
from services.controller.config import ControllerSettings
from services.controller.errors import ControllerError
from services.controller.failsafe import GoalSpec, decide
from services.controller.mpc import MpcCbf, MpcResult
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
    """A grid, its sampler and when it arrived (monotonic wall time, s)."""

    msg: CbfGrid
    field: GridField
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
        self._poses: Latest[PoseEstimate] = bus.latest("perception/pose", PoseEstimate)
        self._grids: Latest[CbfGrid] = bus.latest("cbf/grid", CbfGrid)
        self._goals: Latest[Goal] = bus.latest("goal", Goal)
        self._updates: Queue[SettingsUpdate] = bus.queue(
            f"settings/{bus.service}", SettingsUpdate, maxlen=64
        )
        self._cmd_pub = bus.publisher("controller/cmd_vel", VelocityCommand)
        self._plan_pub = bus.publisher("controller/plan", Plan)
        self.goal: GoalSpec | None = None
        self.grid: ReceivedGrid | None = None
        self.last_pose: PoseEstimate | None = None
        self._pending: ReceivedPose | None = None
        self._fresh_since = clock()
        self._next_stale: float | None = None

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
        stale-pose stop when due; otherwise wait for input until the next deadline."""
        now = self._clock()
        self._take_inputs(now)
        if self._pending is not None:
            if self._grid_ready(self._pending, now):
                pose, self._pending = self._pending, None
                self._answer(pose.msg, now)
                return
            deadline = self._pending.received + self.settings.grid_wait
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
        self.bus.status.count("settings_applied")
        log.info("settings updated: %s", dict(update.values))

    def _set_goal(self, goal: Goal) -> None:
        try:
            self.goal = GoalSpec(x=goal.x, y=goal.y, theta=goal.theta, tolerance=goal.tolerance)
        except ControllerError as exc:
            self.bus.status.count("goal_rejected")
            log.warning("goal rejected: %s", exc)

    def _set_grid(self, grid: CbfGrid, now: float) -> None:
        try:
            field = GridField(grid.origin, grid.resolution, grid.h)
        except CbfError as exc:
            self.bus.status.count("grid_rejected")
            log.warning("grid %d rejected: %s", grid.seq, exc)
            return
        self.grid = ReceivedGrid(grid, field, now)

    def _grid_ready(self, pose: ReceivedPose, now: float) -> bool:
        if self.settings.clock == "realtime":
            return True
        if self.grid is not None and self.grid.msg.frame_seq >= pose.msg.frame_seq:
            return True
        if now - pose.received >= self.settings.grid_wait:
            self.bus.status.count("grid_wait_timeouts")
            return True
        return False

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
        grid_stamp = None
        if grid is not None:  # the grid's age on one clock: the larger of sim and wall age
            age = max(pose.stamp - grid.msg.stamp, now - grid.received)
            grid_stamp = now - age
        # The pose being answered is fresh (pose staleness is the timer's business).
        reason = decide(now, now, grid_stamp, self.goal, x, s)
        if (reason is None and s.clock == "lockstep" and grid is not None
                and grid.msg.frame_seq < pose.frame_seq):
            reason = "stale_input"  # this frame's grid did not come within grid_wait
        self._fresh_since = now
        if reason is not None:
            self.mpc.reset()
            self._publish_command(pose, ZERO, reason, 0.0, self._h_at(x))
            return
        assert grid is not None and self.goal is not None  # decide checked both
        result = self.mpc.step(x, self.goal.as_array(), grid.field)
        h0 = float(result.h[0])
        self.bus.status.set("solve_us_last", round(1e3 * result.solve_ms))
        self.bus.status.count("qp_rounds", result.rounds)
        self.bus.status.count("qp_slack_retries", result.slack_retries)
        self._publish_command(
            pose, result.u, result.status, result.solve_ms, h0 if math.isfinite(h0) else None
        )
        if result.status != "fallback" and np.all(np.isfinite(result.h)):
            self._publish_plan(pose, result)

    def _publish_stale(self) -> None:
        self.mpc.reset()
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
        the command sees them too."""
        grid = self.grid
        self.bus.status.count(f"status.{status}")
        degraded = degraded or status == "stale_input"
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
