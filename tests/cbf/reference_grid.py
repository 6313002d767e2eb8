"""The CBF grid exactly as ``services.cbf.compose.build_grid`` computed it before its fast
paths (one plain ``distance_transform_edt`` per (slope, bias) group on its window,
sampling with plain numpy), kept as the reference the fast paths must match bit for bit.

Frozen here are only the parts the fast paths replaced: the sampling (every axis through
:func:`axis_samples`, the on-node case detected from its weights), the hole filling (always
labelled), the distance transform (scipy's distances on a bool surface) and step 5 (boolean
indexing). The parts the service still runs as they were, the composition of the steps
(validation, the grouping by (slope, bias) and the order of the minimum: ``compose_grid``),
the bilinear stencil and the observed-only interpolation, a group's window and the grid's
parameters, are imported from it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from services.cbf.compose import (
    CbfGridResult,
    GroupField,
    Members,
    compose_grid,
    group_window,
)
from services.cbf.config import CbfSettings
from services.cbf.objects import CbfObject
from services.cbf.surface import (
    Z_TOLERANCE,
    ZERO_LEVEL_TOLERANCE,
    SurfaceWindow,
    axis_samples,
    bilinear_zero_level,
)
from services.foundation.arrays import FloatArray, Int32Array

BoolArr = npt.NDArray[np.bool_]


def fill_enclosed(mask: BoolArr) -> BoolArr:
    """``mask`` plus every cell 4-connected-enclosed by it (not reachable from outside)."""
    padded = np.pad(~mask, 1, constant_values=True)
    labels, _ = ndimage.label(padded)
    outside: BoolArr = np.asarray(labels == labels[0, 0], dtype=bool)
    filled: BoolArr = mask | ~outside[1:-1, 1:-1]
    return filled


def reference_sample_surface(
    obj: CbfObject, settings: CbfSettings, origin: FloatArray, nx: int, ny: int
) -> SurfaceWindow | None:
    """The object's zero-level set (steps 1-3 of the module docstring) on the grid.

    ``origin`` (2,) and ``nx, ny`` describe the grid (see ``services.cbf.objects.grid_geometry``).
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


def reference_group_field(
    slope: float, bias: float, members: Members, settings: CbfSettings, nx: int, ny: int
) -> GroupField:
    """One distance transform for a group (step 4 of the module docstring)."""
    res = settings.resolution
    wy0, wy1, wx0, wx1 = group_window(slope, bias, members, settings, nx, ny)
    surface = np.zeros((wy1 - wy0, wx1 - wx0), dtype=bool)
    owner = np.full(surface.shape, -1, dtype=np.int32) if len(members) > 1 else None
    for oid, w in members:
        sl = (
            slice(w.iy0 - wy0, w.iy0 - wy0 + w.mask.shape[0]),
            slice(w.ix0 - wx0, w.ix0 - wx0 + w.mask.shape[1]),
        )
        if owner is not None:
            # first object of the library wins a cell two objects share
            owner[sl][w.mask & ~surface[sl]] = oid
        surface[sl] |= w.mask
    if owner is None:
        dist = ndimage.distance_transform_edt(~surface, sampling=res)
        ids: Int32Array | int = members[0][0]
    else:
        dist, (niy, nix) = ndimage.distance_transform_edt(
            ~surface, sampling=res, return_indices=True
        )
        ids = owner[niy, nix]
    return GroupField(wy0, wy1, wx0, wx1, slope * dist - bias, ids)


def apply_group(
    h: FloatArray,
    object_id: Int32Array,
    f: GroupField,
    box: tuple[int, int, int, int] | None = None,
) -> None:
    """Step 5 for one group: take its term where it is below the current minimum.

    Only on ``box`` = (y0, y1, x0, x1) of the grid, if given.
    """
    y0, y1, x0, x1 = f.wy0, f.wy1, f.wx0, f.wx1
    if box is not None:
        y0, y1 = max(y0, box[0]), min(y1, box[1])
        x0, x1 = max(x0, box[2]), min(x1, box[3])
        if y0 >= y1 or x0 >= x1:
            return
    h_i = f.h[y0 - f.wy0 : y1 - f.wy0, x0 - f.wx0 : x1 - f.wx0]
    h_win = h[y0:y1, x0:x1]
    id_win = object_id[y0:y1, x0:x1]
    better = h_i < h_win
    h_win[better] = h_i[better]
    if isinstance(f.ids, np.ndarray):
        id_win[better] = f.ids[y0 - f.wy0 : y1 - f.wy0, x0 - f.wx0 : x1 - f.wx0][better]
    else:
        id_win[better] = f.ids


def reference_build_grid(objects: Sequence[CbfObject], settings: CbfSettings) -> CbfGridResult:
    """Build the CBF grid of a library (validates it first; raises :class:`CbfError`).

    ``build_grid``'s composition with the frozen kernels of this module.
    """
    return compose_grid(
        objects, settings, reference_sample_surface, reference_group_field, apply_group
    )
