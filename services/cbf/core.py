"""Object library -> object-aware CBF grid (MATH.md section 2), pure numpy/scipy.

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

Each object keeps all of its own surface cells. MATH.md takes the global TSDF
``min_i M_i`` before the absolute value; the two agree wherever objects do not
interpenetrate, and where they do the per-object form only adds surface cells (it is
never less safe).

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
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from services.cbf.config import CbfSettings
from services.cbf.errors import CbfError

__all__ = [
    "CbfError",
    "CbfGridResult",
    "GridBuilder",
    "ObjectTsdf",
    "SurfaceWindow",
    "build_grid",
    "grid_geometry",
    "object_slope_bias",
    "sample_surface",
    "validate_library",
]

F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
I32 = npt.NDArray[np.int32]
BoolArr = npt.NDArray[np.bool_]

_SNAP = 1e-6  # fractional-index tolerance: a sample this close to a node sits on it
ZERO_LEVEL_TOLERANCE = 1e-6
"""m: ``|M| <= theta_zero + 1 um`` is surface, so a stored float32 distance of exactly
theta_zero (0.15 rounds to 0.15000000596) still counts, as the math intends."""
Z_TOLERANCE = 1e-6
"""m: a voxel layer is in the band if its centre height is in (1 um, theta_z + 1 um], so
float rounding of ``origin_z + k * voxel_size`` cannot move a layer at 0 or theta_z."""


@dataclass(frozen=True, eq=False)
class ObjectTsdf:
    """One mapped object as the CBF needs it (world frame, SI units)."""

    id: int
    """Object id, stable while the object lives; unique within a library."""
    stationarity: int
    """Stationarity class s: 1 likely-static, 0 likely-dynamic."""
    consistency: float
    """Consistency estimate E[v] in [0, 1]."""
    origin: F64
    """(3,) world-frame centre of voxel [0, 0, 0], m."""
    voxel_size: float
    """Voxel edge length, m."""
    distance: F32
    """(nx, ny, nz) signed distance indexed [ix, iy, iz], m, positive outside."""
    weight: F32
    """(nx, ny, nz) integration weight, 0 = unobserved."""


@dataclass(frozen=True, eq=False)
class CbfGridResult:
    """The CBF on a 2D grid; ``h[iy, ix]`` is at ``origin + (ix, iy) * resolution``."""

    origin: F64
    """(2,) world-frame xy of the centre of cell [0, 0], m."""
    resolution: float
    """Cell size, m."""
    h: F32
    """(ny, nx) CBF value, indexed [iy, ix]; < 0 unsafe, == cutoff far from everything."""
    object_id: I32
    """(ny, nx) id of the object attaining the minimum, -1 where h is at the cutoff."""
    mode: Literal["semantic", "geometric"]
    """Which CBF this is (settings.mode)."""
    params: dict[str, float]
    """theta_z, theta_zero, cutoff, bias, lambda_c, lambda_s used for this grid."""


@dataclass(frozen=True, eq=False)
class SurfaceWindow:
    """An object's zero-level set (surface and inside cells) on a window of the grid."""

    ix0: int
    """Grid column of mask[:, 0]."""
    iy0: int
    """Grid row of mask[0, :]."""
    mask: BoolArr
    """(my, mx) True where the cell belongs to the object's zero-level set."""


def object_slope_bias(obj: ObjectTsdf, settings: CbfSettings) -> tuple[float, float]:
    """Slope and bias of one object's term ``slope * dist - bias`` (MATH.md 2.4)."""
    if settings.mode == "geometric":
        return 1.0, settings.bias
    s = float(obj.stationarity)
    return (
        settings.lambda_c * float(obj.consistency),
        (settings.lambda_s * (1.0 - s) + s) * settings.bias,
    )


def _xy_extent(obj: ObjectTsdf) -> tuple[float, float, float, float]:
    nx, ny = obj.distance.shape[0], obj.distance.shape[1]
    x0, y0 = float(obj.origin[0]), float(obj.origin[1])
    v = float(obj.voxel_size)
    return x0, x0 + (nx - 1) * v, y0, y0 + (ny - 1) * v


