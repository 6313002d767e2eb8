"""Grouping rows of integer coordinates (voxels, cells) by counting instead of sorting.

``np.unique`` on packed keys sorts all N rows; when the rows' bounding box is small
(a frame's voxels or cells usually occupy a box of a few times N cells) one
``np.bincount`` over the box finds the occupied cells in the same (lexicographic)
order in O(N + box). Callers keep their sorting path for a box that is too large.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

I64 = npt.NDArray[np.int64]
IP = npt.NDArray[np.intp]


def dense_limit(n: int) -> int:
    """Largest bounding box (cells) worth counting for ``n`` rows; beyond it, sort."""
    return 4 * n + 4096


def group_rows(cols: Sequence[I64], max_cells: int) -> tuple[list[I64], IP, I64] | None:
    """Group rows of integer coordinates by equal rows, in lexicographic row order.

    Args:
        cols: one int64 (N,) array per coordinate (N > 0), the first the most significant.
        max_cells: the largest bounding box (product of the coordinate ranges) to count.

    Returns:
        ``(unique rows as one int64 (M,) array per coordinate, inverse intp (N,) row ->
        group, counts int64 (M,))``, the same as ``np.unique`` on any key that orders the
        rows lexicographically; None when the bounding box exceeds ``max_cells``.
    """
    lo = [int(c.min()) for c in cols]
    dims = [int(c.max()) - low + 1 for c, low in zip(cols, lo, strict=True)]
    if math.prod(dims) > max_cells:
        return None
    lin = cols[0] - lo[0]
    for c, low, d in zip(cols[1:], lo[1:], dims[1:], strict=True):
        lin *= d
        lin += c
        lin -= low
    occupied, inverse, counts = count_cells(lin, math.prod(dims))
    rows = [(u + low).astype(np.int64, copy=False)
            for u, low in zip(np.unravel_index(occupied, dims), lo, strict=True)]
    return rows, inverse, counts


def count_cells(lin: npt.NDArray[np.integer], cells: int) -> tuple[IP, IP, I64]:
    """Group N cell indices in [0, cells): ``(occupied cells ascending (M,), inverse (N,)
    index -> position in occupied, counts int64 (M,))``."""
    full = np.bincount(lin, minlength=cells)
    occupied = np.flatnonzero(full)
    lut = np.empty(len(full), dtype=np.intp)
    lut[occupied] = np.arange(len(occupied))
    inverse: IP = lut[lin]
    counts: I64 = full[occupied].astype(np.int64, copy=False)
    return occupied, inverse, counts
