"""Route layers: the goal, the planner's global path and the controller's MPC plan.

World frame x, y on the floor (m); the lines are drawn at small heights above it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import viser

from schemas.messages import Goal, Path, Plan
from services.dashboard import geometry
from services.dashboard.layer import Clock, Segments, Stream
from services.dashboard.state import DashboardState

Z_PLAN = 0.05  # m
Z_GLOBAL = 0.035  # m
PLAN_COLOR = (0, 170, 60)
GLOBAL_PATH_COLOR = (140, 60, 200)
GOAL_COLOR = (150, 0, 200)


class PlanLayer:
    """The controller's MPC plan (green): the predicted positions over the horizon."""

    name = "controller/plan"

    def __init__(self, scene: viser.SceneApi) -> None:
        self.renders = 0
        self._plans = Stream("controller/plan", Plan)
        self._line = Segments(scene, "/plan", PLAN_COLOR, 0.03)

    def update(self, state: DashboardState, clock: Clock) -> None:
        """Redraw the newest plan."""
        plan = self._plans.fresh(state, clock.now)
        if plan is None:
            return
        self.renders += 1
        self._line.draw(geometry.polyline_segments(plan.states[:, :2], Z_PLAN))


class PathLayer:
    """The planner's global path (purple); hidden while the planner has none."""

    name = "planner/path"

    def __init__(self, scene: viser.SceneApi) -> None:
        self.renders = 0
        self._paths = Stream("planner/path", Path)
        self.line = Segments(scene, "/global_path", GLOBAL_PATH_COLOR, 0.025)

    def update(self, state: DashboardState, clock: Clock) -> None:
        """Redraw the newest path, or hide it when its status is not ok."""
        path = self._paths.fresh(state, clock.now)
        if path is None:
            return
        self.renders += 1
        way = path.waypoints if path.status == "ok" else np.zeros((0, 2))
        self.line.draw(geometry.polyline_segments(way, Z_GLOBAL))


class GoalLayer:
    """The goal on the bus: a disk of its tolerance and a label with its position."""

    name = "goal"

    def __init__(self, scene: viser.SceneApi) -> None:
        self.renders = 0
        self.scene = scene
        self._goals = Stream("goal", Goal)
        self.marker: Any | None = None
        self.label: Any | None = None

    def update(self, state: DashboardState, clock: Clock) -> None:
        """Move the marker to the newest goal."""
        goal = self._goals.fresh(state, clock.now)
        if goal is None:
            return
        self.renders += 1
        self.marker = self.scene.add_cylinder(
            "/goal",
            radius=goal.tolerance,
            height=0.02,
            color=GOAL_COLOR,
            opacity=0.6,
            position=(goal.x, goal.y, 0.01),
            wxyz=(math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0),
        )
        self.label = self.scene.add_label(
            "/goal_label", f"goal ({goal.x:.2f}, {goal.y:.2f})", position=(goal.x, goal.y, 0.3)
        )
