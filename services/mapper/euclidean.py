"""The exported TSDF: projective distances clamped to the Euclidean distance to the surface.

The live layer of a :class:`~.fusion.TsdfVolume` holds distances along camera rays; what
the mapper publishes (ObjectLibrary/1) is :func:`euclidean_estimate` of it, computed
when an object's TSDF changed (:mod:`.export`). :func:`euclidean_estimate_scipy` is the
whole-grid reference it reproduces exactly.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import ndimage

from services.foundation.arrays import BoolArray, Float32Array


def euclidean_estimate(
    distance: Float32Array, weight: Float32Array, voxel_size: float
) -> Float32Array:
    """Observed distances made no larger than the Euclidean distance to the surface.

    A projective TSDF stores distances along camera rays, which overstate the distance
    to a face seen at a grazing angle (by 1/cos of the angle), and a voxel just in front
    of a face that was only ever seen through rays hitting something else carries the
    truncation value. Either way the band ``|M| <= theta_zero`` that the CBF takes as the
    object's surface shrinks towards the face (measured on the corridor drawer: the
    unsafe contour 8 cm too close). Here every observed voxel gets
    ``sign(d) * min(|d|, EDT to the surface voxels)``, where surface voxels are the
    observed ones within half a voxel of zero or on either side of a sign change (they
    get at most half a voxel). The magnitude never grows, so the band can only widen
    (the safe side). float32, same shape; unobserved voxels are returned unchanged.
    """
    found = _observed_surface(distance, weight, voxel_size)
    if found is None:
        return distance.copy()
    obs, surface = found
    if distance.dtype != np.float32:
        return _clamp_by_scipy_edt(distance, obs, surface, voxel_size)
    # Only an EDT whose value (plus half a voxel) is below the largest |d| changes
    # anything: at ``radius`` voxels, r v + v/2 >= max |d|, and a voxel whose nearest
    # surface voxel is farther (at least sqrt(r**2 + 1) voxels) keeps its |d|. So a
    # bounded exact EDT in whole voxels suffices, on the box around the surface voxels
    # widened by the radius (outside it every voxel keeps its value), then a table of the
    # float32 values scipy's EDT gives: the result is that of euclidean_estimate_scipy.
    radius = max(0, math.ceil(float(np.abs(distance[obs]).max()) / voxel_size - 0.5))
    table = _edt_table(float(voxel_size), radius)
    if table is None:
        return _clamp_by_scipy_edt(distance, obs, surface, voxel_size)
    box = tuple(_widened_extent(surface, axis, radius) for axis in range(3))
    d = distance[box]
    magnitude = np.minimum(np.abs(d), table[_bounded_sq_edt(surface[box], radius)])
    np.negative(magnitude, out=magnitude, where=~(d > 0))
    out: Float32Array = distance.copy()
    np.copyto(out[box], magnitude, where=obs[box])
    return out


def _widened_extent(mask: BoolArray, axis: int, margin: int) -> slice:
    """The extent of ``mask`` along ``axis``, widened by ``margin``.

    Indices from the first to the last one holding a True of ``mask`` (not empty), widened by
    ``margin`` on each side within the grid.
    """
    others = tuple(a for a in range(mask.ndim) if a != axis)
    hit = np.flatnonzero(mask.any(axis=others))
    return slice(max(int(hit[0]) - margin, 0), min(int(hit[-1]) + margin + 1, mask.shape[axis]))


def euclidean_estimate_scipy(
    distance: Float32Array, weight: Float32Array, voxel_size: float
) -> Float32Array:
    """:func:`euclidean_estimate` computed with scipy's full EDT over the whole grid.

    The reference the bounded computation reproduces exactly; also its fallback).
    """
    found = _observed_surface(distance, weight, voxel_size)
    if found is None:
        return distance.copy()
    return _clamp_by_scipy_edt(distance, *found, voxel_size)


def _observed_surface(
    distance: Float32Array, weight: Float32Array, voxel_size: float
) -> tuple[BoolArray, BoolArray] | None:
    """(observed, surface) voxel masks, or None when either is empty (nothing to clamp)."""
    obs = weight > 0
    if not obs.any():
        return None
    surface = _surface_voxels(distance, obs, voxel_size)
    if not surface.any():
        return None
    return obs, surface


def _clamp_by_scipy_edt(
    distance: Float32Array, obs: BoolArray, surface: BoolArray, voxel_size: float
) -> Float32Array:
    """``sign(d) * min(|d|, EDT to surface + half a voxel)`` on the observed voxels.

    The EDT is scipy's, over the whole grid.
    """
    # a surface voxel lies on average half a voxel from the zero crossing, so distances
    # measured from surface-voxel centres are half a voxel short: add it back
    edt = ndimage.distance_transform_edt(~surface, sampling=voxel_size) + 0.5 * voxel_size
    magnitude = np.minimum(np.abs(distance), edt)
    out: Float32Array = np.where(
        obs, np.where(distance > 0, magnitude, -magnitude), distance
    ).astype(np.float32)
    return out


def _surface_voxels(distance: Float32Array, obs: BoolArray, voxel_size: float) -> BoolArray:
    """Observed voxels within half a voxel of zero or on either side of a sign change."""
    inside = obs & (distance <= 0)
    outside = obs & (distance > 0)
    surface = obs & (np.abs(distance) <= 0.5 * voxel_size)
    for axis in range(3):
        n = distance.shape[axis]
        if n < 2:
            continue
        a = [slice(None)] * 3
        b = [slice(None)] * 3
        a[axis], b[axis] = slice(0, n - 1), slice(1, n)
        ta, tb = tuple(a), tuple(b)
        change = (inside[ta] & outside[tb]) | (outside[ta] & inside[tb])
        surface[ta] |= change
        surface[tb] |= change
    return surface


_MAX_EDT_RADIUS = 11
"""Voxels: the bounded EDT's squared distances (up to 2 r**2 + 1) must fit in uint8; above
it (|d| beyond 11 voxels, not a TSDF of this mapper) scipy's EDT is used."""


