"""Grouping rows of integer coordinates (voxels, cells) by counting instead of sorting.

``np.unique`` on packed keys sorts all N rows; when the rows' bounding box is small
(a frame's voxels or cells usually occupy a box of a few times N cells) one
``np.bincount`` over the box finds the occupied cells in the same (lexicographic)
order in O(N + box). Callers keep their sorting path (np.unique) for a box that is too
large.

:func:`count_floored` does it on floored float coordinates (one row per coordinate),
indexing the box in the floats' own exact integer arithmetic: fewer passes than
converting every coordinate to int64 first.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from services.foundation.arrays import IntArray

IP = npt.NDArray[np.intp]


def dense_limit(n: int) -> int:
    """Largest bounding box (cells) worth counting for ``n`` rows; beyond it, sort."""
    return 4 * n + 4096


def count_cells(lin: npt.NDArray[np.integer], cells: int) -> tuple[IP, IP, IntArray]:
    """Group N cell indices in [0, cells).

    Group N cell indices in [0, cells): ``(occupied cells ascending (M,), inverse (N,)
    index -> position in occupied, counts int64 (M,))``.
    """
    full = np.bincount(lin, minlength=cells)
    occupied = np.flatnonzero(full != 0)  # numpy finds a bool array's nonzeros much faster
    lut = np.empty(len(full), dtype=np.intp)
    lut[occupied] = np.arange(len(occupied))
    inverse: IP = lut.take(lin)
    counts: IntArray = full[occupied].astype(np.int64, copy=False)
    return occupied, inverse, counts


def count_floored(
    q: npt.NDArray[np.floating], max_cells: int, low: float, high: float
) -> tuple[list[int], list[int], IP, IP, IntArray] | None:
    """Group the columns of ``q`` (d,N), integral floats, by equal columns.

    Args:
        q: float32 or float64 (d,N) (N > 0), e.g. floored voxel coordinates, the first
            row the most significant; modified in place.
        max_cells: the largest bounding box to count.
        low: the smallest value allowed (e.g. a key's).
        high: the largest value allowed.

    Returns:
        ``(lo, dims, occupied, inverse, counts)``: the box's corner and size per row, the
        occupied box cells in lexicographic order of the columns (``np.unravel_index(
        occupied, dims) + lo`` are the unique columns), inverse (N,) column -> group and
        counts int64 (M,); None when a value is not finite or outside [low, high], or the
        box has more than ``max_cells`` cells or more than the float type counts exactly.
    """
    lo_q, hi_q = q.min(axis=1), q.max(axis=1)
    if not (
        np.isfinite(lo_q).all()
        and np.isfinite(hi_q).all()
        and lo_q.min() >= low
        and hi_q.max() <= high
    ):
        return None
    lo = [int(v) for v in lo_q.tolist()]
    dims = [int(h) - low_ + 1 for h, low_ in zip(hi_q.tolist(), lo, strict=True)]
    cells = math.prod(dims)
    exact = 1 << (np.finfo(q.dtype).nmant + 1)  # every integer below is exact
    if cells > min(max_cells, exact - 1):
        return None
    q -= lo_q[:, None]
    box = q[0] * q.dtype.type(cells // dims[0])
    stride = cells // dims[0]
    for row, d in zip(q[1:], dims[1:], strict=True):
        stride //= d
        box += row * q.dtype.type(stride)
    occupied, inverse, counts = count_cells(box.astype(np.intp), cells)
    return lo, dims, occupied, inverse, counts
