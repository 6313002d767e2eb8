"""Edge-preserving block averaging of a depth image's points (the localisation's source).

Depth noise moves a pixel's point along its ray. On the 2D footprint that localisation
registers (points projected on the floor plane and averaged per cell), a wall seen with
3 cm noise becomes a band several 5 cm cells thick, whose cells no longer fit a line
(their normals are refused) and whose residuals are noise. Averaging the points of
neighbouring pixels first divides that noise by ``sqrt(pixels)``: for a vertical face and
a level camera every pixel of an image column lies on the same floor-plane ray at the
same depth, so tall blocks lose no resolution along the face.

A block (``rows`` x ``cols`` pixels) is averaged over its pixels within ``tolerance`` of
the block's median depth (like a depth camera's decimation/median filter), so a block
straddling two surfaces (a drawer's edge in front of a wall) keeps the majority surface
instead of inventing a point between them. Blocks with fewer than ``min_pixels`` such
pixels are dropped.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from services.foundation.arrays import BoolArray, Float32Array, FloatArray
from services.perception.backproject import take


def _pad(a: npt.NDArray[Any], rows: int, cols: int, fill: object) -> npt.NDArray[Any]:
    """An (H,W) image as (Hb, rows, Wb, cols) blocks, padded with ``fill``.

    (H,W) padded with ``fill`` to whole blocks, as (Hb, rows, Wb, cols) (a view when
    no padding is needed).
    """
    H, W = a.shape
    Hb, Wb = -(-H // rows), -(-W // cols)
    if (Hb * rows, Wb * cols) != (H, W):
        padded = np.full((Hb * rows, Wb * cols), fill, dtype=a.dtype)
        padded[:H, :W] = a
        a = padded
    return a.reshape(Hb, rows, Wb, cols)


def block_footprints(
    points: Float32Array,
    depth: Float32Array,
    mask: BoolArray,
    rows: int,
    cols: int,
    tolerance: float,
    min_pixels: int,
) -> FloatArray:
    """Floor-plane footprints (x, y) of the masked pixels' points, averaged per block.

    Args:
        points: float32 (H,W,3) points of every pixel (any frame; x, y are averaged).
        depth: float32 (H,W) depth along the optical axis, m.
        mask: bool (H,W) pixels to use.
        rows: block height, px.
        cols: block width, px (1 x 1 returns every masked pixel's (x, y)).
        tolerance: pixels farther than this from the block's median depth are left out, m.
        min_pixels: blocks with fewer pixels kept are dropped.

    Returns:
        float64 (M,2): one row per kept block, blocks in row-major order.
    """
    if rows == 1 and cols == 1:
        return take(points, mask, 2, np.float64)
    k = rows * cols
    m4 = _pad(mask, rows, cols, False)
    busy = m4.sum(axis=(1, 3)) >= min_pixels  # (Hb, Wb)
    if not busy.any():
        return np.zeros((0, 2))

    def gather(a: npt.NDArray[Any], fill: object) -> npt.NDArray[Any]:
        """The busy blocks' pixels, (n_busy, rows * cols)."""
        out: npt.NDArray[Any] = _pad(a, rows, cols, fill).transpose(0, 2, 1, 3)[busy]
        return out.reshape(-1, k)

    m = gather(mask, False)
    d = gather(np.where(mask, depth, np.float32(np.inf)), np.inf)
    n = m.sum(axis=1)
    median = np.take_along_axis(np.sort(d, axis=1), ((n - 1) // 2)[:, None], axis=1)
    inl = np.abs(d - median) <= np.float32(tolerance)  # inf - finite: never within
    cnt = inl.sum(axis=1)
    keep = cnt >= min_pixels
    inl = inl[keep]
    cnt = cnt[keep]
    out = np.empty((len(cnt), 2))
    for axis in range(2):
        plane = gather(points[..., axis], 0.0)[keep]
        out[:, axis] = np.where(inl, plane, np.float32(0.0)).sum(axis=1, dtype=np.float64) / cnt
    return out
