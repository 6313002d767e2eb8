"""The pinhole camera of a frame: intrinsics (px) and its rigid mount on the base.

Camera frame OpenCV (x right, y down, z forward). Pixel (u, v) = (column, row) sees the
ray through ``((u - cx) / fx, (v - cy) / fy, 1)`` in the camera frame: always the
published intrinsics (the simulator's TinyRenderer has ``cy = H/2 - 1``, not
``(H - 1)/2``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from schemas.messages import CameraInfo
from services.foundation.arrays import FloatArray
from services.foundation.errors import CameraError


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole intrinsics (px) and the camera's mount ``T_base_camera`` (float64 (4,4))."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    T_base_camera: FloatArray

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise CameraError(
                f"camera.width/height: must be positive, got {self.width}x{self.height}"
            )
        for name in ("fx", "fy", "cx", "cy"):
            if not math.isfinite(getattr(self, name)):
                raise CameraError(f"camera.{name}: must be finite, got {getattr(self, name)}")
        if self.fx <= 0.0 or self.fy <= 0.0:
            raise CameraError(f"camera.fx/fy: must be positive, got {self.fx}, {self.fy}")
        T = np.asarray(self.T_base_camera, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise CameraError(f"camera.T_base_camera: must be a finite (4,4), got {T.shape}")
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or not np.allclose(
            T[3], [0.0, 0.0, 0.0, 1.0]
        ):
            raise CameraError("camera.T_base_camera: not a rigid transform")
        object.__setattr__(self, "T_base_camera", T)

    @classmethod
    def of(cls, info: CameraInfo) -> PinholeCamera:
        """The camera of a wire CameraInfo (or ObservationCamera), checked as any other.

        Raises :class:`CameraError` for a mount that is not a rigid transform (what the
        message's own validation does not check).
        """
        return cls(info.width, info.height, info.fx, info.fy, info.cx, info.cy, info.T_base_camera)

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of the images, px."""
        return (self.height, self.width)

    def key(self) -> tuple[int, int, float, float, float, float]:
        """The intrinsics as a hashable tuple (for caches of pixel rays)."""
        return (self.width, self.height, self.fx, self.fy, self.cx, self.cy)
