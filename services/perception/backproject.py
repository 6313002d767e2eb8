"""Depth image to 3D points, and voxel averaging (pure numpy).

A pixel (u, v) with depth z (metres along the optical axis) is the camera-frame point
``(z (u - cx) / fx, z (v - cy) / fy, z)`` (OpenCV frame, see ``geometry``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from services.foundation.arrays import BoolArray, Float32Array, FloatArray, Int32Array, IntArray
from services.foundation.camera import PinholeCamera
from services.perception.errors import PerceptionError
from services.perception.grouping import count_floored, dense_limit

_KEY_BITS = 16  # bits per voxel coordinate in a packed key
_KEY_HALF = 1 << (_KEY_BITS - 1)
MAX_LABEL = (1 << (63 - 3 * _KEY_BITS)) - 1
"""Largest label :func:`voxel_average` can pack with the voxel coordinates."""


def pixel_rays(camera: PinholeCamera) -> tuple[Float32Array, Float32Array]:
    """``((u - cx) / fx, (v - cy) / fy)`` of every pixel: two float32 (H,W) arrays."""
    u = (np.arange(camera.width, dtype=np.float64) - camera.cx) / camera.fx
    v = (np.arange(camera.height, dtype=np.float64) - camera.cy) / camera.fy
    ru = np.broadcast_to(u.astype(np.float32), camera.shape)
    rv = np.broadcast_to(v.astype(np.float32)[:, None], camera.shape)
    return np.ascontiguousarray(ru), np.ascontiguousarray(rv)


def valid_depth(depth: Float32Array, max_depth: float) -> BoolArray:
    """Pixels with a usable return: finite, > 0 and <= ``max_depth`` (m); bool (H,W)."""
    with np.errstate(invalid="ignore"):
        ok: BoolArray = np.isfinite(depth) & (depth > 0.0) & (depth <= max_depth)
    return ok


def backproject(
    depth: Float32Array,
    camera: PinholeCamera,
    rays: tuple[Float32Array, Float32Array] | None = None,
) -> Float32Array:
    """Camera-frame points of every pixel, float32 (H,W,3), metres.

    Pixels without a return come out on the camera centre (depth 0) or NaN (NaN
    depth); mask them with :func:`valid_depth`. ``rays`` may pass a cached
    :func:`pixel_rays` of the same camera.

    Raises:
        PerceptionError: ``depth`` is not (height, width) of ``camera``.
    """
    if depth.shape != camera.shape:
        raise PerceptionError(f"depth: shape {depth.shape}, camera says {camera.shape}")
    ru, rv = pixel_rays(camera) if rays is None else rays
    z = depth.astype(np.float32, copy=False)
    out = np.empty((*camera.shape, 3), dtype=np.float32)
    np.multiply(z, ru, out=out[..., 0])
    np.multiply(z, rv, out=out[..., 1])
    out[..., 2] = z
    return out


def transform(T: FloatArray, points: Float32Array) -> Float32Array:
    """Apply a float64 (4,4) rigid transform to float32 points (..., 3)."""
    R = T[:3, :3].astype(np.float32)
    t = T[:3, 3].astype(np.float32)
    out: Float32Array = points @ R.T
    for axis in range(3):  # per coordinate: numpy broadcasts a (3,) row slowly
        out[..., axis] += t[axis]
    return out


def ray_points(depth: Float32Array, rays: Float32Array, offset: Float32Array) -> Float32Array:
    """Every pixel's point ``depth * ray + offset``: float32 (H,W,3), metres.

    Args:
        depth: float32 (H,W), m.
        rays: float32 (3,H,W), one plane per coordinate (e.g. :func:`pixel_rays` turned
            into another frame).
        offset: float32 (3,), m.

    The result is a view on three contiguous (H,W) planes (strides (W, 1, H*W) items),
    which :func:`take` and per-coordinate work read fast.
    """
    planes = depth * rays
    planes += offset[:, None, None]
    out: Float32Array = np.moveaxis(planes, 0, -1)
    return out


def take(
    points: npt.NDArray[np.floating],
    mask: BoolArray,
    axes: int = 3,
    dtype: npt.DTypeLike | None = None,
) -> npt.NDArray[Any]:
    """``points[mask][:, :axes]`` as a C-contiguous (N, axes) array.

    ``points[mask][:, :axes]`` as a C-contiguous (N, axes) array of ``dtype`` (by
    default that of ``points``).

    ``points`` is (H,W,3) (any strides), ``mask`` bool (H,W). Selected one coordinate at
    a time: numpy indexes a plane by a mask several times faster than whole rows, most
    of all when the planes are contiguous (points from :func:`ray_points`).
    """
    n = int(np.count_nonzero(mask))
    out = np.empty((n, axes), dtype=points.dtype if dtype is None else dtype)
    for axis in range(axes):
        out[:, axis] = points[..., axis][mask]
    return out


def voxel_average(
    points: npt.NDArray[np.floating], labels: Int32Array, voxel_size: float
) -> tuple[Float32Array, Int32Array, IntArray]:
    """Average the points of each (label, voxel) pair.

    Args:
        points: float32 (or float64) (N,3), metres, any frame; the voxels are found in
            its type.
        labels: int32 (N,), in [0, MAX_LABEL]; points of different labels never merge.
        voxel_size: edge of the cubic voxels, m.

    Returns:
        ``(centroids float32 (M,3), labels int32 (M,), counts int64 (M,))`` sorted by
        label (then voxel).
    """
    if voxel_size <= 0.0:
        raise PerceptionError(f"voxel_size: must be positive, got {voxel_size}")
    if len(points) == 0:
        return (np.zeros((0, 3), np.float32), np.zeros(0, np.int32), np.zeros(0, np.int64))
    if labels.min() < 0 or labels.max() > MAX_LABEL:
        raise PerceptionError(f"labels: must be in [0, {MAX_LABEL}]")
    # rows (label, i, j, k) in the type of points / voxel_size (float32 for float32
    # points), which holds the labels exactly (MAX_LABEL < 2**24)
    q = np.empty((4, len(points)), np.result_type(points.dtype, np.float32))
    q[0] = labels
    np.divide(points.T, np.float32(voxel_size), out=q[1:])
    np.floor(q[1:], out=q[1:])
    counted = count_floored(q, dense_limit(len(points)), -_KEY_HALF, _KEY_HALF - 1)
    if counted is not None:  # nothing to clip
        lo, dims, occupied, inverse, counts = counted
        out_labels = (occupied // (math.prod(dims) // dims[0]) + lo[0]).astype(np.int32)
    else:  # values to clip into the key range, or a box too large to count: sort
        ijk = q[1:].astype(np.int64)
        np.clip(ijk, -_KEY_HALF, _KEY_HALF - 1, out=ijk)
        key = labels.astype(np.int64)
        for axis in range(3):
            key = (key << _KEY_BITS) | (ijk[axis] + _KEY_HALF)
        uniq, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
        out_labels = (uniq >> (3 * _KEY_BITS)).astype(np.int32)
    out = np.empty((len(counts), 3), dtype=np.float32)
    for axis in range(3):
        out[:, axis] = np.bincount(inverse, weights=points[:, axis], minlength=len(counts)) / counts
    return out, out_labels, counts.astype(np.int64)
