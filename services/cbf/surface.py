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


def axis_range(
    grid_o: float, res: float, n_grid: int, vox_o: float, v: float, n_vox: int
) -> tuple[int, int]:
    """First and last grid cell (on one axis) inside the voxel extent; empty if hi < lo."""
    lo = math.ceil((vox_o - grid_o) / res - SNAP)
    hi = math.floor((vox_o + (n_vox - 1) * v - grid_o) / res + SNAP)
    return max(lo, 0), min(hi, n_grid - 1)


def axis_gather(
    grid_o: float, res: float, lo: int, hi: int, vox_o: float, v: float, n_vox: int
) -> list[int] | None:
    """The voxel column of each cell lo..hi, or None unless all sit on voxel nodes.

    A cell sits on a node when :func:`axis_samples` gives it bilinear weight 0 or 1. The
    same float operations as :func:`axis_samples`; where some cell is off its node, per
    cell in plain Python.
    """
    top, last = float(n_vox - 1), max(n_vox - 2, 0)
    f_all = (grid_o + np.arange(lo, hi + 1) * res - vox_o) / v
    nodes = np.rint(f_all)
    off = f_all - nodes
    np.abs(off, out=off)
    if off.max() < SNAP:
        # all within SNAP of a node: each snaps to it, clipped to the grid a node still
        np.maximum(nodes, 0.0, out=nodes)
        np.minimum(nodes, top, out=nodes)
        cells: list[int] = nodes.astype(np.intp).tolist()
        return cells
    cols = []
    for k in range(lo, hi + 1):
        f = (grid_o + k * res - vox_o) / v
        r = round(f)  # half to even, as np.round
        if abs(f - r) < SNAP:
            f = float(r)
        f = min(max(f, 0.0), top)
        i0 = min(math.floor(f), last)
        t = f - i0
        if t == 0.0:
            cols.append(i0)
        elif t == 1.0:
            cols.append(i0 + 1)
        else:
            return None
    return cols


def axis_samples(
    grid_o: float, res: float, n_grid: int, vox_o: float, v: float, n_vox: int
) -> tuple[int, npt.NDArray[np.intp], npt.NDArray[np.intp], FloatArray] | None:
    """Grid cells inside the voxel extent on one axis and their bilinear stencil."""
    lo, hi = axis_range(grid_o, res, n_grid, vox_o, v, n_vox)
    if hi < lo:
        return None
    f = (grid_o + np.arange(lo, hi + 1) * res - vox_o) / v
    f_round = np.round(f)
    f = np.clip(np.where(np.abs(f - f_round) < SNAP, f_round, f), 0.0, n_vox - 1)
    i0 = np.minimum(np.floor(f).astype(np.intp), max(n_vox - 2, 0))
    t = f - i0
    i1 = np.minimum(i0 + 1, n_vox - 1)
    return lo, i0, i1, t


_FOUR_CONNECTED = ndimage.generate_binary_structure(2, 1)


def single_runs(mask: BoolArr) -> bool:
    """True if every row of ``mask`` (2-D) that has a True cell has exactly one run of them."""
    starts = np.count_nonzero(mask[:, 1:] > mask[:, :-1]) + np.count_nonzero(mask[:, 0])
    return bool(starts == np.count_nonzero(mask.any(axis=1)))


def fill_enclosed(mask: BoolArr) -> BoolArr:
    """``mask`` plus every cell 4-connected-enclosed by it (not reachable from outside)."""
    # an enclosed cell has mask cells on both sides in its row and in its column: with one
    # run per row (or per column) there is none, and the labelling is not needed
    if single_runs(mask) or single_runs(mask.T):
        return mask
    padded = np.ones((mask.shape[0] + 2, mask.shape[1] + 2), dtype=bool)
    np.logical_not(mask, out=padded[1:-1, 1:-1])
    labels, _ = ndimage.label(padded, structure=_FOUR_CONNECTED)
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


@dataclass(frozen=True, eq=False)
class Stencil:
    """Where an object's samples sit on the grid (step 1).

    Everything of the sampling that depends only on the voxel grid's placement (origin,
    voxel size, shape), the grid and the settings, not on the TSDF's values.
    """

    band: slice
    """The voxel layers of the 2.5D band, along the TSDF's z axis."""
    ix0: int
    """Grid column of the first sampled cell."""
    iy0: int
    """Grid row of the first sampled cell."""
    gather: tuple[slice, slice, tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]] | None] | None
    """Every cell centre on a voxel column: the voxel x and y ranges and, unless the cells
    take those columns one after another, the columns each cell takes; None: bilinear."""
    bilinear: (
        tuple[
            tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], FloatArray],
            tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], FloatArray],
        ]
        | None
    )
    """Without ``gather``: (i0, i1, tx) per sampled column and (j0, j1, ty) per sampled
    row, the bilinear corners and weights (:func:`axis_samples`)."""


