"""Per-object TSDF on a world-aligned voxel grid that grows as the object is seen.

Layout (the ObjectLibrary/1 wire layout): voxel [ix, iy, iz] has its centre at
``origin + voxel_size * (ix, iy, iz)`` in the world frame; ``distance`` float32
(nx, ny, nz) is the signed distance in metres, positive outside (in front of the surface
as seen from the camera), clipped to [-truncation, truncation]; ``weight`` float32
(nx, ny, nz) counts the integrated observations, 0 = never observed. Every grid lies on
the global lattice ``voxel_size * Z^3``, so growing the grid only pads the arrays.

Two layers share the grid. The *live* layer (``distance``, ``weight``; exported) is the
running average of every observation, so the map follows the object. The *reference*
layer (``ref_distance``, ``ref_weight``) is what Delta is measured against: the object's
reconstruction as first seen (the seed paper: "l estimates the average TSDF change
between the initial reconstruction and subsequent measurements"). Only observations
that agreed with it (inliers) are fused into it, and a voxel of it stops changing once
it has ``freeze_weight`` observations or once it has been seen as free space (an
unchanged object never fills space that was seen empty). It still grows into space seen
for the first time, so new sides of an object are learnt, while a push spread over
several frames, each step small, adds up to the whole displacement.

Integration is projective: each voxel centre is projected into the depth image and
``sdf = depth(pixel) - z_voxel`` (along the optical axis). A voxel is updated

* when the pixel belongs to the object and ``sdf >= -truncation_behind``: the surface
  band and the free space in front. The band behind the surface is short (two voxels by
  default): a ray that crosses a corner of a box is inside it for less than the
  truncation distance, and voxels it marked as inside beyond the corner, later seen as
  free, would average into phantom surface;
* when the pixel shows anything at least ``truncation`` behind the voxel: observed free
  space around the object, which is what later shows that the object has moved. A
  return beyond ``depth_range`` counts as free space up to ``depth_range``; a pixel with
  no return (0) says nothing.

At depth discontinuities (pixels within one pixel of a depth jump or an instance
boundary, see :func:`depth_edges`) only the side in front of the surface is fused: a
voxel behind a silhouette edge is not known to be inside.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.foundation.arrays import BoolArray, Float32Array, FloatArray, IntArray

from .config import TsdfGeometry
from .edges import depth_edges
from .errors import MapperError
from .observation import FrameObservation

_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=np.int64)


@dataclass
class _SurfaceMemo:
    """Surface voxels of one band and layer, valid while version and arrays are the same."""

    version: int
    distance: Float32Array
    weight: Float32Array
    index: IntArray
    points: FloatArray | None = None

    def holds(self, version: int, distance: Float32Array, weight: Float32Array) -> bool:
        return version == self.version and distance is self.distance and weight is self.weight


class TsdfVolume:
    """Truncated signed distance field of one object (world frame, metres)."""

    def __init__(self, geometry: TsdfGeometry) -> None:
        if not 0.0 < geometry.truncation_behind <= geometry.truncation:
            raise MapperError(
                f"truncation_behind ({geometry.truncation_behind}) must be in (0, truncation]"
            )
        self.geometry = geometry
        self.voxel_size = geometry.voxel_size
        self.truncation = geometry.truncation
        self.truncation_behind = geometry.truncation_behind
        """Depth behind the measured surface that is still fused (as inside), metres."""
        self.max_weight = geometry.max_weight
        self.max_voxels = geometry.max_voxels
        self.freeze_weight = geometry.freeze_weight
        self.origin_index = np.zeros(3, dtype=np.int64)
        """Lattice index of voxel [0,0,0]; origin = voxel_size * origin_index."""
        self.distance: Float32Array = np.full((0, 0, 0), self.truncation, dtype=np.float32)
        self.weight: Float32Array = np.zeros((0, 0, 0), dtype=np.float32)
        self.ref_distance: Float32Array = np.full((0, 0, 0), self.truncation, dtype=np.float32)
        self.ref_weight: Float32Array = np.zeros((0, 0, 0), dtype=np.float32)
        self.version = 0
        """Incremented whenever integration or growth changes the arrays; with the arrays'
        identity it keys what is derived from them (surface voxels here, the export in the
        library). The arrays are changed only through these methods."""
        self._surface_memo: dict[tuple[float, bool], _SurfaceMemo] = {}

    # ------------------------------------------------------------------ geometry
    @property
    def origin(self) -> FloatArray:
        """World position of the centre of voxel [0,0,0], metres, (3,)."""
        return self.origin_index.astype(np.float64) * self.voxel_size

    @property
    def shape(self) -> tuple[int, int, int]:
        """(nx, ny, nz)."""
        nx, ny, nz = self.distance.shape
        return (nx, ny, nz)

    @property
    def nbytes(self) -> int:
        """Bytes held by the live and reference arrays."""
        return int(
            self.distance.nbytes
            + self.weight.nbytes
            + self.ref_distance.nbytes
            + self.ref_weight.nbytes
        )

    def voxel_centres(self, index: IntArray) -> FloatArray:
        """World centres (M,3) of voxels given by integer indices (M,3)."""
        return self.origin + self.voxel_size * index.astype(np.float64)

    def ensure_contains(self, lo: FloatArray, hi: FloatArray) -> None:
        """Grow the grid (padding with unobserved voxels) to cover the world box [lo, hi]."""
        lo_idx = np.floor(np.asarray(lo, dtype=np.float64) / self.voxel_size).astype(np.int64)
        hi_idx = np.ceil(np.asarray(hi, dtype=np.float64) / self.voxel_size).astype(np.int64)
        if self.distance.size == 0:
            new_lo, new_hi = lo_idx, hi_idx
        else:
            cur_hi = self.origin_index + np.array(self.shape, dtype=np.int64) - 1
            new_lo = np.minimum(self.origin_index, lo_idx)
            new_hi = np.maximum(cur_hi, hi_idx)
            if np.array_equal(new_lo, self.origin_index) and np.array_equal(new_hi, cur_hi):
                return
        new_shape = tuple(int(n) for n in (new_hi - new_lo + 1))
        n_voxels = int(np.prod(new_shape))
        if n_voxels > self.max_voxels:
            raise MapperError(
                f"tsdf grid would grow to {new_shape} = {n_voxels} voxels, above "
                f"max_voxels_per_object ({self.max_voxels})"
            )
        o = self.origin_index - new_lo
        nx, ny, nz = self.shape
        inner = (slice(o[0], o[0] + nx), slice(o[1], o[1] + ny), slice(o[2], o[2] + nz))

        def grown(old: Float32Array, fill: float) -> Float32Array:
            new = np.full(new_shape, fill, dtype=np.float32)
            if old.size:
                new[inner] = old
            return new

        self.distance = grown(self.distance, self.truncation)
        self.weight = grown(self.weight, 0.0)
        self.ref_distance = grown(self.ref_distance, self.truncation)
        self.ref_weight = grown(self.ref_weight, 0.0)
        self.origin_index = new_lo
        self.version += 1
        self._surface_memo.clear()

    # --------------------------------------------------------------- integration
    def integrate(
        self,
        frame: FrameObservation,
        instance_id: int,
        depth_range: float,
        edges: BoolArray | None = None,
        update_reference: bool = True,
    ) -> int:
        """Fuse one frame; the object is its pixels with ``instance == instance_id``.

        frame: its depth (float32 (H,W), metres, 0 = no return), instance mask (int32
        (H,W)), camera and T_world_camera (4,4) are read; depth_range: metres, a return
        beyond it counts as free space up to it; edges: bool (H,W) from
        :func:`depth_edges` of the frame (computed here when None; pass it when fusing
        one frame into several objects); update_reference: also fuse into the reference
        layer's voxels that are not yet frozen (False for an observation that disagrees
        with the reference). Returns the number of voxels updated.
        """
        if self.distance.size == 0:
            return 0
        if edges is None:
            edges = depth_edges(frame.depth, frame.instance)
        camera = frame.camera
        R = frame.T_world_camera[:3, :3]
        t = frame.T_world_camera[:3, 3]
        c0 = (self.origin - t) @ R
        step = self.voxel_size * R  # row a = camera-frame step of lattice axis a
        nx, ny, nz = self.shape
        ix = np.arange(nx, dtype=np.float64)[:, None, None]
        iy = np.arange(ny, dtype=np.float64)[None, :, None]
        iz = np.arange(nz, dtype=np.float64)[None, None, :]
        Z = (c0[2] + step[0, 2] * ix + step[1, 2] * iy + step[2, 2] * iz).ravel()
        in_front = (Z > 1e-3) & (depth_range + self.truncation >= Z)
        # camera x, y of every voxel summed in the same order as Z (a whole-grid
        # broadcast and a gather cost less than recovering (i, j, k) from ``front``)
        x = (c0[0] + step[0, 0] * ix + step[1, 0] * iy + step[2, 0] * iz).reshape(-1)
        y = (c0[1] + step[0, 1] * ix + step[1, 1] * iy + step[2, 1] * iz).reshape(-1)
        front: IntArray | None = None  # None: every voxel (the usual case, no gathers)
        z = Z
        if not in_front.all():
            front = np.flatnonzero(in_front)
            if front.size == 0:
                return 0
            z, x, y = Z[front], x[front], y[front]
        col = np.rint(camera.fx * x / z + camera.cx)
        row = np.rint(camera.fy * y / z + camera.cy)
        inside = (col >= 0) & (col < camera.width) & (row >= 0) & (row < camera.height)
        if not inside.any():
            return 0
        flat = np.flatnonzero(inside) if front is None else front[inside]
        z = z[inside]
        pix = row[inside].astype(np.int64) * camera.width + col[inside].astype(np.int64)
        d = frame.depth.ravel()[pix].astype(np.float64)
        own = frame.instance.ravel()[pix] == instance_id
        sdf = np.minimum(d, depth_range) - z
        in_range = (d > 0) & (d <= depth_range)
        behind_limit = np.where(edges.ravel()[pix], 0.0, -self.truncation_behind)
        surface = in_range & own & (sdf >= behind_limit)
        update = surface | ((d > 0) & (sdf > self.truncation))
        if not update.any():
            return 0
        flat = flat[update]
        sdf = np.clip(sdf[update], -self.truncation, self.truncation)
        _fuse_into(self.distance, self.weight, flat, sdf, self.max_weight)
        self.version += 1
        if not update_reference:
            return int(flat.size)
        ref_w = self.ref_weight.reshape(-1)
        ref_d = self.ref_distance.reshape(-1)
        seen_free = (ref_w[flat] > 0) & (ref_d[flat] >= self.truncation)
        open_ = (ref_w[flat] < self.freeze_weight) & ~seen_free
        _fuse_into(self.ref_distance, self.ref_weight, flat[open_], sdf[open_], np.inf)
        return int(flat.size)

    # ---------------------------------------------------------------- evaluation
    def layer(self, reference: bool) -> tuple[Float32Array, Float32Array]:
        """(distance, weight) of the reference or the live layer."""
        if reference:
            return self.ref_distance, self.ref_weight
        return self.distance, self.weight

    def evaluate(self, points: FloatArray, reference: bool = False) -> tuple[FloatArray, BoolArray]:
        """Trilinear TSDF at world points (N,3), metres, using observed corners only.

        Returns (distance (N,), observed (N,)): observed where the observed corners carry
        more than half of the trilinear weight; elsewhere distance is +truncation.
        ``reference`` selects the reference layer instead of the live one.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        n = pts.shape[0]
        out = np.full(n, self.truncation, dtype=np.float64)
        observed = np.zeros(n, dtype=bool)
        if self.distance.size == 0 or n == 0:
            return out, observed
        g = (pts - self.origin) / self.voxel_size
        base = np.floor(g).astype(np.int64)
        frac = g - base
        nx, ny, nz = self.shape
        # per axis and corner side (0: base, 1: base + 1): index in range, and the weight
        ok = [
            [(base[:, a] + c >= 0) & (base[:, a] + c < size) for c in (0, 1)]
            for a, size in enumerate((nx, ny, nz))
        ]
        lin = [[1.0 - frac[:, a], frac[:, a]] for a in range(3)]
        flat_x = [(base[:, 0] + c) * (ny * nz) for c in (0, 1)]
        flat_y = [(base[:, 1] + c) * nz for c in (0, 1)]
        flat_z = [base[:, 2] + c for c in (0, 1)]
        num = np.zeros(n)
        den = np.zeros(n)
        dist, wgt = self.layer(reference)
        dist_flat = dist.reshape(-1)
        wgt_flat = wgt.reshape(-1)
        for i, j, k in _CORNERS:
            ok_c = ok[0][i] & ok[1][j] & ok[2][k]
            flat = np.where(ok_c, flat_x[i] + flat_y[j] + flat_z[k], 0)
            # same product order as np.prod over the axes: (x * y) * z
            coef = lin[0][i] * lin[1][j] * lin[2][k]
            use = ok_c & (wgt_flat[flat] > 0)
            c = np.where(use, coef, 0.0)
            num += c * dist_flat[flat]
            den += c
        observed = den > 0.5
        out[observed] = num[observed] / den[observed]
        return out, observed

    def surface_index(self, band: float | None = None, reference: bool = False) -> IntArray:
        """Integer indices (M,3) of the surface voxels.

        Surface: observed and |distance| < band (default: one voxel, i.e. about two voxel layers
        around the zero crossing).
        Read-only; the same array is returned until the TSDF changes.
        """
        return self._surface(band, reference, with_points=False)[0]

    def surface_points(self, band: float | None = None, reference: bool = False) -> FloatArray:
        """World centres (M,3) of the surface voxels (see :meth:`surface_index`), metres.

        Read-only; the same array is returned until the TSDF changes.
        """
        points = self._surface(band, reference, with_points=True)[1]
        assert points is not None
        return points

    def _surface(
        self, band: float | None, reference: bool, with_points: bool
    ) -> tuple[IntArray, FloatArray | None]:
        """(surface_index, surface_points if asked for), memoised per band and layer."""
        limit = self.voxel_size if band is None else band
        dist, wgt = self.layer(reference)
        key = (float(limit), reference)
        memo = self._surface_memo.get(key)
        if memo is None or not memo.holds(self.version, dist, wgt):
            mask = np.abs(dist) < limit
            mask &= wgt > 0
            # flatnonzero + unravel_index: np.argwhere's rows in a third of the time, and
            # its layout (the transpose of (3, M)), so that sums over them round the same
            index: IntArray = np.transpose(np.unravel_index(np.flatnonzero(mask), mask.shape))
            index = index.astype(np.int64)
            index.setflags(write=False)
            memo = _SurfaceMemo(self.version, dist, wgt, index)
            self._surface_memo[key] = memo
        if with_points and memo.points is None:
            memo.points = self.voxel_centres(memo.index)
            memo.points.setflags(write=False)
        return memo.index, memo.points

    def observed_count(self) -> int:
        """Number of voxels with weight > 0."""
        return int(np.count_nonzero(self.weight))

    # ------------------------------------------------------------------ transfer
    def copy(self) -> TsdfVolume:
        """A deep copy."""
        other = TsdfVolume(self.geometry)
        other.origin_index = self.origin_index.copy()
        other.distance = self.distance.copy()
        other.weight = self.weight.copy()
        other.ref_distance = self.ref_distance.copy()
        other.ref_weight = self.ref_weight.copy()
        return other

    @classmethod
    def from_arrays(
        cls,
        geometry: TsdfGeometry,
        origin_index: IntArray,
        distance: Float32Array,
        weight: Float32Array,
        ref_distance: Float32Array | None = None,
        ref_weight: Float32Array | None = None,
    ) -> TsdfVolume:
        """Rebuild a volume from its arrays (as in a snapshot).

        The reference layer defaults to a copy of the live one.
        """
        distance = np.asarray(distance, dtype=np.float32)
        weight = np.asarray(weight, dtype=np.float32)
        ref_d = distance if ref_distance is None else np.asarray(ref_distance, np.float32)
        ref_w = weight if ref_weight is None else np.asarray(ref_weight, np.float32)
        origin_index = np.asarray(origin_index, dtype=np.int64).reshape(-1)
        shapes = {distance.shape, weight.shape, ref_d.shape, ref_w.shape}
        if distance.ndim != 3 or len(shapes) != 1 or origin_index.shape != (3,):
            raise MapperError(
                f"tsdf arrays inconsistent: distance {distance.shape}, weight {weight.shape}, "
                f"ref_distance {ref_d.shape}, ref_weight {ref_w.shape}, "
                f"origin_index {origin_index.shape}"
            )
        tsdf = cls(geometry)
        tsdf.origin_index = origin_index.copy()
        tsdf.distance = distance.copy()
        tsdf.weight = weight.copy()
        tsdf.ref_distance = ref_d.copy()
        tsdf.ref_weight = ref_w.copy()
        return tsdf


def _fuse_into(
    distance: Float32Array, weight: Float32Array, flat: IntArray, sdf: FloatArray, max_weight: float
) -> None:
    """Running weighted average of ``sdf`` into the voxels ``flat`` (raveled indices)."""
    dist = distance.reshape(-1)
    wgt = weight.reshape(-1)
    w_old = wgt[flat].astype(np.float64)
    dist[flat] = ((dist[flat] * w_old + sdf) / (w_old + 1.0)).astype(np.float32)
    wgt[flat] = np.minimum(w_old + 1.0, max_weight).astype(np.float32)
