"""Is a scene solvable? Grid search on the exact clearance field (pure numpy/scipy).

The clearance of a point is its signed distance to the nearest box footprint (exact, at
every cell centre). A robot of radius r has a passage at least ``2 (r + margin)`` wide,
i.e. its diameter plus twice the margin, where the free cells (clearance above
``r + margin`` plus half a cell's diagonal, so that the segment between neighbouring free
cells keeps the margin too) connect start to goal. Components are 8-connected
(``scipy.ndimage.label``). The shortest feasible path (the robot disk touching nothing:
clearance above r) is a grid Dijkstra (``skimage.graph.MCP_Geometric``, 8-connected)
shortened by line-of-sight string pulling, so it is close to the Euclidean length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from services.scenes.model import Scene

RESOLUTION = 0.05
"""Grid cell side, m."""
MARGIN = 0.1
"""Extra clearance on each side of the robot a passage must have, m."""
UNSAFE_REACH = 0.90
"""How far from an obstacle's surface its unsafe region (h < 0) reaches, m, with the CBF's
default settings (services/cbf/config.py): theta_zero + b = 0.15 + 0.75 for the geometric
CBF, and as far for a likely-dynamic object of the object-aware CBF at the mapper's prior
consistency E[v] = 2/3 (services/mapper/config.py, Beta(2, 1)): theta_zero + lambda_s b /
(lambda_c E[v]) = 0.15 + 1.5 / 2. Likely-static objects reach less (0.525 m at the prior);
any object reaches further as its consistency drops, which no scene can provide for."""
START_GOAL_CLEARANCE = UNSAFE_REACH + MARGIN
"""Least distance (m) from the start and goal positions (the robot's centre) to every
footprint: the robot must not start, or be sent, inside an unsafe region, least of all one
of a wall beside or behind it that its camera has not seen yet (an unobserved obstacle has
h > 0 up to its surface, so the controller would drive into it)."""


def clearance_field(
    boxes: NDArray[np.float64], xs: NDArray[np.float64], ys: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Signed distance (m) of every grid point to the nearest footprint.

    Args:
        boxes: float64 (N, 5) rows ``[cx, cy, heading, sx, sy]``.
        xs: float64 (W,) cell-centre x coordinates, m.
        ys: float64 (H,) cell-centre y coordinates, m.

    Returns:
        float64 (H, W); ``inf`` without boxes.
    """
    X, Y = np.meshgrid(xs, ys)
    out = np.full(X.shape, np.inf)
    for cx, cy, th, sx, sy in boxes:
        c, s = math.cos(th), math.sin(th)
        dx, dy = X - cx, Y - cy
        qx = np.abs(c * dx + s * dy) - sx / 2
        qy = np.abs(-s * dx + c * dy) - sy / 2
        d = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0)) + np.minimum(np.maximum(qx, qy), 0.0)
        np.minimum(out, d, out=out)
    return out


def point_clearance(boxes: NDArray[np.float64], p: tuple[float, float]) -> float:
    """Exact distance (m) from point p to the nearest footprint of ``boxes``.

    Exact distance (m) from point p to the nearest footprint of ``boxes`` (N, 5); inf
    without boxes, negative inside one.
    """
    field = clearance_field(boxes, np.array([p[0]]), np.array([p[1]]))
    return float(field[0, 0])


