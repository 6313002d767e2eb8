"""Core inputs of the mapper: one perceived frame, validated once on construction.

Frames: world z up; camera x right, y down, z forward (OpenCV pinhole). Pixel (col, row)
has its centre at integer coordinates, so a camera point (x, y, z) falls on pixel
``(rint(fx x / z + cx), rint(fy y / z + cy))``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.foundation.arrays import BoolArray, Float32Array, FloatArray, Int32Array, IntArray
from services.foundation.camera import PinholeCamera

from .errors import ObservationError


@dataclass(frozen=True)
class Projection:
    """World points projected into an image.

    col, row: int64 (N,) pixel indices (valid only where ``inside``); z: float64 (N,)
    depth along the optical axis, metres; inside: bool (N,) in front of the camera and
    within the image.
    """

    col: IntArray
    row: IntArray
    z: FloatArray
    inside: BoolArray


def project(
    points_world: FloatArray, camera: PinholeCamera, T_world_camera: FloatArray
) -> Projection:
    """Project world points (N,3) into the image of a camera at T_world_camera (4,4)."""
    R = T_world_camera[:3, :3]
    t = T_world_camera[:3, 3]
    p_c = (np.asarray(points_world, dtype=np.float64) - t) @ R  # = R^T (p - t), (N,3)
    z = p_c[:, 2]
    front = z > 1e-6
    z_safe = np.where(front, z, 1.0)
    col = np.rint(camera.fx * p_c[:, 0] / z_safe + camera.cx)
    row = np.rint(camera.fy * p_c[:, 1] / z_safe + camera.cy)
    inside = front & (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height)
    col_i = np.where(inside, col, 0).astype(np.int64)
    row_i = np.where(inside, row, 0).astype(np.int64)
    return Projection(col=col_i, row=row_i, z=z, inside=inside)


@dataclass(frozen=True)
class Segment:
    """One perceived object instance of a frame.

    instance_id: id of its pixels in ``FrameObservation.instance`` (this frame only);
    class_name: semantic class; stationarity: 1 likely-static, 0 likely-dynamic;
    points: float32 (N,3) world-frame surface points, metres; centroid: float64 (3,)
    world frame, metres.
    """

    instance_id: int
    class_name: str
    stationarity: int
    points: Float32Array
    centroid: FloatArray

    def __post_init__(self) -> None:
        if self.stationarity not in (0, 1):
            raise ObservationError(
                f"segments[{self.instance_id}].stationarity must be 0 or 1, got {self.stationarity}"
            )
        if not self.class_name:
            raise ObservationError(f"segments[{self.instance_id}].class_name is empty")
        points = np.asarray(self.points, dtype=np.float32)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ObservationError(
                f"segments[{self.instance_id}].points must have shape (N,3), got {points.shape}"
            )
        if not np.all(np.isfinite(points)):
            raise ObservationError(f"segments[{self.instance_id}].points has non-finite values")
        centroid = np.asarray(self.centroid, dtype=np.float64).reshape(-1)
        if centroid.shape != (3,) or not np.all(np.isfinite(centroid)):
            raise ObservationError(
                f"segments[{self.instance_id}].centroid must be 3 finite numbers, "
                f"got {self.centroid!r}"
            )
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "centroid", centroid)


@dataclass(frozen=True)
class FrameObservation:
    """One perceived frame (from Observations/1).

    camera: intrinsics and mount (the mount is not used: ``T_world_camera`` is the pose);
    T_world_camera: float64 (4,4) camera pose in the world; depth:
    float32 (H,W) metres, 0 = no return; instance: int32 (H,W), -1 = no object;
    segments: the instances of this frame.
    """

    camera: PinholeCamera
    T_world_camera: FloatArray
    depth: Float32Array
    instance: Int32Array
    segments: tuple[Segment, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        T = np.asarray(self.T_world_camera, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ObservationError(
                f"T_world_camera must be a finite (4,4) matrix, got shape {T.shape}"
            )
        if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
            raise ObservationError(f"T_world_camera last row must be [0,0,0,1], got {T[3]}")
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
            raise ObservationError("T_world_camera rotation is not orthonormal")
        shape = (self.camera.height, self.camera.width)
        depth = np.asarray(self.depth)
        if depth.shape != shape:
            raise ObservationError(f"depth must have shape {shape}, got {depth.shape}")
        depth = depth.astype(np.float32, copy=False)
        if not np.all(np.isfinite(depth)) or np.any(depth < 0):
            raise ObservationError("depth must be finite and >= 0 (0 = no return)")
        instance = np.asarray(self.instance)
        if instance.shape != shape:
            raise ObservationError(f"instance must have shape {shape}, got {instance.shape}")
        if not np.issubdtype(instance.dtype, np.integer):
            raise ObservationError(f"instance must be an integer array, got {instance.dtype}")
        ids = [seg.instance_id for seg in self.segments]
        if len(set(ids)) != len(ids):
            raise ObservationError(f"segments have duplicate instance_id values: {ids}")
        object.__setattr__(self, "T_world_camera", T)
        object.__setattr__(self, "depth", depth)
        object.__setattr__(self, "instance", instance.astype(np.int32, copy=False))
        object.__setattr__(self, "segments", tuple(self.segments))

    @property
    def camera_position(self) -> FloatArray:
        """Camera centre in the world, metres, (3,)."""
        return self.T_world_camera[:3, 3].copy()
