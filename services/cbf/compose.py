"""Object library -> object-aware CBF grid (docs/math.md section 2), pure numpy/scipy.

Algorithm, for every object ``i`` with TSDF ``M_i`` (world frame, positive outside):

1. Sampling. The 2D grid lives on the global lattice ``x = k * resolution`` (so grids of
   successive libraries line up). At every cell centre inside the xy extent of the
   object's voxel grid, and for every voxel layer whose centre height satisfies
   ``0 < z <= theta_z``, ``M_i`` is interpolated bilinearly in xy from its *observed*
   voxels (weight > 0; the bilinear weights are renormalised over the observed corners;
   a sample with no observed corner is unobserved). Layers are the voxel layers
   themselves, so the trilinear interpolant is exact in z at every sample. (Where cell
   centres sit on voxel columns this is a plain gather; otherwise a cell whose
   corners decide the outcome, since the value is their convex combination, is not
   interpolated, and only the cells along the contour are.)
2. 2.5D band and zero-level set. ``A_i = min_z |M_i|`` over the observed samples of
   the band; the object's surface cells are ``A_i <= theta_zero`` (compared with a
   1 um tolerance for float32 rounding).
3. Inside. A cell whose band contains an observed negative distance is inside object
   ``i``; so is a cell enclosed (4-connected) by the object's own surface and inside
   cells. Both join the object's zero-level set. Without this a cell deep inside a large
   object, where ``|M|`` is the truncation distance, would look far from any surface and
   come out safe. With it ``h = -bias_i < 0`` everywhere inside, and distances seen
   from outside are unchanged (the outer band already encloses the interior).
4. Object-aware EDF. ``h_i(p) = slope_i * dist(p, S_i) - bias_i`` with the exact
   Euclidean distance between cell centres (``scipy.ndimage.distance_transform_edt``),
   where semantic mode uses ``slope_i = lambda_c E[v_i]`` and
   ``bias_i = [lambda_s (1 - s_i) + s_i] b`` and geometric mode ``slope_i = 1``,
   ``bias_i = b``. Objects sharing ``(slope, bias)`` share one transform. Each
   transform runs on a window: the group's surface bounding box grown by
   ``(cutoff + bias_i) / slope_i``, beyond which ``h_i >= cutoff`` anyway, so the
   crop changes nothing.
5. ``h = min(min_i h_i, cutoff)``; ``object_id`` is the object attaining the minimum
   where it is below the cutoff, -1 elsewhere.

Each object keeps all of its own surface cells. The paper takes the global TSDF
``min_i M_i`` before the absolute value; the two agree wherever objects do not
interpenetrate, and where they do the per-object form only adds surface cells (it is
never less safe; docs/math.md section 2, "Departures and choices").

Unobserved space: unobserved voxels are ignored. A cell that no object observes gets
no surface and ends up at ``cutoff`` unless it is near an observed surface. An object
seen from one side only is obstacle up to the depth its TSDF observed as negative;
deeper unobserved parts behind it count as inside only once they are enclosed by the
object's surface cells.

Grid extent: the xy extents of all voxel grids plus ``settings.margin`` on every side,
snapped outward to the lattice. An empty library gives a single cell at (0, 0) with
``h = cutoff``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from services.cbf.config import CbfSettings
from services.cbf.objects import (
    CbfObject,
    object_slope_bias,
    validate_library,
)
from services.cbf.surface import SurfaceWindow, sample_surface
from services.foundation.arrays import Float32Array, FloatArray, Int32Array


@dataclass(frozen=True, eq=False)
class CbfGridResult:
    """The CBF on a 2D grid; ``h[iy, ix]`` is at ``origin + (ix, iy) * resolution``."""

    origin: FloatArray
    """(2,) world-frame xy of the centre of cell [0, 0], m."""
    resolution: float
    """Cell size, m."""
    h: Float32Array
    """(ny, nx) CBF value, indexed [iy, ix]; < 0 unsafe, == cutoff far from everything."""
    object_id: Int32Array
    """(ny, nx) id of the object attaining the minimum, -1 where h is at the cutoff."""
    mode: Literal["semantic", "geometric"]
    """Which CBF this is (settings.mode)."""
    params: dict[str, float]
    """theta_z, theta_zero, cutoff, bias, lambda_c, lambda_s used for this grid."""

    @classmethod
    def of(
        cls, origin: FloatArray, h: FloatArray, object_id: Int32Array, settings: CbfSettings
    ) -> CbfGridResult:
        """The grid of ``h`` and ``object_id`` built with ``settings``.

        ``h`` float64 (ny, nx) is stored as float32; ``object_id`` as given (not copied).
        """
        return cls(
            origin=origin,
            resolution=settings.resolution,
            h=h.astype(np.float32),
            object_id=object_id,
            mode=settings.mode,
            params=grid_params(settings),
        )


@dataclass(frozen=True, eq=False)
class GroupField:
    """The term ``slope * dist - bias`` of one group of objects sharing (slope, bias).

    It is kept on the window ``[wy0:wy1, wx0:wx1]`` of the grid beyond which it is
    >= cutoff.
    """

    wy0: int
    wy1: int
    wx0: int
    wx1: int
    h: FloatArray
    """(wy1 - wy0, wx1 - wx0) the group's h_i."""
    ids: Int32Array | int
    """Object attaining it per cell, or the one id of a one-object group."""

    def on(
        self, box: tuple[int, int, int, int] | None
    ) -> tuple[tuple[slice, slice], tuple[slice, slice]] | None:
        """Its window cut to ``box`` = (y0, y1, x0, x1) of the grid (None: all of it).

        The (rows, cols) slices of the grid and of ``h``/``ids`` there; None when they do
        not meet.
        """
        y0, y1, x0, x1 = self.wy0, self.wy1, self.wx0, self.wx1
        if box is not None:
            y0, y1 = max(y0, box[0]), min(y1, box[1])
            x0, x1 = max(x0, box[2]), min(x1, box[3])
            if y0 >= y1 or x0 >= x1:
                return None
        grid = (slice(y0, y1), slice(x0, x1))
        return grid, (slice(y0 - self.wy0, y1 - self.wy0), slice(x0 - self.wx0, x1 - self.wx0))


