"""Scene geometry helpers (pure numpy): picking the floor, poses, boxes, arrows.

World frame: x forward, y left, z up, m; yaw ``theta`` counter-clockwise from +x, rad.
Quaternions are ``(w, x, y, z)`` as viser takes them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from services.dashboard.errors import DashboardError


def ray_floor(
    origin: Sequence[float], direction: Sequence[float], z: float = 0.0
) -> tuple[float, float] | None:
    """Where the ray ``origin + t * direction`` (t > 0) meets the plane at height z.

    Returns the world ``(x, y)``, m, or None when the ray is parallel to the floor
    or points away from it.
    """
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    if o.shape != (3,) or d.shape != (3,):
        raise DashboardError("origin, direction: expected 3 components each")
    if abs(d[2]) < 1e-9:
        return None
    t = (z - o[2]) / d[2]
    if t <= 0.0 or not math.isfinite(t):
        return None
    p = o + t * d
    return float(p[0]), float(p[1])


def yaw_quaternion(theta: float) -> tuple[float, float, float, float]:
    """``(w, x, y, z)`` of a rotation by ``theta`` rad about +z."""
    return (math.cos(theta / 2.0), 0.0, 0.0, math.sin(theta / 2.0))


def matrix_to_quaternion(R: NDArray[np.floating]) -> tuple[float, float, float, float]:
    """``(w, x, y, z)`` (w >= 0) of a 3x3 rotation matrix (Shepperd's method)."""
    if R.shape != (3, 3):
        raise DashboardError(f"R: expected (3, 3), got shape {R.shape}")
    m = np.asarray(R, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    sign = 1.0 if w >= 0.0 else -1.0
    return (sign * w / n, sign * x / n, sign * y / n, sign * z / n)


def box_edges(
    position: Sequence[float], heading: float, size: Sequence[float]
) -> NDArray[np.float32]:
    """The 12 edges (12, 2, 3) float32 of an oriented box, world frame, m.

    The box has centre ``position`` [x,y,z], yaw ``heading`` rad and ``size`` [sx,sy,sz]
    in its own frame.
    """
    sx, sy, sz = (0.5 * float(v) for v in size)
    corners = np.array(
        [[i * sx, j * sy, k * sz] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]
    )
    c, s = math.cos(heading), math.sin(heading)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    world = corners @ R.T + np.asarray(position, dtype=np.float64)
    pairs = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
    return np.array([[world[a], world[b]] for a, b in pairs], dtype=np.float32)


def polyline_segments(points: NDArray[np.floating], z: float | None = None) -> NDArray[np.float32]:
    """(N, 2|3) points -> (N-1, 2, 3) float32 segments; 2D points are placed at height z."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise DashboardError(f"points: expected (N, 2) or (N, 3), got shape {p.shape}")
    if p.shape[1] == 2:
        p = np.c_[p, np.full(p.shape[0], 0.0 if z is None else z)]
    if p.shape[0] < 2:
        return np.zeros((0, 2, 3), dtype=np.float32)
    return np.stack([p[:-1], p[1:]], axis=1).astype(np.float32)


def vertical_fov(height: int, fy: float) -> float:
    """Vertical field of view, rad, of a pinhole camera ``height`` px tall with focal fy px."""
    if height <= 0 or not fy > 0.0:
        raise DashboardError(f"height {height}, fy {fy}: must be > 0")
    return 2.0 * math.atan(0.5 * height / fy)
