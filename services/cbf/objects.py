"""One mapped object as the CBF takes it, the checks a library must pass, the grid extent.

World frame, SI units. The grid lives on the global lattice ``x = k * resolution`` (so
grids of successive libraries line up); its extent is the xy extents of all voxel grids
plus ``settings.margin`` on every side, snapped outward to the lattice. An empty library
gives a single cell at (0, 0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.cbf.config import CbfSettings
from services.cbf.errors import CbfError
from services.foundation.arrays import Float32Array, FloatArray

SNAP = 1e-6
"""Fractional-index tolerance: a sample this close to a lattice node sits on it."""


@dataclass(frozen=True, eq=False)
class CbfObject:
    """One mapped object as the CBF needs it (world frame, SI units)."""

    id: int
    """Object id, stable while the object lives; unique within a library."""
    stationarity: int
    """Stationarity class s: 1 likely-static, 0 likely-dynamic."""
    consistency: float
    """Consistency estimate E[v] in [0, 1]."""
    origin: FloatArray
    """(3,) world-frame centre of voxel [0, 0, 0], m."""
    voxel_size: float
    """Voxel edge length, m."""
    distance: Float32Array
    """(nx, ny, nz) signed distance indexed [ix, iy, iz], m, positive outside."""
    weight: Float32Array
    """(nx, ny, nz) integration weight, 0 = unobserved."""


def object_slope_bias(obj: CbfObject, settings: CbfSettings) -> tuple[float, float]:
    """Slope and bias of one object's term ``slope * dist - bias`` (docs/math.md section 2)."""
    if settings.mode == "geometric":
        return 1.0, settings.bias
    s = float(obj.stationarity)
    return (
        settings.lambda_c * float(obj.consistency),
        (settings.lambda_s * (1.0 - s) + s) * settings.bias,
    )


def _xy_extent(obj: CbfObject) -> tuple[float, float, float, float]:
    nx, ny = obj.distance.shape[0], obj.distance.shape[1]
    x0, y0 = (float(c) for c in np.asarray(obj.origin).tolist()[:2])
    v = float(obj.voxel_size)
    return x0, x0 + (nx - 1) * v, y0, y0 + (ny - 1) * v


def grid_geometry(
    objects: Sequence[CbfObject], settings: CbfSettings
) -> tuple[FloatArray, int, int]:
    """Grid ``(origin (2,), nx, ny)`` covering every voxel grid plus the margin.

    The origin is a multiple of the resolution. Assumes a validated library.
    """
    res = settings.resolution
    if not objects:
        return np.zeros(2), 1, 1
    ext = [_xy_extent(o) for o in objects]
    lo_x = min(e[0] for e in ext) - settings.margin
    lo_y = min(e[2] for e in ext) - settings.margin
    hi_x = max(e[1] for e in ext) + settings.margin
    hi_y = max(e[3] for e in ext) + settings.margin
    kx_lo, ky_lo = math.floor(lo_x / res + SNAP), math.floor(lo_y / res + SNAP)
    kx_hi, ky_hi = math.ceil(hi_x / res - SNAP), math.ceil(hi_y / res - SNAP)
    return np.array([kx_lo * res, ky_lo * res]), kx_hi - kx_lo + 1, ky_hi - ky_lo + 1


def validate_library(
    objects: Sequence[CbfObject], settings: CbfSettings
) -> tuple[FloatArray, int, int]:
    """Reject a library the CBF cannot use; raise :class:`CbfError` naming object and field.

    Returns the library's :func:`grid_geometry`.

    Checks: unique ids; stationarity in {0, 1}; consistency finite in [0, 1]; origin a
    finite (3,) vector; voxel size finite in (0, max_voxel_size]; distance and weight
    3-D arrays of the same shape with at least one voxel and at most
    max_object_voxels; no NaN/inf distance; weights finite and >= 0; the resulting
    2D grid at most max_cells cells.
    """
    seen: dict[int, int] = {}
    for k, obj in enumerate(objects):
        if obj.id in seen:
            raise CbfError(f"objects[{k}] (id {obj.id}): id duplicates objects[{seen[obj.id]}].id")
        seen[obj.id] = k
        validate_object(k, obj, settings)
    return check_extent(objects, settings)


def validate_object(
    k: int, obj: CbfObject, settings: CbfSettings, known: CbfObject | None = None
) -> None:
    """The checks of :func:`validate_library` on one object (``k`` its index).

    ``known``: an object that passed them with the same settings; the values of a
    distance or weight array that is the very array of ``known`` are not checked again.
    """
    where = f"objects[{k}] (id {obj.id})"
    if obj.stationarity not in (0, 1):
        raise CbfError(f"{where}: stationarity must be 0 or 1, got {obj.stationarity!r}")
    c = float(obj.consistency)
    if not (math.isfinite(c) and 0.0 <= c <= 1.0):
        raise CbfError(f"{where}: consistency must be in [0, 1], got {obj.consistency!r}")
    origin = np.asarray(obj.origin)
    if origin.shape != (3,) or not np.all(np.isfinite(origin)):
        raise CbfError(f"{where}: origin must be a finite (3,) vector, got {origin!r}")
    v = float(obj.voxel_size)
    if not (math.isfinite(v) and 0.0 < v <= settings.max_voxel_size):
        raise CbfError(
            f"{where}: voxel_size must be in (0, {settings.max_voxel_size}] m, "
            f"got {obj.voxel_size!r}"
        )
    d, w = np.asarray(obj.distance), np.asarray(obj.weight)
    if d.ndim != 3:
        raise CbfError(f"{where}: distance must be 3-D (nx, ny, nz), got shape {d.shape}")
    if w.shape != d.shape:
        raise CbfError(f"{where}: weight shape {w.shape} does not match distance shape {d.shape}")
    if d.size == 0:
        raise CbfError(f"{where}: distance is empty, shape {d.shape}")
    if d.size > settings.max_object_voxels:
        raise CbfError(
            f"{where}: distance has {d.size} voxels, more than max_object_voxels="
            f"{settings.max_object_voxels}"
        )
    if not (np.issubdtype(d.dtype, np.floating) and np.issubdtype(w.dtype, np.floating)):
        raise CbfError(
            f"{where}: distance and weight must be floating point, got {d.dtype} and {w.dtype}"
        )
    # min and max propagate NaN: both finite means every value is (two passes, no copies)
    if (known is None or obj.distance is not known.distance) and not (
        math.isfinite(float(d.min())) and math.isfinite(float(d.max()))
    ):
        raise CbfError(f"{where}: distance contains NaN or inf")
    if known is None or obj.weight is not known.weight:
        w_min = float(w.min())
        if not (w_min >= 0.0 and math.isfinite(float(w.max()))):
            raise CbfError(f"{where}: weight must be finite and >= 0")


def check_extent(
    objects: Sequence[CbfObject], settings: CbfSettings
) -> tuple[FloatArray, int, int]:
    """The library's :func:`grid_geometry`; :class:`CbfError` if it exceeds ``max_cells``."""
    origin, nx, ny = grid_geometry(objects, settings)
    if nx * ny > settings.max_cells:
        raise CbfError(
            f"grid extent: library spans {nx} x {ny} = {nx * ny} cells, more than "
            f"max_cells={settings.max_cells}"
        )
    return origin, nx, ny
