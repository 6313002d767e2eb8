"""CBF grid -> 2D cost map for the global planner (pure numpy).

The CBF h (docs/math.md section 2) is evaluated at the robot's *centre*: its zero contour lies
``theta_zero + bias_i / slope_i`` from an object's surface (0.40 m for a consistent
likely-static object, 0.65 m for a likely-dynamic one), more than the robot's 0.25 m
radius. So the robot's footprint is already inside ``h <= 0`` and the planner needs no
extra inflation: a cell is blocked where ``h <= block_h``.

Inside the cautious band (``0 < h < cutoff``) the cost density rises as h falls,
``1 + band_weight * ((cutoff - h) / cutoff) ** band_power``; since the object-aware h is
lower at the same distance from a likely-dynamic or inconsistent object, the path keeps
more room from those. Free space (``h = cutoff``) costs 1.

Unobserved space. The CBF grid gives ``h = cutoff`` to every cell that no object observes
(see ``services.cbf.compose``): inside the grid, unobserved and observed-free look the same,
and the library cannot tell them apart either, since the mapper keeps TSDFs only around
objects and no free-space map exists in the contract. What the map certainly says nothing
about is everything outside the grid (which covers every object's voxel grid plus the
CBF margin); those cells cost ``unobserved_cost`` (1 = optimistic, the default). The
planner therefore reads the grid only.

Resolution. The search runs on cells of ``settings.resolution`` (a whole multiple of the
grid's cell): each planning cell takes the smallest h of the grid cells it covers, so a
cell is blocked if any part of it is.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from services.foundation.arrays import FloatArray
from services.planner.config import PlannerSettings
from services.planner.errors import PlannerError


@dataclass(frozen=True)
class Penalty:
    """A disk of extra cost density (e.g. where the robot got stuck), world frame."""

    x: float
    """Centre x, m."""
    y: float
    """Centre y, m."""
    radius: float
    """m."""
    cost: float
    """Added cost density."""


@dataclass(frozen=True, eq=False)
class CostMap:
    """Cost density on a planning lattice; ``density[iy, ix]`` at origin + (ix, iy) * res."""

    origin: FloatArray
    """(2,) world position of the centre of cell [0, 0], m."""
    resolution: float
    """Cell size, m."""
    density: FloatArray
    """(ny, nx) cost density >= 1, +inf where blocked."""
    unobserved_cost: float
    """Density assumed outside the window."""

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) of the window."""
        return (int(self.density.shape[0]), int(self.density.shape[1]))

    def cell(self, xy: Sequence[float] | FloatArray) -> tuple[int, int]:
        """(iy, ix) of the cell containing world point xy (m); may lie outside the map."""
        ix = math.floor((float(xy[0]) - self.origin[0]) / self.resolution + 0.5)
        iy = math.floor((float(xy[1]) - self.origin[1]) / self.resolution + 0.5)
        return iy, ix

    def inside(self, cell: tuple[int, int]) -> bool:
        """Whether ``cell`` (iy, ix) lies in the window."""
        ny, nx = self.shape
        return 0 <= cell[0] < ny and 0 <= cell[1] < nx

    def centres(self, cells: npt.NDArray[np.int64]) -> FloatArray:
        """World positions (N,2) [x, y] of cells (N,2) [iy, ix], m."""
        return self.origin + cells[:, ::-1].astype(np.float64) * self.resolution

    def sample(self, points: FloatArray) -> FloatArray:
        """Density at world points (N,2), world frame, m.

        The density of the cell containing each point, or the cheapest of the cells whose
        common edge or corner it lies on (so the midpoint of a diagonal move between two
        cells is as passable as the move itself); ``unobserved_cost`` outside.
        """
        f = (points - self.origin) / self.resolution + 0.5
        base = np.floor(f).astype(np.int64)
        edge = (f - base) < 1e-6
        out = self._lookup(base)
        for dx, dy in ((1, 0), (0, 1), (1, 1)):
            on = (edge[:, 0] if dx else True) & (edge[:, 1] if dy else True)
            if np.any(on):
                other = self._lookup(base[on] - np.array([dx, dy]))
                out[on] = np.minimum(out[on], other)
        return out

    def _lookup(self, ij: npt.NDArray[np.int64]) -> FloatArray:
        padded = self.__dict__.get("_padded")
        if padded is None:  # one border cell of unobserved cost; indices clip onto it
            padded = np.pad(self.density, 1, constant_values=self.unobserved_cost)
            object.__setattr__(self, "_padded", padded)
        ny, nx = self.shape
        ix = np.clip(ij[:, 0] + 1, 0, nx + 1)
        iy = np.clip(ij[:, 1] + 1, 0, ny + 1)
        out: FloatArray = padded[iy, ix]
        return out


