"""Contours and object regions of a CBF grid (pure numpy, no plotting library).

Grids follow CbfGrid/2: ``field[iy, ix]`` is the value at world
``(origin_x + ix * res, origin_y + iy * res)``. Segments are returned in the world
frame as float64 arrays of shape (N, 2, 2): ``seg[k] = [[x0, y0], [x1, y1]]``, m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from services.dashboard.colors import cutoff_tolerance
from services.dashboard.errors import DashboardError

Segments = NDArray[np.float64]
"""(N, 2, 2) world-frame line segments, m."""


def _check_grid(field: NDArray[np.generic], resolution: float, name: str) -> None:
    if field.ndim != 2:
        raise DashboardError(f"{name}: expected (ny, nx), got shape {field.shape}")
    if not resolution > 0.0:
        raise DashboardError(f"resolution: {resolution}, must be > 0")


def marching_squares(
    field: NDArray[np.floating],
    level: float,
    origin: tuple[float, float],
    resolution: float,
) -> Segments:
    """The iso-line ``field == level`` as world segments (N, 2, 2), m.

    One or two segments per grid cell (the square between four neighbouring samples);
    crossings are linearly interpolated along the cell edges, so for a field that is
    linear along each edge the segment end points lie exactly on the level set. A
    saddle cell is resolved by the mean of its corners. Cells with a NaN corner are
    skipped. "Inside" is ``field < level``; zero-length pieces (where the level set passes
    exactly through a sample) are dropped, so a closed contour's end points are each
    shared by exactly two segments.
    """
    _check_grid(field, resolution, "field")
    f = np.asarray(field, dtype=np.float64)
    ny, nx = f.shape
    if ny < 2 or nx < 2:
        return np.zeros((0, 2, 2))
    # corners c0=(ix,iy) c1=(ix+1,iy) c2=(ix+1,iy+1) c3=(ix,iy+1), cell-local (u, v)
    c = np.stack([f[:-1, :-1], f[:-1, 1:], f[1:, 1:], f[1:, :-1]], axis=-1)
    valid = np.all(np.isfinite(c), axis=-1)
    inside = c < level
    code = (
        inside[..., 0].astype(np.int64)
        | inside[..., 1].astype(np.int64) << 1
        | inside[..., 2].astype(np.int64) << 2
        | inside[..., 3].astype(np.int64) << 3
    )
    code[~valid] = 0
    iy, ix = np.nonzero((code != 0) & (code != 15))
    if iy.size == 0:
        return np.zeros((0, 2, 2))
    cc = c[iy, ix]  # (M, 4)
    k = code[iy, ix]
    corner_uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    # edge e joins corner e and corner (e+1) % 4
    a = cc
    b = np.roll(cc, -1, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(a != b, (level - a) / (b - a), 0.5)
    t = np.clip(t, 0.0, 1.0)
    p0 = corner_uv[None, :, :]
    p1 = np.roll(corner_uv, -1, axis=0)[None, :, :]
    edge_pt = p0 + t[..., None] * (p1 - p0)  # (M, 4, 2) cell-local
    cross = (a < level) != (b < level)  # (M, 4)

    segs: list[NDArray[np.float64]] = []
    two = cross.sum(axis=1) == 2
    if np.any(two):
        idx = np.nonzero(two)[0]
        order = np.argsort(~cross[idx], axis=1, kind="stable")[:, :2]  # the two crossed edges
        pa = edge_pt[idx, order[:, 0]]
        pb = edge_pt[idx, order[:, 1]]
        segs.append(np.stack([pa + np.c_[ix[idx], iy[idx]], pb + np.c_[ix[idx], iy[idx]]], 1))
    four = ~two
    if np.any(four):
        idx = np.nonzero(four)[0]
        centre_inside = cc[idx].mean(axis=1) < level
        c0_inside = (k[idx] & 1) == 1
        # centre joins c0 and c2: cut corners c1 (edges 0,1) and c3 (edges 2,3);
        # otherwise cut corners c0 (edges 3,0) and c2 (edges 1,2).
        join02 = centre_inside == c0_inside
        pairs_a = np.where(join02[:, None], [[0, 1]], [[3, 0]])
        pairs_b = np.where(join02[:, None], [[2, 3]], [[1, 2]])
        off = np.c_[ix[idx], iy[idx]].astype(np.float64)
        for pairs in (pairs_a, pairs_b):
            pa = edge_pt[idx, pairs[:, 0]]
            pb = edge_pt[idx, pairs[:, 1]]
            segs.append(np.stack([pa + off, pb + off], axis=1))
    out = np.concatenate(segs, axis=0)
    # a level set through a sample point gives zero-length pieces in the cells beside it
    out = out[np.linalg.norm(out[:, 1] - out[:, 0], axis=1) > 1e-9]
    world: Segments = out * resolution + np.asarray(origin, dtype=np.float64)
    return world


def region_boundaries(
    object_id: NDArray[np.integer],
    mask: NDArray[np.bool_],
    origin: tuple[float, float],
    resolution: float,
) -> Segments:
    """Cell edges where the ``object_id`` of two neighbouring cells in ``mask`` differs.

    Both cells must be in ``mask`` (e.g. ``h < cutoff``); the edges come as world
    segments (N, 2, 2), m.

    Cell ``[iy, ix]`` covers ``origin + (ix ± 0.5, iy ± 0.5) * res``; the edges drawn
    are the lines where the object that attains the minimum of the CBF changes.
    """
    _check_grid(object_id, resolution, "object_id")
    if mask.shape != object_id.shape:
        raise DashboardError(f"mask: shape {mask.shape} differs from object_id {object_id.shape}")
    ox, oy = origin
    out: list[NDArray[np.float64]] = []
    # vertical edges between [iy, ix] and [iy, ix+1]
    dv = (object_id[:, 1:] != object_id[:, :-1]) & mask[:, 1:] & mask[:, :-1]
    iy, ix = np.nonzero(dv)
    if iy.size:
        x = ox + (ix + 0.5) * resolution
        y0 = oy + (iy - 0.5) * resolution
        out.append(np.stack([np.c_[x, y0], np.c_[x, y0 + resolution]], axis=1))
    dh = (object_id[1:, :] != object_id[:-1, :]) & mask[1:, :] & mask[:-1, :]
    iy, ix = np.nonzero(dh)
    if iy.size:
        y = oy + (iy + 0.5) * resolution
        x0 = ox + (ix - 0.5) * resolution
        out.append(np.stack([np.c_[x0, y], np.c_[x0 + resolution, y]], axis=1))
    if not out:
        return np.zeros((0, 2, 2))
    return np.concatenate(out, axis=0).astype(np.float64)


@dataclass(frozen=True)
class RegionLabel:
    """Where to write which object a region of the CBF belongs to."""

    object_id: int
    """The object attaining the minimum of h in the region."""
    x: float
    """World x of the label, m (a cell of the region nearest to its centroid)."""
    y: float
    """World y of the label, m."""
    cells: int
    """Number of grid cells of the region."""
    min_h: float
    """Smallest h in the region."""


def region_labels(
    object_id: NDArray[np.integer],
    h: NDArray[np.floating],
    cutoff: float,
    origin: tuple[float, float],
    resolution: float,
) -> list[RegionLabel]:
    """One label per object id owning cells with ``h < cutoff``, sorted by id.

    The label sits on the region's own cell nearest to the region's centroid (so it
    stays inside a non-convex region, e.g. the band around an L-shaped wall).
    """
    _check_grid(object_id, resolution, "object_id")
    if h.shape != object_id.shape:
        raise DashboardError(f"h: shape {h.shape} differs from object_id {object_id.shape}")
    region = (h < cutoff - cutoff_tolerance(cutoff)) & (object_id >= 0)
    iy, ix = np.nonzero(region)
    if iy.size == 0:
        return []
    ids = object_id[iy, ix].astype(np.int64)
    hv = np.asarray(h, dtype=np.float64)[iy, ix]
    labels: list[RegionLabel] = []
    for oid in np.unique(ids):
        sel = ids == oid
        px = ix[sel].astype(np.float64)
        py = iy[sel].astype(np.float64)
        k = int(np.argmin((px - px.mean()) ** 2 + (py - py.mean()) ** 2))
        labels.append(
            RegionLabel(
                object_id=int(oid),
                x=float(origin[0] + px[k] * resolution),
                y=float(origin[1] + py[k] * resolution),
                cells=int(sel.sum()),
                min_h=float(hv[sel].min()),
            )
        )
    return labels


def segments_3d(segments: Segments, z: float) -> NDArray[np.float32]:
    """(N, 2, 2) planar segments -> (N, 2, 3) float32 at height ``z`` (for drawing)."""
    if segments.ndim != 3 or segments.shape[1:] != (2, 2):
        raise DashboardError(f"segments: expected (N, 2, 2), got shape {segments.shape}")
    out = np.empty((segments.shape[0], 2, 3), dtype=np.float32)
    out[..., :2] = segments
    out[..., 2] = z
    return out


def cutoff_level(h: NDArray[np.floating], cutoff: float) -> float:
    """The level at which to draw the cutoff contour of a clipped CBF.

    ``h = min(M, cutoff)`` is flat beyond the cutoff, so along a cell edge that leaves
    the cautious region the linear interpolation snaps the crossing to the outer corner
    and an iso-line at ``cutoff`` itself comes out as a staircase. Drawing it at
    ``cutoff - delta``, with ``delta`` half the median change of h between neighbouring
    cautious cells, gives a smooth contour at most about half a cell inside the true one.
    """
    hv = np.asarray(h, dtype=np.float64)
    cutoff = cutoff - cutoff_tolerance(cutoff)
    steps: list[NDArray[np.float64]] = []
    for a, b in ((hv[:, 1:], hv[:, :-1]), (hv[1:, :], hv[:-1, :])):
        both = (a < cutoff) & (b < cutoff)
        d = np.abs(a - b)[both]
        steps.append(d[d > 0.0])
    allsteps = np.concatenate(steps)
    if allsteps.size == 0:
        return float(cutoff) - 1e-6
    return float(cutoff - 0.5 * np.median(allsteps))