def grid_geometry(objects: Sequence[ObjectTsdf], settings: CbfSettings) -> tuple[F64, int, int]:
    """Grid ``(origin (2,), nx, ny)`` covering every voxel grid plus the margin.

    The origin is a multiple of the resolution. Assumes a validated library.
    """
    res = settings.resolution
    if not objects:
        return np.zeros(2), 1, 1
    ext = np.array([_xy_extent(o) for o in objects])
    lo = np.array([ext[:, 0].min(), ext[:, 2].min()]) - settings.margin
    hi = np.array([ext[:, 1].max(), ext[:, 3].max()]) + settings.margin
    k_lo = np.floor(lo / res + _SNAP)
    k_hi = np.ceil(hi / res - _SNAP)
    n = (k_hi - k_lo).astype(np.int64) + 1
    return k_lo * res, int(n[0]), int(n[1])


def validate_library(objects: Sequence[ObjectTsdf], settings: CbfSettings) -> None:
    """Reject a library the CBF cannot use; raise :class:`CbfError` naming object and field.

    Checks: unique ids; stationarity in {0, 1}; consistency finite in [0, 1]; origin a
    finite (3,) vector; voxel size finite in (0, max_voxel_size]; distance and weight
    3-D arrays of the same shape with at least one voxel and at most
    max_object_voxels; no NaN/inf distance; weights finite and >= 0; the resulting
    2D grid at most max_cells cells.
    """
    seen: dict[int, int] = {}
    for k, obj in enumerate(objects):
        if obj.id in seen:
            raise CbfError(f"objects[{k}] (id {obj.id}): id duplicates objects[{seen[obj.id]}].id")
        seen[obj.id] = k
        _validate_object(k, obj, settings)
    _check_extent(objects, settings)


def _validate_object(k: int, obj: ObjectTsdf, settings: CbfSettings) -> None:
    """The checks of :func:`validate_library` on one object (``k`` its index)."""
    where = f"objects[{k}] (id {obj.id})"
    if obj.stationarity not in (0, 1):
        raise CbfError(f"{where}: stationarity must be 0 or 1, got {obj.stationarity!r}")
    c = float(obj.consistency)
    if not (math.isfinite(c) and 0.0 <= c <= 1.0):
        raise CbfError(f"{where}: consistency must be in [0, 1], got {obj.consistency!r}")
    origin = np.asarray(obj.origin)
    if origin.shape != (3,) or not np.all(np.isfinite(origin)):
        raise CbfError(f"{where}: origin must be a finite (3,) vector, got {origin!r}")
    v = float(obj.voxel_size)
    if not (math.isfinite(v) and 0.0 < v <= settings.max_voxel_size):
        raise CbfError(
            f"{where}: voxel_size must be in (0, {settings.max_voxel_size}] m, "
            f"got {obj.voxel_size!r}"
        )
    d, w = np.asarray(obj.distance), np.asarray(obj.weight)
    if d.ndim != 3:
        raise CbfError(f"{where}: distance must be 3-D (nx, ny, nz), got shape {d.shape}")
    if w.shape != d.shape:
        raise CbfError(f"{where}: weight shape {w.shape} does not match distance shape {d.shape}")
    if d.size == 0:
        raise CbfError(f"{where}: distance is empty, shape {d.shape}")
    if d.size > settings.max_object_voxels:
        raise CbfError(
            f"{where}: distance has {d.size} voxels, more than max_object_voxels="
            f"{settings.max_object_voxels}"
        )
    if not (np.issubdtype(d.dtype, np.floating) and np.issubdtype(w.dtype, np.floating)):
        raise CbfError(
            f"{where}: distance and weight must be floating point, got {d.dtype} and {w.dtype}"
        )
    if not np.all(np.isfinite(d)):
        raise CbfError(f"{where}: distance contains NaN or inf")
    if not (np.all(np.isfinite(w)) and np.all(w >= 0)):
        raise CbfError(f"{where}: weight must be finite and >= 0")


def _check_extent(objects: Sequence[ObjectTsdf], settings: CbfSettings) -> None:
    _, nx, ny = grid_geometry(objects, settings)
    if nx * ny > settings.max_cells:
        raise CbfError(
            f"grid extent: library spans {nx} x {ny} = {nx * ny} cells, more than "
            f"max_cells={settings.max_cells}"
        )


def _axis_samples(
    grid_o: float, res: float, n_grid: int, vox_o: float, v: float, n_vox: int
) -> tuple[int, npt.NDArray[np.intp], npt.NDArray[np.intp], F64] | None:
    """Grid cells inside the voxel extent on one axis and their bilinear stencil."""
    lo = math.ceil((vox_o - grid_o) / res - _SNAP)
    hi = math.floor((vox_o + (n_vox - 1) * v - grid_o) / res + _SNAP)
    lo, hi = max(lo, 0), min(hi, n_grid - 1)
    if hi < lo:
        return None
    f = (grid_o + np.arange(lo, hi + 1) * res - vox_o) / v
    f_round = np.round(f)
    f = np.clip(np.where(np.abs(f - f_round) < _SNAP, f_round, f), 0.0, n_vox - 1)
    i0 = np.minimum(np.floor(f).astype(np.intp), max(n_vox - 2, 0))
    t = f - i0
    i1 = np.minimum(i0 + 1, n_vox - 1)
    return lo, i0, i1, t


