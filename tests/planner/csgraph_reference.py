"""The planner's reference search: scipy's Dijkstra on the cost map's 8-connected graph
(the planner tests check the search against it; bench_planner times it as the peer)."""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from services.planner.costmap import CostMap


def csgraph_distance(cmap: CostMap, start: tuple[int, int], goal: tuple[int, int]) -> float:
    """scipy's Dijkstra on the same 8-connected graph: an edge costs the mean density of
    its two cells times its length (cell units), as MCP_Geometric defines it. ``start``
    and ``goal`` are (row, col) cells; returns the cost in m (cell cost x resolution)."""
    d = cmap.density
    ny, nx = d.shape
    idx = np.arange(ny * nx).reshape(ny, nx)
    rows, cols, w = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = idx[max(0, -dy) : ny - max(0, dy), max(0, -dx) : nx - max(0, dx)]
        b = idx[max(0, dy) : ny + min(0, dy) or None, max(0, dx) : nx + min(0, dx) or None]
        a, b = a.ravel(), b.ravel()
        cost = 0.5 * (d.ravel()[a] + d.ravel()[b]) * math.hypot(dx, dy)
        ok = np.isfinite(cost)
        rows += [a[ok], b[ok]]
        cols += [b[ok], a[ok]]
        w += [cost[ok], cost[ok]]
    g = coo_matrix(
        (np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(ny * nx, ny * nx)
    ).tocsr()
    dist = dijkstra(g, indices=idx[start])
    return float(dist[idx[goal]]) * cmap.resolution
