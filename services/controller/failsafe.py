"""Fail-safe gate in front of the MPC: decides when the robot must stand still, and why."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from services.controller.config import ControllerSettings
from services.controller.errors import ControllerError

StopReason = Literal["stale_input", "no_map", "no_goal", "goal_reached"]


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


def goal_reached(pose: ArrayLike, goal: GoalSpec, settings: ControllerSettings) -> bool:
    """True when pose [x, y, theta] is within the goal's position tolerance and, if the goal has
    a heading, within `settings.goal_heading_tolerance` of it."""
    p = np.asarray(pose, dtype=np.float64)
    tolerance = settings.goal_tolerance if goal.tolerance is None else goal.tolerance
    if math.hypot(p[0] - goal.x, p[1] - goal.y) > tolerance:
        return False
    if goal.theta is None:
        return True
    error = math.remainder(float(p[2]) - goal.theta, math.tau)
    return abs(error) <= settings.goal_heading_tolerance


def decide(
    now: float,
    pose_stamp: float | None,
    grid_stamp: float | None,
    goal: GoalSpec | None,
    pose: ArrayLike | None,
    settings: ControllerSettings,
) -> StopReason | None:
    """Why the robot must stand still now, or None to go and solve the MPC.

    `now` and the stamps are seconds on one clock (the receive time of the newest pose and
    grid); None means never received. Checks, in order: no pose or a pose older than
    `pose_timeout` -> 'stale_input'; no grid -> 'no_map'; a grid older than `grid_timeout` ->
    'stale_input'; no goal -> 'no_goal'; within tolerance -> 'goal_reached'. The caller sends
    zero velocity for every non-None answer.
    """
    if pose_stamp is None or pose is None or now - pose_stamp > settings.pose_timeout:
        return "stale_input"
    if grid_stamp is None:
        return "no_map"
    if now - grid_stamp > settings.grid_timeout:
        return "stale_input"
    if goal is None:
        return "no_goal"
    if goal_reached(pose, goal, settings):
        return "goal_reached"
    return None