@dataclass(frozen=True)
class Grid:
    """The clearance field of one configuration on a regular grid."""

    origin: tuple[float, float]
    """x, y of cell (0, 0)'s centre, m"""
    resolution: float
    clearance: NDArray[np.float64]
    """float64 (H, W), m; row = y, column = x"""

    def cell(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the cell containing (x, y), clipped to the grid."""
        h, w = self.clearance.shape
        col = round((x - self.origin[0]) / self.resolution)
        row = round((y - self.origin[1]) / self.resolution)
        return min(max(row, 0), h - 1), min(max(col, 0), w - 1)

    def point(self, row: int, col: int) -> tuple[float, float]:
        """World (x, y) of cell (row, col), m."""
        return (self.origin[0] + col * self.resolution, self.origin[1] + row * self.resolution)


def scene_grid(
    scene: Scene, after_events: int = 0, resolution: float = RESOLUTION, pad: float = 1.0
) -> Grid:
    """Clearance grid over the scene's extent (objects, start, goal) plus ``pad`` m."""
    boxes = scene.footprints(after_events)
    pts = [scene.start[:2], scene.goal]
    for cx, cy, _th, sx, sy in scene.footprints(0).tolist() + boxes.tolist():
        r = math.hypot(sx, sy) / 2
        pts += [(cx - r, cy - r), (cx + r, cy + r)]
    arr = np.array(pts, dtype=np.float64)
    lo = np.floor((arr.min(axis=0) - pad) / resolution) * resolution
    hi = arr.max(axis=0) + pad
    xs = np.arange(lo[0], hi[0] + resolution / 2, resolution)
    ys = np.arange(lo[1], hi[1] + resolution / 2, resolution)
    return Grid((float(xs[0]), float(ys[0])), resolution, clearance_field(boxes, xs, ys))


def free_mask(grid: Grid, clearance: float) -> NDArray[np.bool_]:
    """Cells a disk of radius ``clearance`` fits in, with half a cell's diagonal to spare."""
    mask: NDArray[np.bool_] = grid.clearance > clearance + grid.resolution * math.sqrt(2) / 2
    return mask


@dataclass(frozen=True)
class Check:
    """Outcome of :func:`check_scene`."""

    ok: bool
    reason: str
    """"" when ok, else why not (the first configuration that fails)"""
    shortest_path: float | None
    """shortest feasible path in the initial configuration, m (None if there is none)"""


def connected(
    grid: Grid, free: NDArray[np.bool_], a: tuple[float, float], b: tuple[float, float]
) -> bool:
    """Are the cells of a and b free and in one 8-connected free component?"""
    ra, rb = grid.cell(*a), grid.cell(*b)
    if not (free[ra] and free[rb]):
        return False
    labels, _ = ndimage.label(free, structure=np.ones((3, 3), dtype=bool))
    return bool(labels[ra] == labels[rb])


def check_scene(
    scene: Scene,
    margin: float = MARGIN,
    resolution: float = RESOLUTION,
    clear: float = START_GOAL_CLEARANCE,
) -> Check:
    """Whether a scene is solvable: start and goal clear, a wide enough passage.

    Start (initially) and goal (always) at least ``clear`` m from every footprint
    (exact distances), and a passage of the robot's diameter + 2 margin from start to goal
    in the initial configuration and after each event (in time order).
    """
    start = (scene.start[0], scene.start[1])
    need = scene.radius + margin
    limit = max(clear, need)
    for k in range(len(scene.events) + 1):
        boxes = scene.footprints(k)
        when = "initially" if k == 0 else f"after event {k - 1}"
        for label, p in (("start", start), ("goal", scene.goal)):
            if label == "start" and k > 0:
                continue  # the robot has left it
            c = point_clearance(boxes, p)
            if c < limit:
                return Check(
                    False,
                    f"{label} too close to an object {when} (clearance "
                    f"{c:.2f} m, need {limit:.2f}: the unsafe reach + margin)",
                    None,
                )
        grid = scene_grid(scene, k, resolution)
        if not connected(grid, free_mask(grid, need), start, scene.goal):
            return Check(False, f"no passage {2 * need:.2f} m wide from start to goal {when}", None)
    length = shortest_path_length(scene, resolution)
    if length is None:  # cannot happen when the wider passage exists; kept as a guard
        return Check(False, "no feasible path", None)
    return Check(True, "", length)


def shortest_path(
    grid: Grid, clearance: float, a: tuple[float, float], b: tuple[float, float]
) -> NDArray[np.float64] | None:
    """Shortest path of a disk of radius ``clearance`` from a to b.

    Shortest path of a disk of radius ``clearance`` from a to b: float64 (K, 2) way
    points (m, world frame) after string pulling, or None if there is none.
    """
    from skimage.graph import MCP_Geometric

    free = free_mask(grid, clearance)
    ra, rb = grid.cell(*a), grid.cell(*b)
    if not (free[ra] and free[rb]):
        return None
    costs = np.where(free, 1.0, np.inf)
    mcp = MCP_Geometric(costs, fully_connected=True)
    cum, _ = mcp.find_costs([ra], [rb])
    if not np.isfinite(cum[rb]):
        return None
    cells = np.array(mcp.traceback(rb), dtype=np.int64)
    return _string_pull(grid, free, cells, a, b)


def _visible(free: NDArray[np.bool_], p: NDArray[np.float64], q: NDArray[np.float64]) -> bool:
    """Is every cell on the segment p-q (grid coordinates row, col) free?"""
    n = int(np.ceil(np.abs(q - p).max() * 2)) + 1
    t = np.linspace(0.0, 1.0, n)[:, None]
    pts = np.floor(p + t * (q - p) + 0.5).astype(np.int64)
    return bool(free[pts[:, 0], pts[:, 1]].all())


def _string_pull(
    grid: Grid,
    free: NDArray[np.bool_],
    cells: NDArray[np.int64],
    a: tuple[float, float],
    b: tuple[float, float],
) -> NDArray[np.float64]:
    """Greedy line-of-sight shortening of a cell path.

    Greedy line-of-sight shortening: from each kept cell, go on along the path while
    the straight segment stays free; keep the last cell that was still visible.
    """
    keep = [0]
    fc = cells.astype(np.float64)
    i, j = 0, 1
    while j < len(cells):
        if not _visible(free, fc[i], fc[j]):
            i = j - 1
            keep.append(i)
        j += 1
    keep.append(len(cells) - 1)
    keep = sorted(set(keep))
    pts = np.array([grid.point(int(r), int(c)) for r, c in cells[keep]], dtype=np.float64)
    pts[0], pts[-1] = a, b
    return pts


def polyline_length(pts: NDArray[np.float64]) -> float:
    """Length (m) of a polyline (K, 2)."""
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def shortest_path_length(scene: Scene, resolution: float = RESOLUTION) -> float | None:
    """Length (m) of the shortest collision-free path of the robot disk.

    Length (m) of the shortest path on which the robot disk touches nothing, initial
    configuration; None if there is none.
    """
    grid = scene_grid(scene, 0, resolution)
    path = shortest_path(grid, scene.radius, (scene.start[0], scene.start[1]), scene.goal)
    return None if path is None else polyline_length(path)
