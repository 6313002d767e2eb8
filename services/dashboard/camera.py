"""Camera layers: the camera's frustum in the scene, and its RGB and depth images.

The frustum is the pose perception used (``Observations``), else the simulator frame's
mount on the robot pose; camera frame OpenCV (x right, y down, z forward).
"""

from __future__ import annotations

from typing import Any

import viser

from schemas.messages import CameraInfo, Frame, Observations
from services.dashboard import colors, geometry
from services.dashboard.layer import Canvas, Clock, Stream, StreamLayer, Text, Watch
from services.dashboard.state import DashboardState
from services.foundation.arrays import FloatArray
from services.foundation.se2 import planar_matrix


class FrustumLayer:
    """The camera frustum at the camera's world pose."""

    name = "frustum"

    def __init__(self, scene: viser.SceneApi) -> None:
        self.renders = 0
        self.scene = scene
        self._watch = Watch("perception/observations", "sim/frame", "sim/truth")
        self.frustum: viser.CameraFrustumHandle | None = None

    def update(self, state: DashboardState, clock: Clock) -> None:
        """Move the frustum when the observations, the frame or the truth changed."""
        if not self._watch.changed(state):
            return
        self._watch.mark(state)
        obs = state.get("perception/observations", Observations)
        T: FloatArray | None = None
        cam: CameraInfo | None = None
        if obs is not None:
            T, cam = obs.camera.T_world_camera, obs.camera
        else:
            frame = state.get("sim/frame", Frame)
            pose = state.robot_pose()
            if frame is not None and pose is not None:
                T = planar_matrix(pose[0], pose[1], pose[2]) @ frame.camera.T_base_camera
                cam = frame.camera
        if T is None or cam is None:
            return
        fov = geometry.vertical_fov(cam.height, cam.fy)
        aspect = cam.width / cam.height
        wxyz = geometry.matrix_to_quaternion(T[:3, :3])
        position = (float(T[0, 3]), float(T[1, 3]), float(T[2, 3]))
        if self.frustum is None:
            self.frustum = self.scene.add_camera_frustum(
                "/camera",
                fov=fov,
                aspect=aspect,
                scale=0.35,
                color=(90, 90, 220),
                wxyz=wxyz,
                position=position,
            )
        else:
            # moved in place: re-adding the node would resend the whole frustum each frame
            if (self.frustum.fov, self.frustum.aspect) != (fov, aspect):
                self.frustum.fov = fov
                self.frustum.aspect = aspect
            self.frustum.wxyz = wxyz
            self.frustum.position = position
        self.renders += 1


class ImageLayer(StreamLayer[Frame]):
    """The newest frame's RGB and colourised depth images and their caption."""

    name = "image"

    def __init__(self, canvas: Canvas, caption: Text, rgb: Any, depth: Any) -> None:
        super().__init__(canvas, Stream("sim/frame", Frame, canvas.settings.image_rate))
        self.caption = caption
        self.rgb = rgb
        self.depth = depth

    def draw(self, frame: Frame) -> None:
        """Show the newest frame (at most ``image_rate`` Hz)."""
        self.rgb.image = frame.rgb
        self.depth.image = colors.colorize_depth(frame.depth, self.settings.depth_max)
        self.rgb.visible = True
        self.depth.visible = True
        self.caption.content = (
            f"**Camera** frame {frame.frame_seq}, t = {frame.stamp:.1f} s, "
            f"{frame.camera.width}x{frame.camera.height}, {len(frame.instances)} instances"
        )