def _fill_enclosed(mask: BoolArr) -> BoolArr:
    """``mask`` plus every cell 4-connected-enclosed by it (not reachable from outside)."""
    padded = np.pad(~mask, 1, constant_values=True)
    labels, _ = ndimage.label(padded)
    outside: BoolArr = np.asarray(labels == labels[0, 0], dtype=bool)
    filled: BoolArr = mask | ~outside[1:-1, 1:-1]
    return filled


def _bilinear_zero_level(
    dist: F32,
    seen: BoolArr,
    stencil_x: tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], F64],
    stencil_y: tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], F64],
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


def sample_surface(
    obj: ObjectTsdf, settings: CbfSettings, origin: F64, nx: int, ny: int
) -> SurfaceWindow | None:
    """The object's zero-level set (steps 1-3 of the module docstring) on the grid.

    ``origin`` (2,) and ``nx, ny`` describe the grid (see :func:`grid_geometry`).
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
    sx = _axis_samples(float(origin[0]), res, nx, ox, v, nvx)
    sy = _axis_samples(float(origin[1]), res, ny, oy, v, nvy)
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
        zero_level = _bilinear_zero_level(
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
    return SurfaceWindow(ix0=ix0 + int(cols[0]), iy0=iy0 + int(rows[0]), mask=_fill_enclosed(mask))


@dataclass(frozen=True, eq=False)
class GroupField:
    """The term ``slope * dist - bias`` of one group of objects sharing (slope, bias), on
    the window ``[wy0:wy1, wx0:wx1]`` of the grid beyond which it is >= cutoff.
    """

    wy0: int
    wy1: int
    wx0: int
    wx1: int
    h: F64
    """(wy1 - wy0, wx1 - wx0) the group's h_i."""
    ids: I32 | int
    """Object attaining it per cell, or the one id of a one-object group."""


Members = list[tuple[int, SurfaceWindow]]


def _groups(
    objects: Sequence[ObjectTsdf],
    windows: Sequence[SurfaceWindow | None],
    settings: CbfSettings,
) -> dict[tuple[float, float], Members]:
    """Objects with a zero-level set, grouped by (slope, bias) in library order."""
    groups: dict[tuple[float, float], Members] = {}
    for obj, win in zip(objects, windows, strict=True):
        if win is not None:
            groups.setdefault(object_slope_bias(obj, settings), []).append((obj.id, win))
    return groups


def group_field(
    slope: float, bias: float, members: Members, settings: CbfSettings, nx: int, ny: int
) -> GroupField:
    """One distance transform for a group (step 4 of the module docstring)."""
    res, cutoff = settings.resolution, settings.cutoff
    # cells further than reach from the group's surface have h_i >= cutoff
    reach_cells = math.inf if slope <= 0.0 else (cutoff + bias) / slope / res
    pad = nx + ny if not reach_cells < nx + ny else math.ceil(reach_cells) + 1
    bx0 = min(w.ix0 for _, w in members)
    by0 = min(w.iy0 for _, w in members)
    bx1 = max(w.ix0 + w.mask.shape[1] for _, w in members)
    by1 = max(w.iy0 + w.mask.shape[0] for _, w in members)
    wx0, wy0 = max(bx0 - pad, 0), max(by0 - pad, 0)
    wx1, wy1 = min(bx1 + pad, nx), min(by1 + pad, ny)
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
        ids: I32 | int = members[0][0]
    else:
        dist, (niy, nix) = ndimage.distance_transform_edt(
            ~surface, sampling=res, return_indices=True
        )
        ids = owner[niy, nix]
    return GroupField(wy0, wy1, wx0, wx1, slope * dist - bias, ids)


