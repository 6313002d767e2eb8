"""How a run ends: the one definition of "reached", and the progress rule for "stuck" (pure).

Reached (the definition ``semnav run`` reports, and the simulator's ``scenario_end``
``goal_reached`` rule): the robot's *true* position within the goal's ``tolerance`` and,
if the goal has a ``heading``, its true heading within ``heading_tolerance`` of it, at a
frame of the run. The controller's ``goal_reached`` status is only its own belief from
its estimated pose; it never decides a run.

Stuck (:class:`ProgressSettings`): the robot makes progress when its true distance to the
goal falls at least ``min_progress`` below the best distance so far. Simulated time without
progress accumulates only while the controller is driving, i.e. its command for the step
is not a hold for missing input (``stale_input``, ``stale_map``, ``no_map``, ``no_goal``,
or no command at all): a robot waiting for a stalled map pipeline is waiting, not stuck.
Once ``stuck_after`` s have accumulated the run ends ``stuck`` and reports ``stuck_for``,
the accumulated time. A restarted simulator (time going backwards) starts the rule afresh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict, Field

from services.foundation.scenario import GoalSpec

HELD = frozenset({"stale_input", "stale_map", "no_map", "no_goal"})
"""Controller statuses that hold the robot for missing input: no progress is expected."""


class ProgressSettings(BaseModel):
    """The progress rule of a run (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    stuck_after: float = Field(10.0, gt=0.0, le=3600.0)
    """simulated s of driving without progress after which the run ends 'stuck'"""
    min_progress: float = Field(0.05, gt=0.0, le=10.0)
    """m: the distance to the goal must fall this far below its best to count as progress"""


def _wrap(a: float) -> float:
    return math.remainder(a, math.tau)


def within_goal(x: float, y: float, theta: float, goal: GoalSpec) -> bool:
    """The one definition of reached: the true pose inside the goal's tolerances.

    The one definition of reached: true pose (m, m, rad, world frame) inside the goal's
    position tolerance and, if it has a heading, within its heading tolerance.
    """
    if math.hypot(x - goal.position[0], y - goal.position[1]) > goal.tolerance:
        return False
    return goal.heading is None or abs(_wrap(theta - goal.heading)) <= goal.heading_tolerance


@dataclass
class ProgressTracker:
    """Feeds on one true pose per frame, in order; says when the run is stuck."""

    settings: ProgressSettings
    goal: GoalSpec
    best: float = math.inf
    """Best (smallest) true distance to the goal since the last progress, m."""
    stalled: float = 0.0
    """Simulated s of driving since the last progress."""
    last_t: float | None = None

    def update(self, t: float, x: float, y: float, status: str | None) -> bool:
        """The robot is at (x, y) at sim time ``t``; True once the run is stuck.

        The robot is at (x, y) at sim time ``t``; ``status`` is the controller's status
        of the command applied since the previous frame (None: no command came). True once
        the run is stuck.
        """
        dist = math.hypot(x - self.goal.position[0], y - self.goal.position[1])
        if self.last_t is None or t < self.last_t:  # first frame, or a restarted simulator
            self.best, self.stalled, self.last_t = dist, 0.0, t
            return False
        dt, self.last_t = t - self.last_t, t
        if dist <= self.best - self.settings.min_progress:
            self.best, self.stalled = dist, 0.0
            return False
        if status is not None and status not in HELD:
            self.stalled += dt
        return self.stalled >= self.settings.stuck_after - 1e-9


@dataclass
class Verdict:
    """Why a run ended, as ``semnav run`` reports it."""

    end_reason: str
    """goal_reached | collision | stuck | timeout | wall_timeout | ..."""
    end_time: float | None
    """Sim time of the end (for goal_reached: of reaching the goal), s."""
    stuck_for: float | None = None
    """stuck: simulated s of driving without progress."""


class RunJudge:
    """Follows a run's truth frame by frame and says when it is stuck.

    Follows a run's truth frame by frame (in order, each frame once) with the controller
    status of the step before it, and says when it is stuck; `final` gives the verdict.
    """

    def __init__(self, goal: GoalSpec, settings: ProgressSettings) -> None:
        self.goal = goal
        self.tracker = ProgressTracker(settings, goal)
        self.fed = 0
        """Truth rows consumed so far."""
        self.stuck_at: tuple[float, int, float] | None = None
        """(sim time, frame_seq, stuck_for) of the frame where the run became stuck."""
        self._inside_since: float | None = None
        """Sim time since which the robot is inside the goal (None: outside)."""

    def feed(
        self, t: float, frame_seq: int, x: float, y: float, theta: float, status: str | None
    ) -> bool:
        """One frame's true pose and the status of the command that led to it.

        One frame's true pose and the status of the command applied to reach it; True
        when the run is stuck at this frame (then it stays stuck).
        """
        self.fed += 1
        inside = within_goal(x, y, theta, self.goal)
        if not inside:
            self._inside_since = None
        elif self._inside_since is None:
            self._inside_since = t
        if self.stuck_at is not None:
            return True
        if not inside and self.tracker.update(t, x, y, status):
            self.stuck_at = (t, frame_seq, self.tracker.stalled)
            return True
        if inside:  # at the goal: nothing is stuck; the rule starts afresh if it leaves
            self.tracker.update(t, x, y, None)
        return False

    def final(self, reason: str, end_time: float | None) -> Verdict:
        """The verdict of a run that ended for ``reason``.

        The verdict of a run that ended for ``reason`` (the simulator's scenario_end
        reason, 'collision', 'stuck' or 'wall_timeout'): a run whose robot stands inside the
        goal at its last frame reached it, whatever ended it but a collision; a run found
        stuck that then ran out of time was stuck.
        """
        if reason == "goal_reached":
            return Verdict(reason, end_time)
        if reason != "collision" and self._inside_since is not None:
            return Verdict("goal_reached", self._inside_since)
        if reason in ("stuck", "timeout", "wall_timeout") and self.stuck_at is not None:
            return Verdict("stuck", self.stuck_at[0], self.stuck_at[2])
        return Verdict(reason, end_time)
