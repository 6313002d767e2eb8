"""What the MPC drives toward, and whether it gets there: the path-following state.

The reference is the planner's path (`services.controller.path`) when one is usable for
the pose (status ``ok``, planned to the current goal, fresh: in lockstep of the pose's
frame or later, in realtime younger than ``path_timeout``), else the goal itself.

Progress (:class:`~services.controller.path.ProgressMonitor`, simulation time): the
distance still to go (along the path, or straight to the goal) must drop by
``stuck_progress`` every ``stuck_time`` s. The count restarts with a switch between path
and goal, and with a new path that was not just an ``age`` replan; the node restarts it
too with a new goal and on every stop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from schemas.messages import CommandStatus, PoseEstimate
from services.controller.config import ControllerSettings
from services.controller.failsafe import GoalSpec
from services.controller.inputs import ReceivedPath
from services.controller.path import PathTracker, ProgressMonitor
from services.foundation.arrays import FloatArray

GOAL_MATCH = 1e-3
"""m: a path was planned to the current goal if its goal is this close to it."""


@dataclass(frozen=True, eq=False)
class Reference:
    """The MPC's reference for one step and the distance still to go."""

    kind: Literal["path", "goal"]
    """Along the planner's path, or straight to the goal."""
    points: FloatArray | None
    """(T+1, 2) stage references along the path, world frame, m; None for the goal."""
    to_go: float
    """Distance still to go, m: along the path, or straight to the goal."""


class PathFollowing:
    """The newest path, the robot's place along the followed one, and its progress."""

    def __init__(self, settings: ControllerSettings) -> None:
        self.path: ReceivedPath | None = None
        """The newest valid path received."""
        self.planner_down = False
        """Lockstep: a frame's path did not come in time; no wait until a path arrives."""
        self.progress = ProgressMonitor(settings.stuck_time, settings.stuck_progress)
        self._tracker: PathTracker | None = None
        self._mode: tuple[str, float] | None = None
        """("goal", 0) or ("path", planned_stamp) of the last reference."""

    def configure(self, settings: ControllerSettings) -> None:
        """New settings: the progress count starts again under the new thresholds."""
        self.progress = ProgressMonitor(settings.stuck_time, settings.stuck_progress)

    def receive(self, path: ReceivedPath) -> None:
        """A new path arrived: the planner is up."""
        self.path = path
        self.planner_down = False

    def usable(
        self, pose: PoseEstimate, goal: GoalSpec, s: ControllerSettings, now: float
    ) -> ReceivedPath | None:
        """The path to follow for ``pose`` (``now``: wall time, s), or None (the goal)."""
        p = self.path
        if not s.follow_path or p is None or p.geometry is None:
            return None
        if p.msg.goal is None or math.hypot(p.msg.goal[0] - goal.x, p.msg.goal[1] - goal.y) > (
            GOAL_MATCH
        ):
            return None
        if s.clock == "lockstep":
            return p if p.msg.frame_seq >= pose.frame_seq else None
        fresh = now - p.received <= s.path_timeout and pose.stamp - p.msg.stamp <= s.path_timeout
        return p if fresh else None

    def reference(
        self,
        pose: PoseEstimate,
        x: FloatArray,
        goal: GoalSpec,
        s: ControllerSettings,
        now: float,
    ) -> Reference:
        """The reference for the robot at ``x`` (3,) [x, y, theta] (world frame, m, rad)."""
        p = self.usable(pose, goal, s, now)
        if p is None or p.geometry is None:
            mode: tuple[str, float] = ("goal", 0.0)
            if mode != self._mode:
                self.progress.reset()
            self._mode, self._tracker = mode, None
            return Reference("goal", None, math.hypot(x[0] - goal.x, x[1] - goal.y))
        mode = ("path", p.msg.planned_stamp)
        if mode != self._mode or self._tracker is None:
            if self._mode is None or self._mode[0] != "path" or p.msg.reason != "age":
                self.progress.reset()
            self._tracker = PathTracker(p.geometry)
        self._mode = mode
        step = s.path_speed * s.dt
        s0 = self._tracker.update(x[:2], step * s.horizon)
        points = self._tracker.reference(s0, step, s.horizon)
        return Reference("path", points, self._tracker.remaining(s0))

    def status(self, status: CommandStatus, t: float, to_go: float) -> CommandStatus:
        """``status``, or ``stuck`` for a solved command that makes no progress.

        to_go: distance still to go, m; t: simulation time, s.
        """
        stuck = self.progress.update(t, to_go)
        return "stuck" if stuck and status in ("ok", "slack") else status


def pose_state(pose: PoseEstimate) -> FloatArray:
    """(3,) [x, y, theta] of a pose (world frame, m, rad)."""
    return np.array([pose.x, pose.y, pose.theta])
