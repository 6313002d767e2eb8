"""Route layers: the goal, the planner's global path and the controller's MPC plan.

World frame x, y on the floor (m); the lines are drawn at small heights above it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from schemas.messages import Goal, Message, Path, Plan
from services.dashboard import geometry
from services.dashboard.layer import Canvas, Segments, Stream, StreamLayer
from services.foundation.arrays import FloatArray


@dataclass(frozen=True)
class LineStyle:
    """How a route line is drawn: its scene node, colour (RGB), thickness and height (m)."""

    node: str
    color: tuple[int, int, int]
    thickness: float
    z: float


PLAN_LINE = LineStyle("/plan", (0, 170, 60), 0.03, 0.05)
"""The controller's MPC plan: green, above the global path."""
GLOBAL_PATH_LINE = LineStyle("/global_path", (140, 60, 200), 0.025, 0.035)
"""The planner's global path: purple."""
GOAL_COLOR = (150, 0, 200)

M = TypeVar("M", bound=Message)


class LineLayer(StreamLayer[M]):
    """One stream's newest message as a line above the floor, named after its stream.

    ``points`` gives the message's vertices, world frame x, y (m), (N, 2); fewer than two
    remove the line.
    """

    def __init__(
        self,
        canvas: Canvas,
        stream: Stream[M],
        style: LineStyle,
        points: Callable[[M], FloatArray],
    ) -> None:
        super().__init__(canvas, stream)
        self.name = stream.suffix
        self.line = Segments(canvas.scene, style.node, style.color, style.thickness)
        self._z = style.z
        self._points = points

    def draw(self, msg: M) -> None:
        """Redraw the line of the newest message."""
        self.line.draw(geometry.polyline_segments(self._points(msg), self._z))


def plan_layer(canvas: Canvas) -> LineLayer[Plan]:
    """The controller's MPC plan (green): the predicted positions over the horizon."""
    return LineLayer(canvas, Stream("controller/plan", Plan), PLAN_LINE, _plan_positions)


def path_layer(canvas: Canvas) -> LineLayer[Path]:
    """The planner's global path (purple); hidden while the planner has none."""
    return LineLayer(canvas, Stream("planner/path", Path), GLOBAL_PATH_LINE, _path_waypoints)


def _plan_positions(plan: Plan) -> FloatArray:
    """The plan's predicted positions x, y (m), (T+1, 2)."""
    return plan.states[:, :2]


def _path_waypoints(path: Path) -> FloatArray:
    """The path's waypoints (m), (N, 2); none unless its status is ok."""
    return path.waypoints if path.status == "ok" else np.zeros((0, 2))


class GoalLayer(StreamLayer[Goal]):
    """The goal on the bus: a disk of its tolerance and a label with its position."""

    name = "goal"

    def __init__(self, canvas: Canvas) -> None:
        super().__init__(canvas, Stream("goal", Goal))
        self.marker: Any | None = None
        self.label: Any | None = None

    def draw(self, goal: Goal) -> None:
        """Move the marker to the newest goal."""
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