def band_density(h: npt.NDArray[np.floating], cutoff: float, s: PlannerSettings) -> FloatArray:
    """Cost density of CBF values h (any shape): inf where h <= block_h, 1 at the cutoff."""
    hh = np.asarray(h, dtype=np.float64)
    depth = np.clip((cutoff - hh) / cutoff, 0.0, 1.0)
    depth[depth < 1e-6] = 0.0  # the grid's float32 cutoff is free space
    density = 1.0 + s.band_weight * depth**s.band_power
    density[~(hh > s.block_h)] = np.inf  # NaN counts as blocked too
    return density


def pool_min(h: npt.NDArray[np.floating], factor: int) -> FloatArray:
    """Smallest value of each factor x factor block of h (ny, nx).

    The last blocks may be partial (they take the minimum of the cells they have).
    """
    hh = np.asarray(h, dtype=np.float64)
    if factor == 1:
        return hh.copy()
    ny, nx = hh.shape
    py, px = -ny % factor, -nx % factor
    padded = np.pad(hh, ((0, py), (0, px)), constant_values=np.inf)
    out = padded[0::factor, 0::factor].copy()
    for i in range(factor):
        for j in range(factor):
            if i or j:
                np.minimum(out, padded[i::factor, j::factor], out=out)
    return out


def build_costmap(
    h: npt.NDArray[np.floating],
    origin: Sequence[float],
    resolution: float,
    cutoff: float,
    settings: PlannerSettings,
    include: Sequence[Sequence[float]] = (),
    penalties: Sequence[Penalty] = (),
    escape_from: Sequence[float] | None = None,
) -> CostMap:
    """The cost map of a CBF grid ``h`` (ny, nx) [iy, ix].

    Cell [0, 0] of ``h`` is at ``origin`` (world frame, m); its cells are ``resolution`` m.

    The window is the grid, grown to hold every ``include`` point [x, y] (robot, goal)
    plus ``settings.window_margin``; cells outside the grid cost ``unobserved_cost``.
    ``penalties`` add cost density in disks. ``escape_from`` [x, y]: if that point's cell
    is blocked, blocked cells within ``escape_radius`` of it cost ``escape_cost``.
    Raises PlannerError for a bad grid or a window over ``max_cells``.
    """
    hh = np.asarray(h)
    if hh.ndim != 2 or hh.size == 0:
        raise PlannerError(f"h: expected a non-empty 2D grid, got shape {hh.shape}")
    if not (resolution > 0.0 and math.isfinite(resolution)):
        raise PlannerError(f"resolution: must be > 0, got {resolution}")
    if not (cutoff > 0.0 and math.isfinite(cutoff)):
        raise PlannerError(f"params.cutoff: must be > 0, got {cutoff}")
    factor = max(1, round(settings.resolution / resolution))
    res = factor * resolution
    pooled = pool_min(hh, factor)
    # centre of pooled cell [0, 0]: the middle of the first factor x factor block
    p_origin = np.asarray(origin, dtype=np.float64) + 0.5 * (factor - 1) * resolution
    ny, nx = pooled.shape
    lo = np.array([0.0, 0.0])
    hi = np.array([nx - 1.0, ny - 1.0])
    pts = [np.asarray(p, dtype=np.float64) for p in include]
    if pts:
        idx = (np.array(pts) - p_origin) / res
        m = settings.window_margin / res
        lo = np.minimum(lo, np.floor(idx.min(axis=0) - m))
        hi = np.maximum(hi, np.ceil(idx.max(axis=0) + m))
    if not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)):
        raise PlannerError("include: points must be finite")
    shift = (-lo).astype(np.int64)  # pooled cell [0, 0] sits at window cell shift
    wnx, wny = int(hi[0] - lo[0]) + 1, int(hi[1] - lo[1]) + 1
    if wnx * wny > settings.max_cells:
        raise PlannerError(
            f"window: {wny} x {wnx} planning cells exceed max_cells={settings.max_cells}"
        )
    density = np.full((wny, wnx), float(settings.unobserved_cost))
    density[shift[1] : shift[1] + ny, shift[0] : shift[0] + nx] = band_density(
        pooled, cutoff, settings
    )
    w_origin = p_origin - shift * res
    cmap = CostMap(w_origin, res, density, float(settings.unobserved_cost))
    start = None if escape_from is None else cmap.cell(escape_from)
    escape = start is not None and cmap.inside(start) and not math.isfinite(density[start])
    if penalties or escape:
        yy, xx = np.mgrid[0:wny, 0:wnx]
        cx = w_origin[0] + xx * res
        cy = w_origin[1] + yy * res
        for pen in penalties:
            disk = (cx - pen.x) ** 2 + (cy - pen.y) ** 2 <= pen.radius**2
            density[disk] += pen.cost  # inf stays inf
        if escape and escape_from is not None:
            near = (cx - escape_from[0]) ** 2 + (cy - escape_from[1]) ** 2
            near_ok = near <= max(settings.escape_radius, res) ** 2
            density[near_ok & ~np.isfinite(density)] = settings.escape_cost
    return cmap
