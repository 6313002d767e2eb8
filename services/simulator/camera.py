"""The robot's RGB-D camera: its pinhole model, its mount, and PyBullet rendering.

Camera frame OpenCV (x right, y down, z forward); the base frame sits on the floor under
the robot, x forward. Depth is metres along the optical axis (z).
"""

from __future__ import annotations

import importlib.util
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from services.foundation.arrays import Float32Array, FloatArray
from services.foundation.camera import PinholeCamera
from services.simulator.config import CameraSettings
from services.simulator.errors import SimulatorError

Renderer = Literal["tiny", "egl"]


@dataclass(frozen=True)
class Client:
    """A PyBullet DIRECT client and the renderer it renders with."""

    id: int
    renderer: Renderer
    egl_plugin: int
    """plugin id of the EGL renderer, -1 when not loaded"""


def open_client(renderer: Renderer) -> Client:
    """Open a DIRECT client; with ``renderer="egl"``, load the EGL plugin if it is there.

    The plugin must be loaded before any body exists; without it the client renders with
    TinyRenderer.

    Raises:
        SimulatorError: PyBullet could not open a client.
    """
    cid = pb.connect(pb.DIRECT)
    if cid < 0:
        raise SimulatorError("pybullet: could not open a DIRECT client")
    if renderer == "egl":
        spec = importlib.util.find_spec("eglRenderer")
        if spec is not None and spec.origin is not None:
            plugin = pb.loadPlugin(spec.origin, "_eglRendererPlugin", physicsClientId=cid)
            if plugin >= 0:
                return Client(cid, "egl", plugin)
    return Client(cid, "tiny", -1)


def close_client(client: Client) -> None:
    """Unload the EGL plugin (if any) and disconnect the client."""
    if client.egl_plugin >= 0:
        pb.unloadPlugin(client.egl_plugin, physicsClientId=client.id)
    pb.disconnect(physicsClientId=client.id)


def camera_rotation(pitch_deg: float) -> FloatArray:
    """``R_base_camera`` (3,3) of an OpenCV camera looking along base x, tilted down by pitch."""
    R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    p = math.radians(pitch_deg)
    Ry = np.array(
        [[math.cos(p), 0.0, math.sin(p)], [0.0, 1.0, 0.0], [-math.sin(p), 0.0, math.cos(p)]]
    )
    R: FloatArray = Ry @ R0
    return R


def pinhole_camera(cam: CameraSettings, renderer: Renderer) -> PinholeCamera:
    """The pinhole model (``u = fx X/Z + cx``, px) and mount of the rendered images."""
    fx = cam.width / (2.0 * math.tan(math.radians(cam.hfov_deg) / 2.0))
    if renderer == "tiny":
        # TinyRenderer samples pixel (u, v) on the ray through (u - W/2, v - H/2 + 1)
        # (measured on tilted planes; see tests/simulator), not at pixel centres
        cx, cy = cam.width / 2.0, cam.height / 2.0 - 1.0
    else:  # OpenGL samples at pixel centres
        cx, cy = (cam.width - 1) / 2.0, (cam.height - 1) / 2.0
    T = np.eye(4)
    T[:3, :3] = camera_rotation(cam.pitch_deg)
    T[:3, 3] = [cam.mount_x, 0.0, cam.mount_height]
    return PinholeCamera(cam.width, cam.height, fx, fx, cx, cy, T)


class DepthCamera:
    """Renders RGB, depth and segmentation from a camera pose with one client's renderer."""

    def __init__(self, client: Client, settings: CameraSettings) -> None:
        self._client = client
        self._settings = settings
        self.model = pinhole_camera(settings, client.renderer)
        """Pinhole intrinsics and ``T_base_camera`` of the rendered images."""
        self._projection = pb.computeProjectionMatrixFOV(
            fov=settings.vfov_deg,
            aspect=settings.width / settings.height,
            nearVal=settings.near,
            farVal=settings.far,
            physicsClientId=client.id,
        )

    def render(
        self, T_world_camera: FloatArray, noise_sigma: float, rng: np.random.Generator
    ) -> tuple[NDArray[np.uint8], Float32Array, NDArray[np.int32]]:
        """Render from camera pose ``T_world_camera`` (float64 (4,4), OpenCV camera frame).

        Args:
            T_world_camera: the camera's pose in the world.
            noise_sigma: standard deviation of the Gaussian depth noise, m (0 = none).
            rng: the depth-noise generator; one (H,W) draw every frame, noise or not.

        Returns:
            ``rgb`` uint8 (H,W,3); ``depth`` float32 (H,W), metres along z, noisy, >= 0,
            0 = no return; ``seg`` int32 (H,W), PyBullet body unique id, -1 = none.
        """
        cam = self._settings
        W, H = cam.width, cam.height
        eye = T_world_camera[:3, 3]
        target = eye + T_world_camera[:3, 2]
        up = -T_world_camera[:3, 1]
        view = pb.computeViewMatrix(
            eye.tolist(), target.tolist(), up.tolist(), physicsClientId=self._client.id
        )
        renderer = (
            pb.ER_BULLET_HARDWARE_OPENGL if self._client.renderer == "egl" else pb.ER_TINY_RENDERER
        )
        _, _, rgba, zbuf, seg = pb.getCameraImage(
            W,
            H,
            viewMatrix=view,
            projectionMatrix=self._projection,
            renderer=renderer,
            shadow=0,
            physicsClientId=self._client.id,
        )
        rgb = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(H, W, 4)[:, :, :3])
        b = np.asarray(zbuf, dtype=np.float32).reshape(H, W)
        seg_a = np.asarray(seg, dtype=np.int32).reshape(H, W)
        # OpenGL depth buffer b in [0, 1] -> distance along the optical axis:
        # z_ndc = 2b - 1, z = 2 n f / (f + n - z_ndc (f - n)) = n f / (f - (f - n) b)
        n, f = cam.near, cam.far
        depth = np.float32(n * f) / (np.float32(f) - np.float32(f - n) * b)
        noise = rng.standard_normal((H, W), dtype=np.float32)  # drawn every frame
        if noise_sigma > 0.0:
            depth += np.float32(noise_sigma) * noise
            np.maximum(depth, 0.0, out=depth)
        depth[(b >= 1.0) | (seg_a < 0)] = 0.0  # no return
        return rgb, depth, seg_a
