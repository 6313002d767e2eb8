"""Depth-edge masks of a frame: where projective fusion must not mark voxels as inside.

A pixel within one pixel of a depth jump, a missing return or an instance boundary is a
silhouette pixel: a voxel behind it is not known to be inside the object
(:meth:`~.fusion.TsdfVolume.integrate` fuses only the side in front there).
"""

from __future__ import annotations

import numpy as np

from services.foundation.arrays import BoolArray, Float32Array, Int32Array


def _window3(a: np.ndarray, op: np.ufunc) -> np.ndarray:
    """``op`` (np.maximum or np.minimum) over each pixel's 3x3 window of a (H,W) image.

    The window clipped at the border; equal to ``ndimage.maximum_filter`` / ``minimum_filter``
    with ``size=3, mode="nearest"`` (an edge-replicated pixel is already in the window).
    """
    rows = a.copy()
    op(rows[:, 1:], a[:, :-1], out=rows[:, 1:])
    op(rows[:, :-1], a[:, 1:], out=rows[:, :-1])
    out = rows.copy()
    op(out[1:], rows[:-1], out=out[1:])
    op(out[:-1], rows[1:], out=out[:-1])
    return out


def depth_edges(depth: Float32Array, instance: Int32Array, jump: float = 0.1) -> BoolArray:
    """Silhouette pixels, bool (H,W).

    Within one pixel of a depth jump above ``jump`` metres, a missing return, or a
    change of instance id.
    """
    d_max = _window3(depth, np.maximum)
    d_min = _window3(depth, np.minimum)
    i_max = _window3(instance, np.maximum)
    i_min = _window3(instance, np.minimum)
    edges: BoolArray = (d_max - d_min > jump) | (d_min <= 0.0) | (i_max != i_min)
    return edges


def object_depth_edges(depth: Float32Array, instance: Int32Array, jump: float = 0.1) -> BoolArray:
    """:func:`depth_edges` on the bounding box of the object pixels, False elsewhere.

    The box is that of the pixels with ``instance >= 0``. ``TsdfVolume.integrate`` reads the mask
    only at pixels of the instance it
    fuses, so for instance ids >= 0 this gives the same integration for less work.
    """
    objects = instance >= 0
    rows = np.flatnonzero(objects.any(axis=1))
    cols = np.flatnonzero(objects.any(axis=0))
    edges: BoolArray = np.zeros(instance.shape, dtype=bool)
    if rows.size == 0:
        return edges
    r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    # one more pixel around the box: the 3x3 windows of its pixels are then complete (or
    # clipped at the image border just as on the whole image)
    box = (slice(max(r0 - 1, 0), r1 + 1), slice(max(c0 - 1, 0), c1 + 1))
    top, left = box[0].start, box[1].start
    crop = depth_edges(depth[box], instance[box], jump)
    edges[r0:r1, c0:c1] = crop[r0 - top : r1 - top, c0 - left : c1 - left]
    return edges