Members = list[tuple[int, SurfaceWindow]]


def object_groups(
    objects: Sequence[CbfObject],
    windows: Sequence[SurfaceWindow | None],
    settings: CbfSettings,
) -> dict[tuple[float, float], Members]:
    """Objects with a zero-level set, grouped by (slope, bias) in library order."""
    groups: dict[tuple[float, float], Members] = {}
    for obj, win in zip(objects, windows, strict=True):
        if win is not None:
            groups.setdefault(object_slope_bias(obj, settings), []).append((obj.id, win))
    return groups


def squared_offsets(n: int, res: float) -> FloatArray:
    """(n,) ``(k * res) ** 2`` for k = 0 .. n - 1, in float64.

    k as float64, then * res, then squared: the terms ``distance_transform_edt`` sums for
    an offset of k cells.
    """
    a = np.arange(n, dtype=np.float64)
    a *= res
    a *= a
    return a


_distance_table: tuple[float, FloatArray] = (0.0, np.zeros((0, 0)))
"""(resolution, table): table[a, b] = ``sqrt((a res)^2 + (b res)^2)`` as
:func:`edt_from_features` computes it, for the largest offsets asked for so far."""


def distance_table(res: float, hh: int, ww: int) -> FloatArray:
    """The cell-offset distance table of ``res`` with at least (hh, ww) entries."""
    global _distance_table
    cached_res, table = _distance_table
    if cached_res != res or table.shape[0] < hh or table.shape[1] < ww:
        hh, ww = max(hh, table.shape[0]), max(ww, table.shape[1])
        sq = squared_offsets(max(hh, ww), res)
        table = np.sqrt(sq[:hh, None] + sq[None, :ww])
        _distance_table = (res, table)
    return table


