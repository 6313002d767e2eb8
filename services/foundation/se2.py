"""Planar poses: SE(2) transforms of the floor plane.

World frame: x, y on the floor, z up (m); yaw ``theta`` counter-clockwise from +x (rad).
The base frame sits on the floor under the robot's centre, x forward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.foundation.arrays import FloatArray


def wrap_angle(a: float) -> float:
    """``a`` wrapped to [-pi, pi), rad."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class Pose2:
    """An SE(2) transform / planar pose: x, y (m), theta (rad, counter-clockwise).

    As a pose of the base it is ``T_world_base``; ``a @ b`` composes ``a ∘ b``.
    """

    x: float
    y: float
    theta: float

    @staticmethod
    def identity() -> Pose2:
        """The identity transform."""
        return Pose2(0.0, 0.0, 0.0)

    def __matmul__(self, other: Pose2) -> Pose2:
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Pose2(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            wrap_angle(self.theta + other.theta),
        )

    def inverse(self) -> Pose2:
        """The inverse transform (``p @ p.inverse()`` is the identity)."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Pose2(-c * self.x - s * self.y, s * self.x - c * self.y, wrap_angle(-self.theta))

    def is_finite(self) -> bool:
        """Whether x, y and theta are all finite."""
        return all(math.isfinite(v) for v in (self.x, self.y, self.theta))

    def apply(self, xy: FloatArray) -> FloatArray:
        """Transform 2D points (N,2) by this pose, e.g. base frame -> world."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        R = np.array([[c, -s], [s, c]])
        out: FloatArray = xy @ R.T + np.array([self.x, self.y])
        return out

    def matrix(self) -> FloatArray:
        """float64 (4,4) homogeneous transform (rotation about z)."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[0, 3], T[1, 3] = self.x, self.y
        return T

    def as_dict(self) -> dict[str, float]:
        """``{"x", "y", "theta"}`` as the wire's pose."""
        return {"x": self.x, "y": self.y, "theta": self.theta}


def planar_matrix(x: float, y: float, theta: float) -> FloatArray:
    """float64 (4,4) homogeneous transform of a planar pose (rotation about z)."""
    return Pose2(x, y, theta).matrix()
