"""Pose layers: the robot (true pose) and the perception estimate, and their paths.

World frame x, y on the floor, z up (m); yaw counter-clockwise from +x (rad).
"""

from __future__ import annotations

import math

import numpy as np
import viser

from schemas.messages import Goal, GroundTruth, PoseEstimate
from services.dashboard import geometry
from services.dashboard.config import DashboardSettings
from services.dashboard.layer import Clock, Segments, Watch
from services.dashboard.state import DashboardState

Z_PATH = 0.02  # m
TRUTH_PATH_COLOR = (20, 20, 20)
ESTIMATE_PATH_COLOR = (40, 90, 230)
ODOMETRY_PATH_COLOR = (170, 170, 170)
ROBOT_COLOR = (60, 60, 70)


class RobotLayer:
    """The robot disk with its heading (true pose, else the best one known) and the estimate.

    Until a configured view is given, the first true pose also frames the floor and the
    initial camera (of new browser tabs) on the robot, the goal and the non-wall objects.
    """

    name = "robot"

    def __init__(
        self, server: viser.ViserServer, floor: viser.GridHandle, settings: DashboardSettings
    ) -> None:
        self.server = server
        self.floor = floor
        self.renders = 0
        self._watch = Watch("sim/truth", "perception/pose", "sim/frame")
        scene = server.scene
        self.robot = scene.add_frame("/robot", show_axes=False, visible=False)
        r = settings.robot_radius
        scene.add_cylinder(
            "/robot/body",
            radius=r,
            height=0.2,
            color=ROBOT_COLOR,
            position=(0.0, 0.0, 0.1),
            wxyz=(math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0),
        )
        scene.add_line_segments(
            "/robot/heading",
            np.array([[[0.0, 0.0, 0.22], [r + 0.25, 0.0, 0.22]]]),
            (255, 200, 0),
            thickness=0.05,
        )
        self.estimate = scene.add_frame("/estimate", show_axes=False, visible=False)
        ring = np.array([[math.cos(a), math.sin(a)] for a in np.linspace(0, 2 * math.pi, 33)]) * r
        seg = geometry.polyline_segments(ring, 0.03)
        scene.add_line_segments("/estimate/ring", seg, ESTIMATE_PATH_COLOR, thickness=0.02)
        scene.add_line_segments(
            "/estimate/heading",
            np.array([[[0.0, 0.0, 0.03], [r + 0.15, 0.0, 0.03]]]),
            ESTIMATE_PATH_COLOR,
            thickness=0.02,
        )
        if settings.camera_position is not None and settings.camera_look_at is not None:
            server.initial_camera.position = settings.camera_position
            server.initial_camera.look_at = settings.camera_look_at
            self._camera_framed = True  # the configured view is kept
        else:
            server.initial_camera.position = (-3.0, -7.0, 9.0)
            server.initial_camera.look_at = (3.0, 0.0, 0.0)
            self._camera_framed = False

    def update(self, state: DashboardState, clock: Clock) -> None:
        """Move the robot and the estimate when a pose stream changed."""
        if not self._watch.changed(state):
            return
        pose = state.robot_pose()
        if pose is not None:
            x, y, th, src = pose
            self.robot.position = (x, y, 0.0)
            self.robot.wxyz = geometry.yaw_quaternion(th)
            self.robot.visible = True
            if not self._camera_framed and src == "truth":
                self._frame_camera(state)
        est = state.get("perception/pose", PoseEstimate)
        if est is not None:
            self.estimate.position = (est.x, est.y, 0.0)
            self.estimate.wxyz = geometry.yaw_quaternion(est.theta)
            self.estimate.visible = True
        self._watch.mark(state)
        self.renders += 1

    def _frame_camera(self, state: DashboardState) -> None:
        """Centre the floor and the initial camera on the robot, the goal and the objects.

        Walls are left out (the room would make the rest small).
        """
        truth = state.get("sim/truth", GroundTruth)
        if truth is None:
            return
        pts = [(truth.robot.x, truth.robot.y)]
        for o in truth.objects:
            if o.class_name == "wall":
                continue
            r = 0.5 * math.hypot(o.size[0], o.size[1])
            pts += [(o.position[0] - r, o.position[1] - r), (o.position[0] + r, o.position[1] + r)]
        goal = state.get("goal", Goal)
        if goal is not None:
            pts.append((goal.x, goal.y))
        p = np.array(pts)
        lo, hi = p.min(axis=0), p.max(axis=0)
        c = 0.5 * (lo + hi)
        span = max(float((hi - lo).max()), 4.0)
        self.floor.position = (float(c[0]), float(c[1]), 0.0)
        self.server.initial_camera.look_at = (float(c[0]), float(c[1]), 0.0)
        self.server.initial_camera.position = (float(c[0]), float(c[1]) - 0.6 * span, 0.9 * span)
        self._camera_framed = True


class PathsLayer:
    """The paths travelled: truth (black), estimate (blue), odometry (grey)."""

    name = "paths"

    def __init__(self, scene: viser.SceneApi) -> None:
        self.renders = 0
        self._lines = {
            "truth": Segments(scene, "/paths/truth", TRUTH_PATH_COLOR, 0.025),
            "estimate": Segments(scene, "/paths/estimate", ESTIMATE_PATH_COLOR, 0.025),
            "odometry": Segments(scene, "/paths/odometry", ODOMETRY_PATH_COLOR, 0.025),
        }
        self._drawn: dict[str, int] = {}

    def update(self, state: DashboardState, clock: Clock) -> None:
        """Redraw each path whose buffer changed."""
        buffers = {
            "truth": state.truth_path,
            "estimate": state.estimate_path,
            "odometry": state.odometry_path,
        }
        drew = False
        for which, buf in buffers.items():
            if self._drawn.get(which) != buf.version:
                self._lines[which].draw(buf.segments(Z_PATH))
                self._drawn[which] = buf.version
                drew = True
        self.renders += drew