def edt_from_features(ft: npt.NDArray[np.int32], res: float, out: FloatArray) -> FloatArray:
    """``distance_transform_edt``'s distances from its feature transform ``ft`` (2, H, W).

    Bit-identical to scipy's, which computes per cell ``sqrt((dy res)^2 + (dx res)^2)``
    in float64 from the offsets (dy, dx) to the feature; here that value is looked up by
    (|dy|, |dx|) in :func:`distance_table` (the same operations, done once per offset),
    without scipy's (2, H, W) float64 temporaries. Writes into ``out`` (H, W) float64.
    """
    hh, ww = ft.shape[1], ft.shape[2]
    table = distance_table(res, hh, ww)
    dy = ft[0] - np.arange(hh, dtype=np.intp)[:, None]
    np.abs(dy, out=dy)
    dy *= table.shape[1]
    dx = ft[1] - np.arange(ww, dtype=np.intp)[None, :]
    np.abs(dx, out=dx)
    dy += dx
    np.take(table.ravel(), dy, out=out)
    return out


Window = tuple[int, int, int, int]
"""(wy0, wy1, wx0, wx1): rows wy0:wy1, columns wx0:wx1 of the grid."""


@dataclass(frozen=True, eq=False)
class GroupDistance:
    """The distance (before slope and bias) from a group's zero-level set, on a window."""

    window: Window
    dist: FloatArray
    """(wy1 - wy0, wx1 - wx0) distance to the nearest zero-level cell of the group, m."""
    ids: Int32Array | int
    """Object owning that nearest cell, or the one id of a one-object group."""

    def contains(self, window: Window) -> bool:
        """True if ``window`` lies inside this one."""
        y0, y1, x0, x1 = self.window
        return y0 <= window[0] and window[1] <= y1 and x0 <= window[2] and window[3] <= x1


def group_window(
    slope: float, bias: float, members: Members, settings: CbfSettings, nx: int, ny: int
) -> Window:
    """The window of a group's term, beyond which ``slope * dist - bias >= cutoff``.

    The group's surface bounding box grown by that reach, clipped to the grid.
    """
    reach_cells = (
        math.inf if slope <= 0.0 else (settings.cutoff + bias) / slope / settings.resolution
    )
    pad = nx + ny if not reach_cells < nx + ny else math.ceil(reach_cells) + 1
    bx0 = min(w.ix0 for _, w in members)
    by0 = min(w.iy0 for _, w in members)
    bx1 = max(w.ix0 + w.mask.shape[1] for _, w in members)
    by1 = max(w.iy0 + w.mask.shape[0] for _, w in members)
    return max(by0 - pad, 0), min(by1 + pad, ny), max(bx0 - pad, 0), min(bx1 + pad, nx)


def group_distance(members: Members, window: Window, res: float) -> GroupDistance:
    """One distance transform of a group's zero-level set on ``window`` (step 4).

    The window must hold every member's zero-level set. scipy's feature transform picks
    the same nearest cell for a cell of any such window (its arithmetic is in offsets
    between cells, and no feature lies outside; tested), so the distances on a window
    inside ``window`` are a crop of these.
    """
    wy0, wy1, wx0, wx1 = window
    shape = (wy1 - wy0, wx1 - wx0)
    background = np.ones(shape, dtype=np.int8)  # 0 on the group's zero-level set
    owner = np.full(shape, -1, dtype=np.int32) if len(members) > 1 else None
    for oid, w in members:
        sl = (
            slice(w.iy0 - wy0, w.iy0 - wy0 + w.mask.shape[0]),
            slice(w.ix0 - wx0, w.ix0 - wx0 + w.mask.shape[1]),
        )
        if owner is not None:
            # first object of the library wins a cell two objects share
            owner[sl][w.mask & (background[sl] != 0)] = oid
        background[sl][w.mask] = 0
    ft = np.empty((2, *shape), dtype=np.int32)
    ndimage.distance_transform_edt(
        background, sampling=res, return_distances=False, return_indices=True, indices=ft
    )
    dist = edt_from_features(ft, res, np.empty(shape))
    if owner is None:
        ids: Int32Array | int = members[0][0]
    else:
        ids = owner.ravel().take(ft[0] * shape[1] + ft[1])
    return GroupDistance(window, dist, ids)


def term_field(d: GroupDistance, window: Window, slope: float, bias: float) -> GroupField:
    """The term ``slope * dist - bias`` on ``window`` (inside ``d``'s) from the distances."""
    wy0, wy1, wx0, wx1 = window
    src = (slice(wy0 - d.window[0], wy1 - d.window[0]), slice(wx0 - d.window[2], wx1 - d.window[2]))
    h = np.multiply(d.dist[src], slope)
    h -= bias
    ids = d.ids[src] if isinstance(d.ids, np.ndarray) else d.ids
    return GroupField(wy0, wy1, wx0, wx1, h, ids)


