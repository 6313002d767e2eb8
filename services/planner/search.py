"""Shortest path on a cost map (scikit-image's MCP_Geometric) and its line-of-sight
shortening (pure numpy).

``MCP_Geometric`` is Dijkstra on the cost array in Cython: moving between neighbouring
cells costs the mean of their densities times the step length, so the cumulative cost is
the integral of the density along the cell path. Infinite densities are impassable.
``benchmarks/bench_planner.py`` measures it against one whole-grid Euclidean distance
transform and against ``scipy.sparse.csgraph.dijkstra`` on the same map.

Shortening: from each anchor the path jumps to the farthest later cell that a straight
segment reaches without crossing a blocked cell and at no more than
``(1 + shortcut_tolerance)`` times the cost of the cell path between them; so the
straight path never trades the cautious band's margin for length.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from skimage.graph import MCP_Geometric

from services.planner.config import PlannerSettings
from services.planner.costmap import CostMap

F64 = npt.NDArray[np.float64]
SearchStatus = Literal["ok", "no_path", "goal_blocked"]


@dataclass(frozen=True, eq=False)
class SearchResult:
    """A planned path, or why there is none."""

    status: SearchStatus
    waypoints: F64
    """(N,2) world frame [x, y], m: start first, goal last; (0,2) unless ok."""
    length: float
    """Polyline length, m (0 unless ok)."""
    cost: float
    """Integrated cost density along the waypoints, m (0 unless ok)."""
    cells: int
    """Cells of the raw cell path before shortening (0 unless ok)."""
    cell_cost: float = 0.0
    """The search's own cost of the cell path (Dijkstra's distance to the goal), m."""


def none(status: SearchStatus) -> SearchResult:
    return SearchResult(status, np.zeros((0, 2)), 0.0, 0.0, 0)


def path_cost(cmap: CostMap, waypoints: F64) -> tuple[float, bool]:
    """(integrated density in m, crosses a blocked cell?) of a polyline (N,2), sampled at
    half a cell."""
    if waypoints.shape[0] < 2:
        return 0.0, False
    step = 0.5 * cmap.resolution
    total = 0.0
    blocked = False
    for a, b in itertools.pairwise(waypoints):
        seg = float(np.hypot(*(b - a)))
        if seg == 0.0:
            continue
        n = max(1, math.ceil(seg / step))
        t = (np.arange(n) + 0.5) / n
        d = cmap.sample(a + t[:, None] * (b - a))
        if not np.all(np.isfinite(d)):
            blocked = True
            d = np.where(np.isfinite(d), d, 0.0)
        total += float(d.mean()) * seg
    return total, blocked


def polyline_length(waypoints: F64) -> float:
    if waypoints.shape[0] < 2:
        return 0.0
    return float(np.hypot(*np.diff(waypoints, axis=0).T).sum())


def shorten(cmap: CostMap, points: F64, cumulative: F64, tolerance: float) -> F64:
    """Line-of-sight shortening of a cell path ``points`` (N,2) whose cumulative cost
    (m) at each point is ``cumulative`` (N,); returns the kept points (first and last
    always kept)."""
    n = points.shape[0]
    if n <= 2:
        return points.copy()
    step = 0.5 * cmap.resolution
    keep = [0]
    a = 0
    while a < n - 1:
        cand = np.arange(a + 1, n)
        vec = points[cand] - points[a]
        seg = np.hypot(vec[:, 0], vec[:, 1])
        s = max(2, math.ceil(float(seg.max()) / step))
        t = (np.arange(s) + 0.5) / s
        samples = points[a] + t[None, :, None] * vec[:, None, :]  # (C, S, 2)
        dens = cmap.sample(samples.reshape(-1, 2)).reshape(cand.size, s)
        free = np.all(np.isfinite(dens), axis=1)
        cost = np.where(free, np.where(free[:, None], dens, 0.0).mean(axis=1) * seg, np.inf)
        allowed = (cumulative[cand] - cumulative[a]) * (1.0 + tolerance) + 1e-9
        ok = free & (cost <= allowed)
        ok[0] = True  # the next cell of the path itself
        a = int(cand[np.flatnonzero(ok)[-1]])
        keep.append(a)
    return points[keep]


def plan(cmap: CostMap, start: F64, goal: F64, settings: PlannerSettings) -> SearchResult:
    """Cheapest path from ``start`` to ``goal`` ([x, y], m) on ``cmap``, shortened.

    ``goal_blocked``: the goal's cell is blocked (or outside the window); ``no_path``:
    no finite-cost path (the start's cell is treated as free for leaving it)."""
    sc, gc = cmap.cell(start), cmap.cell(goal)
    if not cmap.inside(gc) or not math.isfinite(cmap.density[gc]):
        return none("goal_blocked")
    if not cmap.inside(sc):
        return none("no_path")
    density = cmap.density
    if not math.isfinite(density[sc]):
        density = density.copy()
        density[sc] = settings.escape_cost
    mcp = MCP_Geometric(density, fully_connected=settings.connectivity == 8)
    cum, _ = mcp.find_costs([sc], [gc])
    if not math.isfinite(float(cum[gc])):
        return none("no_path")
    cells = np.asarray(mcp.traceback(gc), dtype=np.int64)  # (N,2) [iy, ix], start first
    pts = cmap.centres(cells)
    cumulative = cum[cells[:, 0], cells[:, 1]] * cmap.resolution
    pts[0], pts[-1] = start, goal
    if pts.shape[0] == 1:
        pts = np.vstack([start, goal])
        cumulative = np.zeros(2)
    way = shorten(cmap, pts, cumulative, settings.shortcut_tolerance)
    cost, _ = path_cost(cmap, way)
    return SearchResult("ok", way, polyline_length(way), cost, int(cells.shape[0]),
                        float(cumulative[-1] - cumulative[0]))
