"""Shortest path on a cost map and its line-of-sight shortening (pure numpy).

The search is scikit-image's MCP_Geometric.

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

from services.foundation.arrays import FloatArray
from services.planner.config import PlannerSettings
from services.planner.costmap import CostMap

SearchStatus = Literal["ok", "no_path", "goal_blocked"]


@dataclass(frozen=True, eq=False)
class SearchResult:
    """A planned path, or why there is none."""

    status: SearchStatus
    waypoints: FloatArray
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
    """A result without a path, for ``status``."""
    return SearchResult(status, np.zeros((0, 2)), 0.0, 0.0, 0)


def path_cost(cmap: CostMap, waypoints: FloatArray) -> tuple[float, bool]:
    """(integrated density in m, crosses a blocked cell?) of a polyline (N,2), m.

    Sampled at half a cell.
    """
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


def polyline_length(waypoints: FloatArray) -> float:
    """Length of a polyline (N,2), m (0 for fewer than two points)."""
    if waypoints.shape[0] < 2:
        return 0.0
    return float(np.hypot(*np.diff(waypoints, axis=0).T).sum())


def _segments(cmap: CostMap, a: FloatArray, ends: FloatArray) -> FloatArray:
    """Costs (m) of the straight segments from a (2,) to each of ends (C,2).

    Inf where a segment crosses a blocked cell; sampled at half a cell of the longest.
    """
    vec = ends - a
    seg = np.hypot(vec[:, 0], vec[:, 1])
    n = max(2, math.ceil(float(seg.max()) / (0.5 * cmap.resolution)))
    t = (np.arange(n) + 0.5) / n
    dens = cmap.sample((a + t[None, :, None] * vec[:, None, :]).reshape(-1, 2))
    cost: FloatArray = dens.reshape(ends.shape[0], n).mean(axis=1) * seg  # inf if blocked
    return cost


def shorten(
    cmap: CostMap, points: FloatArray, cumulative: FloatArray, tolerance: float
) -> FloatArray:
    """Line-of-sight shortening of a cell path ``points`` (N,2).

    ``cumulative`` (N,) is its cumulative cost (m) at each point; returns the kept
    points (first and last always kept).

    From each anchor the path jumps to the farthest acceptable later point: a shortcut is
    acceptable when it is free and costs at most ``(1 + tolerance)`` times the cell path
    between its ends (the next cell is always acceptable). The candidates are tried in
    two batches: jumps growing by about a third each, then every point between the
    farthest acceptable one and the next candidate.
    """
    n = points.shape[0]
    if n <= 2:
        return points.copy()

    def acceptable(a: int, cand: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
        allowed = (cumulative[cand] - cumulative[a]) * (1.0 + tolerance) + 1e-9
        ok: npt.NDArray[np.bool_] = _segments(cmap, points[a], points[cand]) <= allowed
        ok |= cand == a + 1
        return ok

    keep = [0]
    a = 0
    while a < n - 1:
        jumps = np.unique(np.minimum(a + np.ceil(1.35 ** np.arange(40)).astype(np.int64), n - 1))
        ok = acceptable(a, jumps)
        best = int(np.flatnonzero(ok)[-1])
        good = int(jumps[best])
        if best + 1 < jumps.size and jumps[best + 1] - good > 1:
            between = np.arange(good + 1, int(jumps[best + 1]), dtype=np.int64)
            ok2 = acceptable(a, between)
            if np.any(ok2):
                good = int(between[np.flatnonzero(ok2)[-1]])
        a = good
        keep.append(a)
    return points[keep]


def plan(
    cmap: CostMap, start: FloatArray, goal: FloatArray, settings: PlannerSettings
) -> SearchResult:
    """Cheapest path from ``start`` to ``goal`` ([x, y], m) on ``cmap``, shortened.

    ``goal_blocked``: the goal's cell is blocked (or outside the window); ``no_path``:
    no finite-cost path (the start's cell is treated as free for leaving it).
    """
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
    if pts.shape[0] == 1:
        way = np.vstack([start, goal])
    else:  # shortened on the cell centres the costs belong to, then the exact ends
        way = shorten(cmap, pts, cumulative, settings.shortcut_tolerance)
        way[0], way[-1] = start, goal
    cost, _ = path_cost(cmap, way)
    return SearchResult(
        "ok",
        way,
        polyline_length(way),
        cost,
        int(cells.shape[0]),
        float(cumulative[-1] - cumulative[0]),
    )