def group_field(
    slope: float, bias: float, members: Members, settings: CbfSettings, nx: int, ny: int
) -> GroupField:
    """One distance transform for a group (step 4 of the module docstring)."""
    window = group_window(slope, bias, members, settings, nx, ny)
    return term_field(group_distance(members, window, settings.resolution), window, slope, bias)


def apply_group(
    h: FloatArray,
    object_id: Int32Array | None,
    f: GroupField,
    box: tuple[int, int, int, int] | None = None,
    *,
    rank: tuple[Int32Array, int] | None = None,
    ties: bool = False,
) -> None:
    """Step 5 for one group: take its term where it is below the current minimum.

    Only on ``box`` = (y0, y1, x0, x1) of the grid, if given. ``object_id`` None: only h
    (and the rank) are written. ``rank = (win, q)``: also record the group's position q
    in the order where it wins (:class:`services.cbf.builder.GridBuilder`); with ``ties``
    it then also takes the cells where it equals the minimum and the group attaining it
    comes later in the order (inserting a group into a composed grid).
    """
    cut = f.on(box)
    if cut is None:
        return
    grid, src = cut
    h_i = f.h[src]
    h_win = h[grid]
    better = np.less(h_i, h_win)
    if rank is not None and ties:
        tie = np.equal(h_i, h_win)
        if tie.any():
            tie &= rank[0][grid] > rank[1]
            better |= tie
    np.copyto(h_win, h_i, where=better)
    if object_id is not None:
        np.copyto(
            object_id[grid],
            f.ids[src] if isinstance(f.ids, np.ndarray) else f.ids,
            where=better,
        )
    if rank is not None:
        np.copyto(rank[0][grid], rank[1], where=better)


def grid_params(settings: CbfSettings) -> dict[str, float]:
    """The parameters a grid was built with (CbfParams' fields; m and unitless)."""
    return {
        "theta_z": settings.theta_z,
        "theta_zero": settings.theta_zero,
        "cutoff": settings.cutoff,
        "bias": settings.bias,
        "lambda_c": settings.lambda_c,
        "lambda_s": settings.lambda_s,
    }


SampleSurface = Callable[[CbfObject, CbfSettings, FloatArray, int, int], SurfaceWindow | None]
"""Steps 1-3 for one object: its zero-level set on the grid ``(origin, nx, ny)``, or None."""
FieldOfGroup = Callable[[float, float, Members, CbfSettings, int, int], GroupField]
"""Step 4 for one (slope, bias) group on the grid's ``nx, ny``: its term on its window."""
ApplyGroup = Callable[[FloatArray, Int32Array, GroupField], None]
"""Step 5 for one group: take its term into ``h`` and ``object_id`` where it is lower."""


def compose_grid(
    objects: Sequence[CbfObject],
    settings: CbfSettings,
    sample: SampleSurface,
    field: FieldOfGroup,
    apply: ApplyGroup,
) -> CbfGridResult:
    """The CBF grid of a library with the given kernels of steps 1-3, 4 and 5.

    Validates the library first (raises :class:`CbfError`), then samples every object,
    groups them by (slope, bias) in library order and takes the minimum of the groups'
    terms, in that order, from ``h = cutoff``, ``object_id = -1``. :func:`build_grid` is
    this with the service's kernels; the kernels are parameters so that other
    implementations of them (a plain reference) compose exactly the same way.
    """
    origin, nx, ny = validate_library(objects, settings)
    h = np.full((ny, nx), settings.cutoff, dtype=np.float64)
    object_id = np.full((ny, nx), -1, dtype=np.int32)
    windows = [sample(obj, settings, origin, nx, ny) for obj in objects]
    for (slope, bias), members in object_groups(objects, windows, settings).items():
        apply(h, object_id, field(slope, bias, members, settings, nx, ny))
    return CbfGridResult.of(origin, h, object_id, settings)


def build_grid(objects: Sequence[CbfObject], settings: CbfSettings) -> CbfGridResult:
    """Build the CBF grid of a library (validates it first; raises :class:`CbfError`)."""
    return compose_grid(objects, settings, sample_surface, group_field, apply_group)
