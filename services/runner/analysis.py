"""Numbers the experiments report, computed from recorded runs (pure)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.foundation.grid_field import GridField
from services.runner.figures import GridSnapshot
from services.runner.record import RunRecord, TruthRow


@dataclass(frozen=True)
class RegionReach:
    """How far an object's unsafe and cautious regions reach from its true surface."""

    t: float
    consistency: float | None
    unsafe: float
    """m: from the object's surface to the zero contour, toward the robot's path"""
    cautious: float
    """m: the same to the cutoff contour"""


def truth_at(rec: RunRecord, t: float) -> TruthRow | None:
    """The newest truth row at or before sim time ``t`` (the first row if none is)."""
    rows = [r for r in rec.truth if r.t <= t + 1e-9]
    return rows[-1] if rows else (rec.truth[0] if rec.truth else None)


def mapped_id(rec: RunRecord, name: str, t: float, radius: float = 0.6) -> int | None:
    """The id of the mapped object that is scene object ``name`` at time ``t``.

    The id of the mapped object that is the scene object ``name`` at time ``t``: the
    newest library's object nearest the object's true centre (within ``radius``).
    """
    row = truth_at(rec, t)
    if row is None or name not in row.boxes:
        return None
    cx, cy = row.boxes[name][:2]
    times = sorted({o.t for o in rec.objects if o.t <= t + 1e-9})
    if not times:
        return None
    candidates = [o for o in rec.objects if o.t == times[-1] and o.class_name != "wall"]
    best = min(candidates, key=lambda o: math.hypot(o.x - cx, o.y - cy), default=None)
    if best is None or math.hypot(best.x - cx, best.y - cy) > radius:
        return None
    return best.id


def region_reach(rec: RunRecord, grid: GridSnapshot, name: str) -> RegionReach | None:
    """Reach of the regions of scene object ``name`` in one grid snapshot.

    Measured on the side the robot passes: along the ray from the object's centre to the nearest
    point of the robot's path, from the object's true surface out to where h first reaches 0
    (unsafe) and the cutoff (cautious), on the bilinear h that the controller sees.
    """
    if grid.object_id is None or not rec.truth:
        return None
    oid = mapped_id(rec, name, grid.t)
    row = truth_at(rec, grid.t)
    if oid is None or row is None or not (grid.object_id == oid).any():
        return None
    box = row.boxes[name]
    path = np.array([[r.x, r.y] for r in rec.truth])
    centre = np.array(box[:2])
    nearest = path[np.argmin(np.linalg.norm(path - centre, axis=1))]
    direction = nearest - centre
    if np.linalg.norm(direction) < 1e-6:
        return None
    direction /= np.linalg.norm(direction)
    steps = np.arange(0.0, 4.0, grid.resolution / 4)
    pts = centre + steps[:, None] * direction
    d = points_to_box(pts[:, 0], pts[:, 1], box)
    field = GridField(np.array(grid.origin), grid.resolution, grid.h)
    h = field.value(pts)
    outside = d >= 0

    def first(mask: np.ndarray) -> float:
        idx = np.nonzero(outside & mask)[0]
        return float(d[idx[0]]) if idx.size else float(d[-1])

    ev = None if grid.consistency is None else grid.consistency.get(oid)
    return RegionReach(
        t=grid.t, consistency=ev, unsafe=first(h >= 0.0), cautious=first(h >= grid.cutoff - 1e-3)
    )


def points_to_box(
    xs: np.ndarray, ys: np.ndarray, box: tuple[float, float, float, float, float]
) -> np.ndarray:
    """Signed distance (m) of many points to one footprint [cx, cy, heading, sx, sy]."""
    cx, cy, th, sx, sy = box
    c, s = math.cos(th), math.sin(th)
    dx, dy = xs - cx, ys - cy
    qx = np.abs(c * dx + s * dy) - sx / 2
    qy = np.abs(-s * dx + c * dy) - sy / 2
    out: np.ndarray = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(
        np.maximum(qx, qy), 0
    )
    return out


def consistency_track(rec: RunRecord, name: str) -> list[tuple[float, int, float]]:
    """(t, mapped id, E[v]) of whatever mapped object is ``name`` over the run."""
    out = []
    for t in sorted({o.t for o in rec.objects}):
        oid = mapped_id(rec, name, t)
        if oid is None:
            continue
        ev = next(o.consistency for o in rec.objects if o.t == t and o.id == oid)
        out.append((t, oid, ev))
    return out


def max_abs_lateral(rec: RunRecord, x_from: float, x_to: float) -> float:
    """Largest |y| of the true path while x is in [x_from, x_to], m."""
    ys = [abs(r.y) for r in rec.truth if x_from <= r.x <= x_to]
    return max(ys, default=0.0)
