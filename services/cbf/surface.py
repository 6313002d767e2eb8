"""One object's zero-level set on the grid: steps 1-3 of `services.cbf.compose`.

Sampling of the object's TSDF at the cell centres (bilinear in xy over its observed
voxels, exact in z on the voxel layers of the 2.5D band ``0 < z <= theta_z``), the
surface cells ``min_z |M| <= theta_zero``, and the inside cells (an observed negative
distance, or enclosed by the object's own surface) that join them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from services.cbf.config import CbfSettings
from services.cbf.objects import SNAP, CbfObject
from services.foundation.arrays import Float32Array, FloatArray

BoolArr = npt.NDArray[np.bool_]

ZERO_LEVEL_TOLERANCE = 1e-6
"""m: ``|M| <= theta_zero + 1 um`` is surface, so a stored float32 distance of exactly
theta_zero (0.15 rounds to 0.15000000596) still counts, as the math intends."""
Z_TOLERANCE = 1e-6
"""m: a voxel layer is in the band if its centre height is in (1 um, theta_z + 1 um], so
float rounding of ``origin_z + k * voxel_size`` cannot move a layer at 0 or theta_z."""


@dataclass(frozen=True, eq=False)
class SurfaceWindow:
    """An object's zero-level set (surface and inside cells) on a window of the grid."""

    ix0: int
    """Grid column of mask[:, 0]."""
    iy0: int
    """Grid row of mask[0, :]."""
    mask: BoolArr
    """(my, mx) True where the cell belongs to the object's zero-level set."""


def axis_samples(
    grid_o: float, res: float, n_grid: int, vox_o: float, v: float, n_vox: int
) -> tuple[int, npt.NDArray[np.intp], npt.NDArray[np.intp], FloatArray] | None:
    """Grid cells inside the voxel extent on one axis and their bilinear stencil."""
    lo = math.ceil((vox_o - grid_o) / res - SNAP)
    hi = math.floor((vox_o + (n_vox - 1) * v - grid_o) / res + SNAP)
    lo, hi = max(lo, 0), min(hi, n_grid - 1)
    if hi < lo:
        return None
    f = (grid_o + np.arange(lo, hi + 1) * res - vox_o) / v
    f_round = np.round(f)
    f = np.clip(np.where(np.abs(f - f_round) < SNAP, f_round, f), 0.0, n_vox - 1)
    i0 = np.minimum(np.floor(f).astype(np.intp), max(n_vox - 2, 0))
    t = f - i0
    i1 = np.minimum(i0 + 1, n_vox - 1)
    return lo, i0, i1, t


def fill_enclosed(mask: BoolArr) -> BoolArr:
    """``mask`` plus every cell 4-connected-enclosed by it (not reachable from outside)."""
    padded = np.pad(~mask, 1, constant_values=True)
    labels, _ = ndimage.label(padded)
    outside: BoolArr = np.asarray(labels == labels[0, 0], dtype=bool)
    filled: BoolArr = mask | ~outside[1:-1, 1:-1]
    return filled