def _apply(
    h: F64, object_id: I32, f: GroupField, box: tuple[int, int, int, int] | None = None
) -> None:
    """Step 5 for one group: take its term where it is below the current minimum (on
    ``box`` = (y0, y1, x0, x1) of the grid only, if given).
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


def _params(settings: CbfSettings) -> dict[str, float]:
    return {
        "theta_z": settings.theta_z,
        "theta_zero": settings.theta_zero,
        "cutoff": settings.cutoff,
        "bias": settings.bias,
        "lambda_c": settings.lambda_c,
        "lambda_s": settings.lambda_s,
    }


def build_grid(objects: Sequence[ObjectTsdf], settings: CbfSettings) -> CbfGridResult:
    """Build the CBF grid of a library (validates it first; raises :class:`CbfError`)."""
    validate_library(objects, settings)
    origin, nx, ny = grid_geometry(objects, settings)
    h = np.full((ny, nx), settings.cutoff, dtype=np.float64)
    object_id = np.full((ny, nx), -1, dtype=np.int32)
    windows = [sample_surface(obj, settings, origin, nx, ny) for obj in objects]
    for (slope, bias), members in _groups(objects, windows, settings).items():
        _apply(h, object_id, group_field(slope, bias, members, settings, nx, ny))
    return CbfGridResult(
        origin=origin,
        resolution=settings.resolution,
        h=h.astype(np.float32),
        object_id=object_id,
        mode=settings.mode,
        params=_params(settings),
    )


def _same_array(a: npt.NDArray[np.generic], b: npt.NDArray[np.generic]) -> bool:
    return a is b or (a.shape == b.shape and a.dtype == b.dtype and bool(np.array_equal(a, b)))


@dataclass(eq=False)
class _Seen:
    """What the builder remembers of one object: its inputs and its zero-level set."""

    obj: ObjectTsdf
    window: SurfaceWindow | None

    def same_geometry(self, obj: ObjectTsdf) -> bool:
        """Same TSDF (values and weights), voxel size and origin: same window."""
        o = self.obj
        return (
            o.voxel_size == obj.voxel_size
            and _same_array(np.asarray(o.origin), np.asarray(obj.origin))
            and _same_array(o.distance, obj.distance)
            and _same_array(o.weight, obj.weight)
        )

    def same(self, obj: ObjectTsdf) -> bool:
        """Same everything the grid depends on (so it passed validation before)."""
        o = self.obj
        return (
            o.stationarity == obj.stationarity
            and o.consistency == obj.consistency
            and self.same_geometry(obj)
        )


class GridBuilder:
    """:func:`build_grid` that remembers the last library: an object whose TSDF, pose
    (origin), class (stationarity) and E[v] are unchanged keeps its zero-level set, a
    group whose members are unchanged keeps its distance transform, and only the cells
    within the windows of groups that changed are composed again (the final minimum is
    per cell, so elsewhere it cannot change). The result is bit-identical to
    :func:`build_grid` (tested on random sequences of changes); a change of settings or
    of the grid's extent starts from scratch.

    Counters of the last build: ``rebuilt`` / ``reused`` objects (sampled again or not)
    and ``transforms`` (distance transforms run).
    """

    def __init__(self) -> None:
        self._seen: dict[int, _Seen] = {}
        self._fields: list[tuple[tuple[float, float], Members, GroupField]] = []
        self._key: tuple[object, ...] | None = None
        self._h: F64 | None = None
        self._ids: I32 | None = None
        self.rebuilt = self.reused = self.transforms = 0

    def build(self, objects: Sequence[ObjectTsdf], settings: CbfSettings) -> CbfGridResult:
        """The grid of ``objects``; raises :class:`CbfError` like :func:`build_grid`."""
        same_settings = self._key is not None and self._key[0] == settings
        seen_ids: dict[int, int] = {}
        for k, obj in enumerate(objects):
            if obj.id in seen_ids:
                raise CbfError(
                    f"objects[{k}] (id {obj.id}): id duplicates objects[{seen_ids[obj.id]}].id"
                )
            seen_ids[obj.id] = k
            prev = self._seen.get(obj.id)
            if prev is None or not same_settings or not prev.same(obj):
                _validate_object(k, obj, settings)
        _check_extent(objects, settings)
        origin, nx, ny = grid_geometry(objects, settings)
        key = (settings, float(origin[0]), float(origin[1]), nx, ny)
        if not same_settings or key[1:] != (self._key or ())[1:]:
            self._seen.clear()
            self._fields = []
            self._h = self._ids = None
        self.rebuilt = self.reused = self.transforms = 0

        windows: list[SurfaceWindow | None] = []
        seen: dict[int, _Seen] = {}
        for obj in objects:
            prev = self._seen.get(obj.id)
            if prev is not None and prev.same_geometry(obj):
                win = prev.window
                self.reused += 1
            else:
                win = sample_surface(obj, settings, origin, nx, ny)
                self.rebuilt += 1
            windows.append(win)
            seen[obj.id] = _Seen(obj, win)
        self._seen = seen

        fields: list[tuple[tuple[float, float], Members, GroupField]] = []
        old = list(self._fields)
        for sb, members in _groups(objects, windows, settings).items():
            field = None
            for i, (osb, omembers, ofield) in enumerate(old):
                if (
                    osb == sb
                    and len(omembers) == len(members)
                    and all(
                        a[0] == b[0] and a[1] is b[1]
                        for a, b in zip(omembers, members, strict=True)
                    )
                ):
                    field = ofield
                    del old[i]
                    break
            if field is None:
                field = group_field(sb[0], sb[1], members, settings, nx, ny)
                self.transforms += 1
            fields.append((sb, members, field))
        self._compose(fields, settings, nx, ny)
        self._fields = fields
        self._key = key
        assert self._h is not None and self._ids is not None
        return CbfGridResult(
            origin=origin,
            resolution=settings.resolution,
            h=self._h.astype(np.float32),
            object_id=self._ids.copy(),
            mode=settings.mode,
            params=_params(settings),
        )

    def _compose(
        self,
        fields: list[tuple[tuple[float, float], Members, GroupField]],
        settings: CbfSettings,
        nx: int,
        ny: int,
    ) -> None:
        new = [f for _, _, f in fields]
        before = [f for _, _, f in self._fields]
        kept_now = [f for f in new if any(f is b for b in before)]
        kept_before = [b for b in before if any(b is f for f in new)]
        if self._h is None or self._ids is None or kept_now != kept_before:
            # first grid, or the kept groups changed order (a tie could go the other way)
            self._h = np.full((ny, nx), settings.cutoff, dtype=np.float64)
            self._ids = np.full((ny, nx), -1, dtype=np.int32)
            for f in new:
                _apply(self._h, self._ids, f)
            return
        dirty = [f for f in new if not any(f is b for b in before)]
        dirty += [b for b in before if not any(b is f for f in new)]
        boxes: list[tuple[int, int, int, int]] = []
        for d in dirty:  # overlapping windows are composed once, as their bounding box
            box = (d.wy0, d.wy1, d.wx0, d.wx1)
            for i, b in enumerate(boxes):
                if box[0] < b[1] and b[0] < box[1] and box[2] < b[3] and b[2] < box[3]:
                    boxes[i] = (
                        min(b[0], box[0]),
                        max(b[1], box[1]),
                        min(b[2], box[2]),
                        max(b[3], box[3]),
                    )
                    break
            else:
                boxes.append(box)
        for box in boxes:  # compose every cell of the box again, all groups in order
            _compose_box(self._h, self._ids, new, box, settings.cutoff)


def _compose_box(
    h: F64,
    object_id: I32,
    fields: Sequence[GroupField],
    box: tuple[int, int, int, int],
    cutoff: float,
) -> None:
    """Steps 5 of every group, in order, on ``box`` = (y0, y1, x0, x1) of the grid, in one
    go: the first of (cutoff, group 1, group 2, ...) attaining the per-cell minimum is
    what applying the groups one after another with a strict ``<`` keeps.
    """
    y0, y1, x0, x1 = box
    shape = (y1 - y0, x1 - x0)
    inside = [f for f in fields if f.wy0 < y1 and y0 < f.wy1 and f.wx0 < x1 and x0 < f.wx1]
    vals = np.full((len(inside) + 1, *shape), np.inf)
    ids = np.full(vals.shape, -1, dtype=np.int32)
    vals[0] = cutoff
    for k, f in enumerate(inside, start=1):
        fy0, fy1 = max(f.wy0, y0), min(f.wy1, y1)
        fx0, fx1 = max(f.wx0, x0), min(f.wx1, x1)
        src = (slice(fy0 - f.wy0, fy1 - f.wy0), slice(fx0 - f.wx0, fx1 - f.wx0))
        dst = (k, slice(fy0 - y0, fy1 - y0), slice(fx0 - x0, fx1 - x0))
        vals[dst] = f.h[src]
        ids[dst] = f.ids[src] if isinstance(f.ids, np.ndarray) else f.ids
    win = np.argmin(vals, axis=0)[None]
    h[y0:y1, x0:x1] = np.take_along_axis(vals, win, axis=0)[0]
    object_id[y0:y1, x0:x1] = np.take_along_axis(ids, win, axis=0)[0]