@functools.lru_cache(maxsize=16)
def _edt_table(voxel_size: float, radius: int) -> Float32Array | None:
    """Exported magnitudes by squared whole-voxel distance, float32 (radius**2 + 2,).

    Entry s is ``float32(EDT + 0.5 voxel)`` for a squared
    distance of s whole voxels, computed as scipy's EDT computes it (per-axis offsets times
    the sampling, squared, summed over the axes in order, square root); entries above
    radius**2 are +inf (beyond every |d|, so the |d| stays). None when two offsets of the
    same squared length give different float32 values (then only scipy's own choice of
    the nearest surface voxel would say which) or the radius is too large.
    """
    if radius > _MAX_EDT_RADIUS:
        return None
    r = np.arange(radius + 1, dtype=np.int32)
    offsets = np.stack(np.meshgrid(r, r, r, indexing="ij")).reshape(3, -1)
    sq = np.sum(offsets.astype(np.int64) ** 2, axis=0)
    keep = sq <= radius * radius
    offsets, sq = offsets[:, keep], sq[keep]
    dt = offsets.astype(np.float64)
    for axis in range(3):
        dt[axis, ...] *= voxel_size
    np.multiply(dt, dt, dt)
    value = (np.sqrt(np.add.reduce(dt, axis=0)) + 0.5 * voxel_size).astype(np.float32)
    table = np.full(radius * radius + 2, np.inf, dtype=np.float32)
    table[sq] = value
    if not np.array_equal(table[sq], value):
        return None
    table.setflags(write=False)
    return table


def _bounded_sq_edt(surface: BoolArray, radius: int) -> np.ndarray:
    """Squared distance to the nearest surface voxel, bounded by ``radius``.

    Whole voxels, uint8, same shape: from each voxel to the nearest ``surface`` voxel where that is
    at most ``radius**2``; ``radius**2 + 1`` elsewhere.

    Separable exact EDT (a minimum over one axis at a time of ``g(x') + (x - x')**2``)
    restricted to offsets of at most ``radius`` per axis: every surface voxel within
    ``radius`` of a voxel is within that cube, so those distances are exact, and any
    other value is above ``radius**2`` and set to ``radius**2 + 1``.
    """
    far = np.uint8(radius * radius + 1)
    g = np.where(surface, np.uint8(0), far)
    for _ in range(3):
        # the pass runs along the first axis; the transpose brings the next one first
        # (contiguous slices), and after three passes the axes are back in order
        h = g.copy()
        step_buf = np.empty_like(g)
        n = g.shape[0]
        for o in range(1, min(radius, n - 1) + 1):
            step = np.uint8(o * o)
            shifted = step_buf[: n - o]
            np.add(g[o:], step, out=shifted)
            np.minimum(h[:-o], shifted, out=h[:-o])
            np.add(g[:-o], step, out=shifted)
            np.minimum(h[o:], shifted, out=h[o:])
        np.minimum(h, far, out=h)
        g = np.ascontiguousarray(h.transpose(1, 2, 0))
    return g
