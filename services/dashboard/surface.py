"""TSDF surface extraction for drawing mapped objects as points (pure numpy)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from services.dashboard.errors import DashboardError


def tsdf_surface_points(
    origin: tuple[float, float, float] | list[float],
    voxel_size: float,
    distance: NDArray[np.floating],
    weight: NDArray[np.floating],
    band: float | None = None,
) -> NDArray[np.float32]:
    """World-frame centres (N, 3) float32, m, of the observed voxels near the surface.

    A voxel ``[ix, iy, iz]`` is kept when ``weight > 0`` and ``|distance| < band``
    (default ``band = voxel_size``, i.e. the voxels the zero crossing passes through);
    its centre is ``origin + (ix, iy, iz) * voxel_size`` (Tsdf/1: ``origin`` is the
    centre of voxel [0,0,0], the grid is axis-aligned in the world frame).
    """
    if not voxel_size > 0.0:
        raise DashboardError(f"voxel_size: {voxel_size}, must be > 0")
    if distance.ndim != 3:
        raise DashboardError(f"distance: expected (nx, ny, nz), got shape {distance.shape}")
    if weight.shape != distance.shape:
        raise DashboardError(f"weight: shape {weight.shape} differs from distance {distance.shape}")
    b = voxel_size if band is None else band
    if not b > 0.0:
        raise DashboardError(f"band: {b}, must be > 0")
    keep = (weight > 0.0) & (np.abs(distance) < b)
    idx = np.argwhere(keep).astype(np.float64)
    pts = np.asarray(origin, dtype=np.float64)[None, :] + idx * voxel_size
    return pts.astype(np.float32)


def subsample_indices(n: int, max_count: int) -> NDArray[np.intp]:
    """Indices of at most ``max_count`` of ``n`` items, evenly strided.

    Deterministic: the same input gives the same drawing, so a static layer does not
    flicker.
    """
    if max_count < 1:
        raise DashboardError(f"max_count: {max_count}, must be >= 1")
    if n <= max_count:
        return np.arange(n, dtype=np.intp)
    return np.linspace(0, n - 1, max_count).astype(np.intp)
