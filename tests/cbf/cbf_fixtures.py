"""Synthetic object TSDFs and reference implementations for the cbf tests, and the test
bus's side of a cbf service process."""

from __future__ import annotations

import math
import subprocess

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from schemas.keys import CBF_GRID, OBJECTS, RESET, settings_topic, status_topic
from services.bus import Bus
from services.cbf.compose import CbfGridResult
from services.cbf.config import CbfSettings
from services.cbf.objects import CbfObject, grid_geometry, object_slope_bias
from services.cbf.surface import Z_TOLERANCE, ZERO_LEVEL_TOLERANCE, sample_surface
from services.foundation.grid_field import GridField
from tests.conftest import Procs
from tests.util import wait_for

F64 = npt.NDArray[np.float64]


def box_sdf(points: F64, center: F64, half: F64, heading: float) -> F64:
    """Exact signed distance (positive outside) of a box rotated by heading about z.

    points (..., 3) world; center (3,) box centre; half (3,) half extents.
    """
    c, s = math.cos(heading), math.sin(heading)
    d = points - center
    local = np.stack(
        [c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], axis=-1
    )
    q = np.abs(local) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    out: F64 = outside + inside
    return out


def box_tsdf(
    center_xy: tuple[float, float],
    half_xy: tuple[float, float],
    height: float = 0.8,
    *,
    object_id: int = 0,
    consistency: float = 1.0,
    stationarity: int = 1,
    heading: float = 0.0,
    voxel: float = 0.05,
    trunc: float = 0.3,
    pad: float = 0.35,
    z_bottom: float = 0.0,
    origin_offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
    observed_depth: float | None = None,
) -> CbfObject:
    """Truncated TSDF of a box standing on z = z_bottom, observed everywhere.

    The voxel lattice is ``k * voxel + origin_offset``; the grid covers the box's
    xy bounding circle plus ``pad``. With ``observed_depth`` set, voxels deeper than
    that inside the box are unobserved (weight 0), as a ray-cast TSDF would leave them.
    """
    r = math.hypot(*half_xy) + pad
    off = np.asarray(origin_offset, dtype=np.float64)
    lo = np.array([center_xy[0] - r, center_xy[1] - r, z_bottom - pad])
    hi = np.array([center_xy[0] + r, center_xy[1] + r, z_bottom + height + pad])
    k_lo = np.floor((lo - off) / voxel)
    k_hi = np.ceil((hi - off) / voxel)
    origin = k_lo * voxel + off
    n = (k_hi - k_lo).astype(int) + 1
    axes = [origin[i] + np.arange(n[i]) * voxel for i in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    center = np.array([center_xy[0], center_xy[1], z_bottom + height / 2])
    half = np.array([half_xy[0], half_xy[1], height / 2])
    sdf = box_sdf(pts, center, half, heading)
    weight = np.ones(sdf.shape, dtype=np.float32)
    if observed_depth is not None:
        weight[sdf < -observed_depth] = 0.0
    return CbfObject(
        id=object_id,
        stationarity=stationarity,
        consistency=consistency,
        origin=origin,
        voxel_size=voxel,
        distance=np.clip(sdf, -trunc, trunc).astype(np.float32),
        weight=weight,
    )


def reference_surface(
    obj: CbfObject, settings: CbfSettings, origin: F64, nx: int, ny: int
) -> npt.NDArray[np.bool_]:
    """Zero-level set of an object on the full grid, computed independently.

    Per band layer, scipy's map_coordinates (order 1) interpolates the weight-masked
    distance and the observed mask; their ratio is the observed-only bilinear value.
    Then |M| <= theta_zero or M < 0, then scipy's binary_fill_holes. Returns (ny, nx).
    """
    res = settings.resolution
    v = obj.voxel_size
    nvx, nvy, nvz = obj.distance.shape
    xs = origin[0] + np.arange(nx) * res
    ys = origin[1] + np.arange(ny) * res
    fx = (xs - obj.origin[0]) / v
    fy = (ys - obj.origin[1]) / v
    eps = 1e-6
    # a sample within eps of a voxel node sits on it (the core's tolerance for the float
    # noise of origin arithmetic): otherwise a 1e-11 bilinear weight on the next row
    # would decide whether an unobserved node's neighbour counts as observed
    fx = np.where(np.abs(fx - np.round(fx)) < eps, np.round(fx), fx)
    fy = np.where(np.abs(fy - np.round(fy)) < eps, np.round(fy), fy)
    in_x = (fx >= -eps) & (fx <= nvx - 1 + eps)
    in_y = (fy >= -eps) & (fy <= nvy - 1 + eps)
    FX, FY = np.meshgrid(np.clip(fx, 0, nvx - 1), np.clip(fy, 0, nvy - 1), indexing="xy")
    coords = [FX.ravel(), FY.ravel()]
    inside_ext = np.outer(in_y, in_x)
    mask = np.zeros((ny, nx), dtype=bool)
    for k in range(nvz):
        z = obj.origin[2] + k * v
        if not (z > Z_TOLERANCE and z <= settings.theta_z + Z_TOLERANCE):
            continue
        seen = (obj.weight[:, :, k] > 0).astype(np.float64)
        masked = seen * obj.distance[:, :, k]
        acc = ndimage.map_coordinates(masked, coords, order=1, mode="nearest").reshape(ny, nx)
        wsum = ndimage.map_coordinates(seen, coords, order=1, mode="nearest").reshape(ny, nx)
        observed = wsum > 1e-12
        val = np.divide(acc, wsum, out=np.zeros_like(acc), where=observed)
        near = np.abs(val) <= settings.theta_zero + ZERO_LEVEL_TOLERANCE
        mask |= inside_ext & observed & (near | (val < 0))
    filled: npt.NDArray[np.bool_] = ndimage.binary_fill_holes(mask)
    return filled


def brute_force_h(
    objects: list[CbfObject], settings: CbfSettings
) -> tuple[F64, list[tuple[int, F64]]]:
    """h by an explicit minimum over every zero-level cell of every object.

    Uses the core's own zero-level sets (sample_surface), so it checks the distance
    transform, the crops, the grouping and the combination. Returns h (ny, nx)
    float64 and per object (id, its term slope * dist - bias on the grid).
    """
    origin, nx, ny = grid_geometry(objects, settings)
    res = settings.resolution
    X, Y = np.meshgrid(origin[0] + np.arange(nx) * res, origin[1] + np.arange(ny) * res)
    cells = np.stack([X.ravel(), Y.ravel()], axis=1)
    h = np.full(nx * ny, settings.cutoff)
    terms = []
    for obj in objects:
        win = sample_surface(obj, settings, origin, nx, ny)
        term = np.full(nx * ny, np.inf)
        if win is not None:
            iy, ix = np.nonzero(win.mask)
            src = np.stack(
                [origin[0] + (ix + win.ix0) * res, origin[1] + (iy + win.iy0) * res], axis=1
            )
            slope, bias = object_slope_bias(obj, settings)
            for start in range(0, len(cells), 4096):
                chunk = cells[start : start + 4096]
                d = np.sqrt(((chunk[:, None, :] - src[None, :, :]) ** 2).sum(axis=2)).min(axis=1)
                term[start : start + 4096] = slope * d - bias
        h = np.minimum(h, term)
        terms.append((obj.id, term.reshape(ny, nx)))
    return h.reshape(ny, nx), terms


def field(result: CbfGridResult) -> GridField:
    """The sampler over a built grid."""
    return GridField(result.origin, result.resolution, result.h)


def crossing(
    f: GridField, start: tuple[float, float], direction: tuple[float, float], level: float
) -> float:
    """Distance from ``start`` along ``direction`` at which h first reaches ``level``."""
    u = np.asarray(direction, dtype=np.float64)
    u = u / np.linalg.norm(u)
    s = np.arange(0.0, 4.0, 0.001)
    pts = np.asarray(start)[None, :] + s[:, None] * u[None, :]
    h = f.value(pts)
    above = np.flatnonzero(h >= level - 1e-5)
    assert above.size, f"h never reaches {level} along {direction} from {start}"
    k = int(above[0])
    if k == 0:
        return 0.0
    h0, h1 = h[k - 1], h[k]
    return float(s[k - 1] + (level - h0) / (h1 - h0) * (s[k] - s[k - 1]))


class CbfOnTheBus:
    """The test bus's side of a cbf service process: what the service publishes (grids,
    its status) and what it listens to (libraries, settings updates, resets), declared
    before the process starts so that nothing it sends first is missed."""

    def __init__(self, test_bus: Bus) -> None:
        self.grids = test_bus.queue(CBF_GRID, maxlen=1000)
        self.status = test_bus.latest(status_topic("cbf"))
        self.libraries = test_bus.publisher(OBJECTS)
        self.updates = test_bus.publisher(settings_topic("cbf"))
        self.resets = test_bus.publisher(RESET)
        self._view = test_bus.liveliness()

    def start(self, procs: Procs, router: str, *sets: str) -> subprocess.Popen[bytes]:
        """Start the service on ``router`` (``sets``: its ``--set key=value`` items) and
        wait for its liveliness token."""
        proc = procs.service("cbf", router, *sets)
        wait_for(lambda: self._view.is_alive("cbf"), 20.0, "the cbf service's liveliness token")
        return proc
