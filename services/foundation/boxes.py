"""Exact planar geometry of the robot disk against oriented box footprints.

All inputs are in the world frame: x, y in metres, headings in radians counter-clockwise
from +x. A box footprint is one row ``[cx, cy, heading, sx, sy]`` (centre, yaw, and the
full side lengths along the box's own x and y axes).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def box_signed_distance(x: float, y: float, boxes: NDArray[np.float64]) -> NDArray[np.float64]:
    """Signed distance from the point (x, y) to each box footprint, m.

    Args:
        x: the point's x, world frame, m.
        y: the point's y, world frame, m.
        boxes: float64 (N, 5) rows ``[cx, cy, heading, sx, sy]``.

    Returns:
        float64 (N,): Euclidean distance to the rectangle when outside, minus the
        distance to its nearest edge when inside (so 0 on the boundary).
    """
    dx = x - boxes[:, 0]
    dy = y - boxes[:, 1]
    c = np.cos(boxes[:, 2])
    s = np.sin(boxes[:, 2])
    qx = np.abs(c * dx + s * dy) - 0.5 * boxes[:, 3]
    qy = np.abs(-s * dx + c * dy) - 0.5 * boxes[:, 4]
    outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
    inside = np.minimum(np.maximum(qx, qy), 0.0)
    result: NDArray[np.float64] = outside + inside
    return result


def disk_clearance(
    x: float, y: float, radius: float, boxes: NDArray[np.float64]
) -> tuple[float, int]:
    """Clearance of a disk to the nearest box, and that box's index.

    The clearance is the distance from the disk's boundary to the nearest box surface
    (m): positive when apart, 0 when touching, negative when overlapping. With no boxes
    it is ``inf`` and the index is -1.
    """
    if boxes.shape[0] == 0:
        return math.inf, -1
    d = box_signed_distance(x, y, boxes) - radius
    i = int(np.argmin(d))
    return float(d[i]), i
