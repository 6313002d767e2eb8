"""The static map that localisation registers against.

It holds the footprint of the likely-static structure seen so far: world-frame points
projected on the floor plane and averaged per square cell (``cell_size``). The scenes
are built of vertical faces (walls, box furniture), whose 2D footprints are lines; SE(2)
registration needs no more than that, and a 2D map stays small (a 10 m wall at 5 cm is
200 cells). Each cell carries a normal fitted (PCA) to the cells around it; cells whose
neighbourhood is not line-like (corners, filled areas) get none and are not matched.

A cell's position is a running mean over at most ``max_weight`` frames, so it keeps
adapting; beyond ``max_cells`` the least recently seen cells are dropped.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from services.foundation.arrays import BoolArray, FloatArray, IntArray
from services.perception.config import StaticMapSettings
from services.perception.errors import PerceptionError
from services.perception.grouping import count_floored, dense_limit

_NORMAL_NEIGHBOURS = 9  # cells (itself included) that fit a cell's normal, at most


_KEY_LIMIT = 1 << 31  # |cell index| below this packs into the int64 key in order


def cell_average(
    xy: npt.NDArray[np.floating], cell_size: float
) -> tuple[IntArray, FloatArray, IntArray]:
    """Group 2D points (N,2) by square cell: (sorted cell keys (M,), means (M,2), counts (M,)).

    A cell (i, j) = floor(xy / cell_size), the quotient in the type of ``xy`` (float32 or
    float64, m), has the key ``(i << 32) + j``; a mean (float64) sums its points in input
    order.
    """
    q = np.empty((2, len(xy)), np.result_type(xy.dtype, cell_size))  # rows (i, j)
    np.divide(xy.T, cell_size, out=q)
    np.floor(q, out=q)
    counted = None
    if len(xy):
        counted = count_floored(q, dense_limit(len(xy)), 1 - _KEY_LIMIT, _KEY_LIMIT - 1)
    if counted is not None:
        lo, dims, occupied, inverse, counts = counted
        ui, uj = np.unravel_index(occupied, dims)
        uniq = ((ui + lo[0]) << 32) + (uj + lo[1])
    else:
        ij = q.astype(np.int64)
        key = (ij[0] << 32) + ij[1]
        uniq, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    means = np.empty((len(uniq), 2))
    for axis in range(2):
        means[:, axis] = np.bincount(inverse, weights=xy[:, axis], minlength=len(uniq)) / counts
    return uniq, means, counts


class StaticMap:
    """2D cells of likely-static structure, world frame; see the module docstring."""

    def __init__(self, settings: StaticMapSettings) -> None:
        self.settings = settings
        self.clear()

    def clear(self) -> None:
        """Forget every cell."""
        self._keys = np.zeros(0, np.int64)
        self._xy = np.zeros((0, 2))
        self._weight = np.zeros(0, np.int64)
        self._last_seen = np.zeros(0, np.int64)
        self._normals = np.zeros((0, 2))
        self._has_normal = np.zeros(0, dtype=bool)
        self._tree: cKDTree | None = None

    def __len__(self) -> int:
        return len(self._keys)

    @property
    def points(self) -> FloatArray:
        """float64 (M,2): cell means, world frame, m."""
        return self._xy

    @property
    def normals(self) -> FloatArray:
        """float64 (M,2): unit normals (sign arbitrary); zero where :attr:`has_normal` is False."""
        return self._normals

    @property
    def has_normal(self) -> BoolArray:
        """Bool (M,): the cell lies on a line-like neighbourhood and may be matched."""
        return self._has_normal

    @property
    def tree(self) -> cKDTree | None:
        """k-d tree over :attr:`points` (None while the map is empty)."""
        return self._tree

    def unmapped(self, xy: FloatArray, distance: float) -> BoolArray:
        """Which world-frame points lie farther than ``distance`` from every mapped cell.

        Bool (N,): which world-frame points (N,2) lie farther than ``distance`` (m) from
        every cell (all of them while the map is empty).
        """
        if self._tree is None or len(xy) == 0:
            return np.ones(len(xy), dtype=bool)
        d, _ = self._tree.query(xy, distance_upper_bound=distance)
        far: BoolArray = ~np.isfinite(d)
        return far

    def insert(self, xy: FloatArray, stamp: int) -> None:
        """Add one frame's points.

        Args:
            xy: float64 (N,2) world-frame points, m (e.g. source cells after registration).
            stamp: frame counter; the least recently stamped cells go first when full.
        """
        xy = np.asarray(xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise PerceptionError(f"xy: must be (N,2), got {xy.shape}")
        xy = xy[np.isfinite(xy).all(axis=1)]
        if len(xy) == 0:
            return
        s = self.settings
        keys, means, _ = cell_average(xy, s.cell_size)
        pos = np.searchsorted(self._keys, keys)
        hit = np.zeros(len(keys), dtype=bool)
        inside = pos < len(self._keys)
        hit[inside] = self._keys[pos[inside]] == keys[inside]
        # existing cells: running mean, one frame = one observation, weight capped
        old = pos[hit]
        w = self._weight[old].astype(np.float64)
        self._xy[old] = (self._xy[old] * w[:, None] + means[hit]) / (w[:, None] + 1.0)
        self._weight[old] = np.minimum(self._weight[old] + 1, s.max_weight)
        self._last_seen[old] = stamp
        # new cells
        new = ~hit
        if new.any():
            n_new = int(new.sum())
            keys_all = np.concatenate([self._keys, keys[new]])
            order = np.argsort(keys_all, kind="stable")
            self._keys = keys_all[order]
            self._xy = np.concatenate([self._xy, means[new]])[order]
            self._weight = np.concatenate([self._weight, np.ones(n_new, np.int64)])[order]
            self._last_seen = np.concatenate([self._last_seen, np.full(n_new, stamp, np.int64)])[
                order
            ]
        if len(self._keys) > s.max_cells:
            keep = np.sort(np.argsort(-self._last_seen, kind="stable")[: s.max_cells])
            self._keys = self._keys[keep]
            self._xy = self._xy[keep]
            self._weight = self._weight[keep]
            self._last_seen = self._last_seen[keep]
        self._refresh()

    def _refresh(self) -> None:
        """Rebuild the k-d tree and the cell normals."""
        if len(self._keys) == 0:
            self._tree = None
            self._normals = np.zeros((0, 2))
            self._has_normal = np.zeros(0, dtype=bool)
            return
        self._tree = cKDTree(self._xy)
        self._normals, self._has_normal = line_normals(
            self._xy, self.settings.normal_radius, self.settings.max_flatness, self._tree
        )


def line_normals(
    xy: FloatArray, radius: float, max_flatness: float, tree: cKDTree | None = None
) -> tuple[FloatArray, BoolArray]:
    """Normals of 2D points (N,2) from a PCA of their neighbours within ``radius`` (m).

    Returns ``(normals (N,2) unit, sign arbitrary, zero where not ok; ok (N,) bool)``:
    ok where at least 3 neighbours lie on a line-like patch (smaller over larger
    eigenvalue of their covariance at most ``max_flatness``).
    """
    N = len(xy)
    if N == 0:
        return np.zeros((0, 2)), np.zeros(0, dtype=bool)
    tree = cKDTree(xy) if tree is None else tree
    k = min(_NORMAL_NEIGHBOURS, N)
    dist, idx = tree.query(xy, k=k, distance_upper_bound=radius)
    dist = dist.reshape(N, k)
    idx = idx.reshape(N, k)
    ok = np.isfinite(dist)
    n = ok.sum(axis=1)
    near = np.where(ok, idx, 0)
    # per coordinate (N,k), which numpy handles much faster than (N,k,2); the sums keep
    # the order of additions of the (N,k,2) form (sequential over k for the means)
    px = xy[:, 0][near]
    py = xy[:, 1][near]
    wx = px * ok
    wy = py * ok
    sx = np.zeros(N)
    sy = np.zeros(N)
    for j in range(k):
        sx += wx[:, j]
        sy += wy[:, j]
    dx = (px - (sx / n)[:, None]) * ok
    dy = (py - (sy / n)[:, None]) * ok
    cxx = (dx**2).sum(axis=1)
    cyy = (dy**2).sum(axis=1)
    cxy = (dx * dy).sum(axis=1)
    # eigenvalues of [[cxx, cxy], [cxy, cyy]]
    half_tr = 0.5 * (cxx + cyy)
    disc = np.sqrt(np.maximum(0.25 * (cxx - cyy) ** 2 + cxy**2, 0.0))
    lam_max = half_tr + disc
    lam_min = half_tr - disc
    # the line runs along the eigenvector of lam_max; the normal is perpendicular to it
    angle = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)
    normals = np.empty((N, 2))
    np.negative(np.sin(angle), out=normals[:, 0])
    np.cos(angle, out=normals[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        flat = np.where(lam_max > 0.0, lam_min / lam_max, 1.0)
    good = (n >= 3) & (flat <= max_flatness)
    return np.where(good[:, None], normals, 0.0), good
