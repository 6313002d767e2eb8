"""Planar poses and the pinhole camera of a frame.

Frames: world x, y on the floor, z up (m); base frame on the floor under the robot's
centre, x forward; camera frame OpenCV (x right, y down, z forward). Pixel (u, v) =
(column, row) sees the ray through ``((u - cx) / fx, (v - cy) / fy, 1)`` in the camera
frame: always the published intrinsics (the simulator's TinyRenderer has
``cy = H/2 - 1``, not ``(H - 1)/2``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from services.perception.errors import FrameError

F64 = npt.NDArray[np.float64]


def wrap_angle(a: float) -> float:
    """``a`` wrapped to [-pi, pi), rad."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class Pose2:
    """An SE(2) transform / planar pose: x, y (m), theta (rad, counter-clockwise).

    As a pose of the base it is ``T_world_base``; ``a @ b`` composes ``a ∘ b``.
    """

    x: float
    y: float
    theta: float

    @staticmethod
    def identity() -> Pose2:
        return Pose2(0.0, 0.0, 0.0)

    def __matmul__(self, other: Pose2) -> Pose2:
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Pose2(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            wrap_angle(self.theta + other.theta),
        )

    def inverse(self) -> Pose2:
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Pose2(-c * self.x - s * self.y, s * self.x - c * self.y, wrap_angle(-self.theta))

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.x, self.y, self.theta))

    def apply(self, xy: F64) -> F64:
        """Transform 2D points (N,2) by this pose, e.g. base frame -> world."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        R = np.array([[c, -s], [s, c]])
        out: F64 = xy @ R.T + np.array([self.x, self.y])
        return out

    def matrix(self) -> F64:
        """float64 (4,4) homogeneous transform (rotation about z)."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[0, 3], T[1, 3] = self.x, self.y
        return T


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics (px) and the camera's mount ``T_base_camera`` (float64 (4,4))."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    T_base_camera: F64

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise FrameError(f"camera.width/height: must be positive, got {self.width}x"
                             f"{self.height}")
        for name in ("fx", "fy", "cx", "cy"):
            if not math.isfinite(getattr(self, name)):
                raise FrameError(f"camera.{name}: must be finite, got {getattr(self, name)}")
        if self.fx <= 0.0 or self.fy <= 0.0:
            raise FrameError(f"camera.fx/fy: must be positive, got {self.fx}, {self.fy}")
        T = np.asarray(self.T_base_camera, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise FrameError(f"camera.T_base_camera: must be a finite (4,4), got {T.shape}")
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or not np.allclose(
            T[3], [0.0, 0.0, 0.0, 1.0]
        ):
            raise FrameError("camera.T_base_camera: not a rigid transform")
        object.__setattr__(self, "T_base_camera", T)

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of the images, px."""
        return (self.height, self.width)

    def key(self) -> tuple[int, int, float, float, float, float]:
        """The intrinsics as a hashable tuple (for caches of pixel rays)."""
        return (self.width, self.height, self.fx, self.fy, self.cx, self.cy)
