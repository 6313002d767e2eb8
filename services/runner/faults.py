"""Fault bookkeeping and the numbers of a run with faults (pure: no bus, no HTTP).

The runner injects each :class:`~services.runner.config.FaultSpec` once the recorded
simulation time reaches its ``at``, and fills a :class:`FaultEvent` with the wall and
simulation time of the injection and of the recovery (a killed service's liveliness token
back under a new pid; a frozen service resumed and alive; a delay's ``seconds`` over).
The metrics below read only the run's record.

Applied speed. The simulator steps the robot with the command for frame ``k`` between the
truth of frame ``k`` and that of frame ``k + 1``, so the speed it applied at step ``k`` is
the distance between the two truth positions over their time difference (m/s). The speed
is read from the truth, not from the commands: it is what the robot did, whichever
command (or the simulator's own zero after its lockstep timeout) produced it.

The fault window (kill or freeze) runs from the injection to the service's first *fresh
output*: the wall time of its first publication after the injection (simulator: truth,
perception: pose, mapper: library, cbf: grid, controller: command; :func:`output_walls`),
read from the record after the run. Its liveliness token is no measure of that: after
SIGCONT a frozen service's output can come before its token (the lockstep freeze case
flaked on exactly that). Without a fresh output (the run ended first)
the window falls back to the token (``recovered_wall``), then to the end of the record.

The speed rule of a fault (kill or freeze). A step is *applied after the fault* when the
truth that follows it was published after the injection (its ``wall_time``), and *before
the service is back* when that truth was published before the window ends. Among these
steps, at most the first may move the robot (the command already computed from the last
fresh input, one control period); every later one must be zero. ``time_to_zero`` is the
simulation time from the injection (the last truth published before the API acknowledged
it: the runner, polling the bus, may have seen an older frame when it sent the request) to
the start of the first zero step.

In realtime (:func:`realtime_rule`) the simulator steps on its own clock with the newest
command, so a fault stops the robot only through a timeout: the controller's
``pose_timeout`` (no pose) or ``grid_timeout`` (no new grid), or the simulator's own
``command_timeout`` (no command). :func:`stop_window` says which one applies to a service;
a moving step that *started* (its first truth) later than that window plus one step period
after the injection breaks the rule. The period is the command in flight (a command
computed just before the timeout is applied until the next one replaces it) and the
simulator's clock (it reads the command somewhere between a step's two truths); the
start, not the end, because the truth after a step is published only once the next frame
is rendered, which under load takes tens of milliseconds more.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

from services.runner.config import FaultSpec
from services.runner.record import LibraryRow, RunRecord, TruthRow
from services.runner.restore import library_restore, restore_report

STILL = 1e-6
"""Applied speeds at or below this are zero, m/s (a zero command moves the robot by
exactly nothing; any real command moves it by at least micrometres)."""


@dataclass
class FaultEvent:
    """One fault of a run: what was asked and what happened (wall time: Unix s)."""

    spec: FaultSpec
    injected_wall: float | None = None
    """when the API acknowledged the injection (the signal is delivered then)"""
    injected_sim: float | None = None
    """the newest simulation time the runner had seen when it sent the request"""
    injected_frame: int | None = None
    pid_before: int | None = None
    recovered_wall: float | None = None
    pid_after: int | None = None
    error: str | None = None
    """Why the injection failed (the API's answer), if it did."""
    fresh_wall: float | None = None
    """kill/freeze: wall time of the service's first publication after the injection
    (:func:`first_output_after`), set from the record after the run"""

    @property
    def injected(self) -> bool:
        """Whether the API acknowledged the injection."""
        return self.injected_wall is not None and self.error is None

    @property
    def recovered(self) -> bool:
        """Whether the service is known to be back."""
        return self.recovered_wall is not None

    def window_end(self) -> float | None:
        """End of the fault window (wall time, Unix s; None: not over).

        End of the fault window (module docstring): the first fresh output for a kill
        or a freeze, else the recovery (liveliness token; a delay's seconds over).
        """
        if self.spec.action in ("kill", "freeze") and self.fresh_wall is not None:
            return self.fresh_wall
        return self.recovered_wall

    def recovery_due(self) -> float | None:
        """Freeze and delay: the wall time their ``seconds`` end (None for a kill)."""
        if self.injected_wall is None or self.spec.seconds is None:
            return None
        return self.injected_wall + self.spec.seconds


class FaultSchedule:
    """The faults of a run in order of ``at``; tells which are due and which await recovery."""

    def __init__(self, specs: list[FaultSpec]) -> None:
        self.events = [FaultEvent(s) for s in sorted(specs, key=lambda s: s.at)]

    def due(self, sim_time: float) -> list[FaultEvent]:
        """Faults not injected yet whose ``at`` the simulation time has reached."""
        return [
            e
            for e in self.events
            if e.injected_wall is None and e.error is None and sim_time >= e.spec.at
        ]

    def awaiting_recovery(self) -> list[FaultEvent]:
        """The injected faults whose recovery has not been seen yet."""
        return [e for e in self.events if e.injected and not e.recovered]


@dataclass(frozen=True)
class Step:
    """One applied simulator step: from the truth of ``frame_seq`` to the next one."""

    frame_seq: int
    t: float
    """simulation time at the start of the step, s"""
    end_wall: float
    """wall time the truth after the step was published, Unix s"""
    speed: float
    """applied speed, m/s"""
    start_wall: float = math.nan
    """wall time the truth before the step was published, Unix s (in realtime the
    simulator reads the command it applies between the two)"""


def applied_steps(truth: list[TruthRow]) -> list[Step]:
    """The applied steps between consecutive frames.

    The steps between consecutive frames (a simulator restart, where ``frame_seq``
    does not follow on, starts a new sequence and gives no step).
    """
    out = []
    for a, b in itertools.pairwise(truth):
        if b.frame_seq != a.frame_seq + 1 or b.t <= a.t:
            continue
        speed = math.hypot(b.x - a.x, b.y - a.y) / (b.t - a.t)
        out.append(Step(a.frame_seq, a.t, b.wall_time, speed, a.wall_time))
    return out


def sim_time_at(truth: list[TruthRow], wall: float) -> float | None:
    """Simulation time of the first truth published at or after ``wall`` (None if none)."""
    for r in truth:
        if r.wall_time >= wall:
            return r.t
    return None


def sim_time_before(truth: list[TruthRow], wall: float) -> float | None:
    """Simulation time of the last truth published at or before ``wall``.

    Simulation time of the last truth published at or before ``wall`` (None if none):
    the state of the world when a fault acknowledged at ``wall`` landed.
    """
    t = None
    for r in truth:
        if r.wall_time > wall:
            break
        t = r.t
    return t


def output_walls(service: str, rec: RunRecord) -> list[float] | None:
    """Wall times (Unix s, ascending) of what ``service`` published during the run.

    As far as the record holds it (None: the run records nothing of that service).
    """
    if service == "simulator":
        walls = [r.wall_time for r in rec.truth]
    elif service == "perception":
        walls = [r.wall_time for r in rec.poses]
    elif service == "mapper":
        walls = [r.wall_time for r in rec.libraries]
    elif service == "cbf":
        walls = list(rec.grid_walls.values())
    elif service == "controller":
        walls = [r.wall_time for r in rec.commands]
    else:
        return None
    return sorted(w for w in walls if math.isfinite(w))


def first_output_after(walls: list[float] | None, t0: float | None) -> float | None:
    """The first of ``walls`` after ``t0`` (None if none, or no ``t0``)."""
    if walls is None or t0 is None:
        return None
    return next((w for w in walls if w > t0), None)


def steps_while_down(ev: FaultEvent, steps: list[Step]) -> list[Step]:
    """Steps applied after the injection and before the window's end (module doc)."""
    if ev.injected_wall is None:
        return []
    end_wall = ev.window_end()
    end = math.inf if end_wall is None else end_wall
    return [s for s in steps if ev.injected_wall < s.end_wall <= end]


def stop_window(
    service: str, pose_timeout: float, grid_timeout: float, command_timeout: float
) -> float:
    """Realtime: how long (wall s) a fault of ``service`` may leave the robot moving.

    Realtime: the longest wall time (s) a fault of ``service`` may leave the robot
    moving, from the timeouts that stop it (module docstring).

    simulator: 0 (nothing steps the robot); perception: no pose, so the controller's
    ``pose_timeout`` zero, or the simulator's ``command_timeout`` on the last command,
    whichever comes first; mapper and cbf: no new grid, ``grid_timeout``; controller: no
    command, ``command_timeout``.
    """
    if service == "simulator":
        return 0.0
    if service == "perception":
        return min(pose_timeout, command_timeout)
    if service in ("mapper", "cbf"):
        return grid_timeout
    if service == "controller":
        return command_timeout
    raise ValueError(f"service: no stop window for {service!r}")


@dataclass(frozen=True)
class RealtimeRule:
    """The realtime speed rule of one fault (module docstring)."""

    window: float
    """allowed wall time of motion after the injection, s (stop window + one period)"""
    moving: int
    """steps that moved the robot while the service was down"""
    late: int
    """of them, steps that started later than ``window`` after the injection"""
    last_moving: float | None
    """wall s from the injection to the start of the last moving step (None: none)"""

    @property
    def ok(self) -> bool:
        """Whether no moving step started after the window."""
        return self.late == 0


def realtime_rule(
    ev: FaultEvent, steps: list[Step], stop_after: float, period: float
) -> RealtimeRule:
    """The realtime speed rule of one fault.

    ``stop_after``: :func:`stop_window` of the service; ``period``: the simulator's
    step period (1 / rate), s: the command in flight at the fault.
    """
    down = steps_while_down(ev, steps)
    moving = [s for s in down if s.speed > STILL]
    t0 = ev.injected_wall if ev.injected_wall is not None else 0.0
    window = stop_after + period
    late = [s for s in moving if s.start_wall - t0 > window]
    last = max((s.start_wall - t0 for s in moving), default=None)
    return RealtimeRule(window, len(moving), len(late), last)


@dataclass(frozen=True)
class SpeedRule:
    """The speed rule of one fault (module docstring)."""

    steps: int
    """steps applied while the service was down"""
    moving: int
    """of them, steps that moved the robot"""
    time_to_zero: float | None
    """simulation s from the injection to the first zero step (None: no zero step)"""
    ok: bool
    """at most the first step moved"""


def speed_rule(ev: FaultEvent, steps: list[Step], landed_sim: float | None = None) -> SpeedRule:
    """The lockstep speed rule of one fault.

    ``landed_sim``: simulation time the fault landed at (default ``ev.injected_sim``, the
    runner's view when it sent the request; :func:`sim_time_before` of the record at the
    acknowledgement is exact, the runner polling the bus at 10 Hz may lag a frame).
    """
    down = steps_while_down(ev, steps)
    moving = [s for s in down if s.speed > STILL]
    first_zero = next((s for s in down if s.speed <= STILL), None)
    t0 = ev.injected_sim if landed_sim is None else landed_sim
    ttz = None
    if first_zero is not None and t0 is not None:
        ttz = max(first_zero.t - t0, 0.0)
    ok = not moving or (len(moving) == 1 and moving[0] is down[0])
    return SpeedRule(len(down), len(moving), ttz, ok)


def fault_report(
    ev: FaultEvent, truth: list[TruthRow], libraries: list[LibraryRow]
) -> dict[str, Any]:
    """The run.json entry of one fault (its window from ``ev.fresh_wall`` when set)."""
    spec = ev.spec
    end = ev.window_end()
    landed = None if ev.injected_wall is None else sim_time_before(truth, ev.injected_wall)
    rule = speed_rule(ev, applied_steps(truth), landed)
    out: dict[str, Any] = {
        **spec.model_dump(),
        "label": spec.label,
        "injected": ev.injected,
        "error": ev.error,
        "injected_wall": ev.injected_wall,
        "requested_sim": ev.injected_sim,
        "requested_frame": ev.injected_frame,
        "injected_sim": landed if landed is not None else ev.injected_sim,
        "pid_before": ev.pid_before,
        "pid_after": ev.pid_after,
        "recovered": ev.recovered,
        "recovered_wall": ev.recovered_wall,
        "recovered_sim": None
        if ev.recovered_wall is None
        else sim_time_at(truth, ev.recovered_wall),
        "recovery_seconds": None
        if ev.recovered_wall is None or ev.injected_wall is None
        else ev.recovered_wall - ev.injected_wall,
        "fresh_wall": ev.fresh_wall,
        "window_seconds": None
        if end is None or ev.injected_wall is None
        else end - ev.injected_wall,
        "steps_while_down": rule.steps,
        "moving_steps_while_down": rule.moving,
        "time_to_zero": rule.time_to_zero,
        "speed_rule_ok": rule.ok,
    }
    if spec.service == "mapper" and spec.action == "kill":
        lr = library_restore(ev, libraries)
        if lr is not None:
            out["library"] = restore_report(lr)
    return out
