"""Fail-safe gate in front of the MPC: decides when the robot must stand still, and why."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from services.controller.config import ControllerSettings
from services.controller.errors import ControllerError

StopReason = Literal["stale_input", "stale_map", "no_map", "no_goal", "goal_reached"]


@dataclass(frozen=True)
class GoalSpec:
    """A navigation goal in the world frame (the core's view of Goal/1)."""

    x: float
    """Goal x (m)."""
    y: float
    """Goal y (m)."""
    theta: float | None = None
    """Goal heading (rad), or None for any heading."""
    tolerance: float | None = None
    """Position tolerance (m); None uses `ControllerSettings.goal_tolerance`."""

    def __post_init__(self) -> None:
        values = {"x": self.x, "y": self.y, "theta": self.theta, "tolerance": self.tolerance}
        for name, value in values.items():
            if value is not None and not math.isfinite(value):
                raise ControllerError(f"goal {name} must be finite, got {value}")
        if self.tolerance is not None and self.tolerance <= 0.0:
            raise ControllerError(f"goal tolerance must be > 0, got {self.tolerance}")

    def as_array(self) -> np.ndarray:
        """[x, y] or [x, y, theta] for `MpcCbf.step`."""
        if self.theta is None:
            return np.array([self.x, self.y])
        return np.array([self.x, self.y, self.theta])


def goal_distance(pose: ArrayLike, goal: GoalSpec) -> float:
    """Distance (m) of pose [x, y, ...] from the goal position."""
    p = np.asarray(pose, dtype=np.float64)
    return math.hypot(float(p[0]) - goal.x, float(p[1]) - goal.y)


def goal_tolerance(goal: GoalSpec, settings: ControllerSettings) -> float:
    """The goal's position tolerance (m), or the settings' default."""
    return settings.goal_tolerance if goal.tolerance is None else goal.tolerance


def heading_ok(pose: ArrayLike, goal: GoalSpec, settings: ControllerSettings) -> bool:
    """Whether the pose's heading meets the goal's (always, for a goal without one).

    True when the goal has no heading or pose's heading is within
    `settings.goal_heading_tolerance` of it.
    """
    if goal.theta is None:
        return True
    error = math.remainder(float(np.asarray(pose, dtype=np.float64)[2]) - goal.theta, math.tau)
    return abs(error) <= settings.goal_heading_tolerance


def goal_reached(pose: ArrayLike, goal: GoalSpec, settings: ControllerSettings) -> bool:
    """Whether the pose is inside the goal region (position and heading tolerance).

    True when pose [x, y, theta] is within the goal's position tolerance and, if the goal has
    a heading, within `settings.goal_heading_tolerance` of it (the goal *region*; the
    controller stops only once converged inside it, see `goal_converged`).
    """
    return goal_distance(pose, goal) <= goal_tolerance(goal, settings) and heading_ok(
        pose, goal, settings
    )


def goal_converged(pose: ArrayLike, goal: GoalSpec, settings: ControllerSettings) -> bool:
    """Whether the pose has converged on the goal itself, not just its tolerance rim.

    True when pose is within `goal_settle_fraction` of the goal's tolerance (and the goal
    heading, if any, is met): the controller has driven to the goal itself, not to the rim of
    its tolerance circle, and may stop with 'goal_reached'.
    """
    close = goal_distance(pose, goal) <= settings.goal_settle_fraction * goal_tolerance(
        goal, settings
    )
    return close and heading_ok(pose, goal, settings)


def decide(
    now: float,
    pose_stamp: float | None,
    map_stamp: float | None,
    goal: GoalSpec | None,
    pose: ArrayLike | None,
    settings: ControllerSettings,
    map_degraded: str | None = None,
    goal_held: bool = False,
) -> StopReason | None:
    """Why the robot must stand still now, or None to go and solve the MPC.

    `now` and the stamps are seconds on one clock; `map_stamp` is when the grid's *map data*
    (the library it was built from, not the grid message) is from; None means never
    received. `map_degraded` is the grid's `degraded` reason (None: built from the newest
    library). `goal_held`: this goal was already reached and the pose is still inside its
    tolerance (hysteresis, so that estimate jitter does not restart the robot). Checks, in
    order: no pose or a pose older than `pose_timeout` -> 'stale_input'; no grid ->
    'no_map'; a grid not built from the newest library, or map data older than
    `grid_timeout` -> 'stale_map'; no goal -> 'no_goal'; converged at the goal, or held
    there -> 'goal_reached'. The caller sends zero velocity for every non-None answer.
    """
    if pose_stamp is None or pose is None or now - pose_stamp > settings.pose_timeout:
        return "stale_input"
    if map_stamp is None:
        return "no_map"
    if map_degraded is not None or now - map_stamp > settings.grid_timeout:
        return "stale_map"
    if goal is None:
        return "no_goal"
    if goal_converged(pose, goal, settings) or (goal_held and goal_reached(pose, goal, settings)):
        return "goal_reached"
    return None