def band_layers(oz: float, v: float, nvz: int, theta_z: float) -> slice | None:
    """Voxel layers with centre height ``oz + k * v`` in (0, theta_z], or None if none.

    To within Z_TOLERANCE; heights increase with k, so the layers are one range.
    """
    top = theta_z + Z_TOLERANCE
    ks = [k for k in range(nvz) if Z_TOLERANCE < oz + k * v <= top]
    return slice(ks[0], ks[-1] + 1) if ks else None


def _run(cols: list[int]) -> bool:
    return cols == list(range(cols[0], cols[0] + len(cols)))


def sample_stencil(
    obj: CbfObject, settings: CbfSettings, origin: FloatArray, nx: int, ny: int
) -> Stencil | None:
    """The object's :class:`Stencil` on the grid; None if no sample of the band is on it."""
    v = float(obj.voxel_size)
    ox, oy, oz = (float(c) for c in obj.origin)
    nvx, nvy, nvz = obj.distance.shape
    band = band_layers(oz, v, nvz, settings.theta_z)
    if band is None:
        return None
    res = settings.resolution
    gx, gy = float(origin[0]), float(origin[1])
    ix0, ix1 = axis_range(gx, res, nx, ox, v, nvx)
    iy0, iy1 = axis_range(gy, res, ny, oy, v, nvy)
    if ix1 < ix0 or iy1 < iy0:
        return None
    ia = axis_gather(gx, res, ix0, ix1, ox, v, nvx)
    ja = None if ia is None else axis_gather(gy, res, iy0, iy1, oy, v, nvy)
    if ia is not None and ja is not None:
        xs, ys = slice(ia[0], ia[-1] + 1), slice(ja[0], ja[-1] + 1)
        take = None
        if not (_run(ia) and _run(ja)):
            take = (np.array(ia, dtype=np.intp) - ia[0], np.array(ja, dtype=np.intp) - ja[0])
        return Stencil(band, ix0, iy0, (xs, ys, take), None)
    sx = axis_samples(gx, res, nx, ox, v, nvx)
    sy = axis_samples(gy, res, ny, oy, v, nvy)
    assert sx is not None and sy is not None  # the same ranges as above
    return Stencil(band, ix0, iy0, None, (sx[1:], sy[1:]))


def sample_surface(
    obj: CbfObject,
    settings: CbfSettings,
    origin: FloatArray,
    nx: int,
    ny: int,
    stencil: Stencil | None = None,
) -> SurfaceWindow | None:
    """The object's zero-level set (steps 1-3 of the module docstring) on the grid.

    ``origin`` (2,) and ``nx, ny`` describe the grid (see :func:`grid_geometry`);
    ``stencil``, if given, is :func:`sample_stencil` of the same object placement, grid
    and settings. Returns None if the object has no zero-level cell on the grid.
    """
    st = stencil if stencil is not None else sample_stencil(obj, settings, origin, nx, ny)
    if st is None:
        return None
    # surface (|M| <= theta_zero) or inside (M < 0) is M <= theta_zero, observed only
    threshold = settings.theta_zero + ZERO_LEVEL_TOLERANCE
    if st.gather is not None:
        # every cell centre sits on a voxel column: reduce the columns, then gather
        xs, ys, take = st.gather
        good = np.asarray(obj.distance)[xs, ys, st.band] <= threshold
        good &= np.asarray(obj.weight)[xs, ys, st.band] > 0
        column = good.max(axis=2)  # any over the band's layers (max is faster on bool)
        zero_level = column if take is None else column[np.ix_(*take)]
    else:
        assert st.bilinear is not None
        zero_level = bilinear_zero_level(
            np.asarray(obj.distance)[:, :, st.band],
            np.asarray(obj.weight)[:, :, st.band] > 0,
            st.bilinear[0],
            st.bilinear[1],
            threshold,
        )
    mask = zero_level.T  # (my, mx), [iy, ix]
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    mask = mask[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
    return SurfaceWindow(
        ix0=st.ix0 + int(cols[0]), iy0=st.iy0 + int(rows[0]), mask=fill_enclosed(mask)
    )