def bilinear_zero_level(
    dist: Float32Array,
    seen: BoolArr,
    stencil_x: tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], FloatArray],
    stencil_y: tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], FloatArray],
    threshold: float,
) -> BoolArr:
    """(mx, my): some band layer's observed-only bilinear value is <= threshold.

    dist, seen: (nvx, nvy, nz) band of the object's TSDF and its observed mask.
    The observed-only bilinear value is a convex combination of the observed corners
    with positive weight, so a cell whose corners are all <= threshold in one layer is
    in, one with no such corner in any layer is out, and only the rest (the cells along
    the contour) are interpolated in floating point.
    """
    i0, i1, tx = stencil_x
    j0, j1, ty = stencil_y
    good = seen & (dist <= threshold)
    # corners of zero bilinear weight do not count: True for "all", False for "any"
    use_i0, use_i1 = (tx < 1)[:, None, None], (tx > 0)[:, None, None]
    all_x = (good[i0] | ~use_i0) & (good[i1] | ~use_i1)
    any_x = (good[i0] & use_i0) | (good[i1] & use_i1)
    use_j0, use_j1 = (ty < 1)[None, :, None], (ty > 0)[None, :, None]
    certain = np.any((all_x[:, j0] | ~use_j0) & (all_x[:, j1] | ~use_j1), axis=2)
    possible = np.any((any_x[:, j0] & use_j0) | (any_x[:, j1] & use_j1), axis=2)
    ux, uy = np.nonzero(possible & ~certain)
    acc = np.zeros((ux.size, dist.shape[2]))
    wsum = np.zeros_like(acc)
    for a, wa in ((i0[ux], 1.0 - tx[ux]), (i1[ux], tx[ux])):
        for b, wb in ((j0[uy], 1.0 - ty[uy]), (j1[uy], ty[uy])):
            w = (wa * wb)[:, None] * seen[a, b]
            acc += w * dist[a, b]
            wsum += w
    zero_level: BoolArr = np.array(certain, dtype=bool)
    # acc / wsum <= threshold, without dividing, where observed (wsum > 0)
    zero_level[ux, uy] = np.any((wsum > 0) & (acc <= threshold * wsum), axis=1)
    return zero_level


def sample_surface(
    obj: CbfObject, settings: CbfSettings, origin: FloatArray, nx: int, ny: int
) -> SurfaceWindow | None:
    """The object's zero-level set (steps 1-3 of the module docstring) on the grid.

    ``origin`` (2,) and ``nx, ny`` describe the grid (see :func:`grid_geometry`).
    Returns None if the object has no zero-level cell on the grid.
    """
    res = settings.resolution
    v = float(obj.voxel_size)
    ox, oy, oz = (float(c) for c in obj.origin)
    nvx, nvy, nvz = obj.distance.shape
    # voxel layers with centre height in (0, theta_z], to within Z_TOLERANCE
    z = oz + np.arange(nvz) * v
    layers = np.flatnonzero((z > Z_TOLERANCE) & (z <= settings.theta_z + Z_TOLERANCE))
    if layers.size == 0:
        return None
    sx = axis_samples(float(origin[0]), res, nx, ox, v, nvx)
    sy = axis_samples(float(origin[1]), res, ny, oy, v, nvy)
    if sx is None or sy is None:
        return None
    ix0, i0, i1, tx = sx
    iy0, j0, j1, ty = sy
    band = slice(int(layers[0]), int(layers[-1]) + 1)
    # surface (|M| <= theta_zero) or inside (M < 0) is M <= theta_zero, observed only
    threshold = settings.theta_zero + ZERO_LEVEL_TOLERANCE
    if np.all((tx == 0) | (tx == 1)) and np.all((ty == 0) | (ty == 1)):
        # every cell centre sits on a voxel column: reduce the columns, then gather
        ia, ja = i0 + (tx == 1), j0 + (ty == 1)
        xs = slice(int(ia[0]), int(ia[-1]) + 1)
        ys = slice(int(ja[0]), int(ja[-1]) + 1)
        dist = np.asarray(obj.distance)[xs, ys, band]
        weight = np.asarray(obj.weight)[xs, ys, band]
        column = np.any((weight > 0) & (dist <= threshold), axis=2)
        zero_level = column[np.ix_(ia - ia[0], ja - ja[0])]
    else:
        zero_level = bilinear_zero_level(
            np.asarray(obj.distance)[:, :, band],
            np.asarray(obj.weight)[:, :, band] > 0,
            (i0, i1, tx),
            (j0, j1, ty),
            threshold,
        )
    mask = zero_level.T  # (my, mx), [iy, ix]
    if not mask.any():
        return None
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    mask = mask[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
    return SurfaceWindow(ix0=ix0 + int(cols[0]), iy0=iy0 + int(rows[0]), mask=fill_enclosed(mask))
