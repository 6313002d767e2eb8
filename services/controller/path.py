"""Path following and progress for the controller (pure numpy).

The global planner's path (Path/1 waypoints, world frame) becomes the MPC's reference:
stage k of the horizon is pulled toward the path point ``k * path_speed * dt`` metres
of arc length ahead of the robot's projection onto the path, so the last stage sits at
the horizon's reach (``T * dt * path_speed``, 2 m with the defaults) and every stage
lies on the path; near the goal the points pile up at the goal, which is then the
plain goal reference again. The CBF rows are untouched: the path only moves the cost.

Progress: :class:`ProgressMonitor` watches the distance still to go (along the path, or
straight to the goal without one) in simulation time. When it has not dropped by
``stuck_progress`` for ``stuck_time`` s, the robot is ``stuck``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from services.controller.errors import ControllerError
from services.foundation.arrays import FloatArray

BACK_WINDOW = 0.5
"""m: the projection may move back along the path by at most this between steps."""


@dataclass(frozen=True, eq=False)
class PathGeometry:
    """A polyline with its arc lengths."""

    points: FloatArray
    """(N,2) waypoints, world frame, m (N >= 2)."""
    s: FloatArray
    """(N,) arc length at each waypoint, m; s[0] = 0."""

    @classmethod
    def of(cls, waypoints: npt.ArrayLike) -> PathGeometry:
        """The geometry of (N, 2) waypoints (m); raises ControllerError if unusable."""
        pts = np.asarray(waypoints, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
            raise ControllerError(f"path waypoints: expected (N>=2, 2), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ControllerError("path waypoints: must be finite")
        seg = np.hypot(*np.diff(pts, axis=0).T)
        return cls(pts, np.concatenate([[0.0], np.cumsum(seg)]))

    @property
    def length(self) -> float:
        """Total arc length, m."""
        return float(self.s[-1])

    def project(self, p: npt.ArrayLike, lo: float = 0.0, hi: float = np.inf) -> float:
        """Arc length (m) of the point of the path nearest to p [x, y].

        Only points with arc length in [lo, hi] (m) are candidates.
        """
        q = np.asarray(p, dtype=np.float64)[:2]
        a, b = self.points[:-1], self.points[1:]
        d = b - a
        l2 = np.einsum("ij,ij->i", d, d)
        t = np.where(l2 > 0, np.einsum("ij,ij->i", q - a, d) / np.where(l2 > 0, l2, 1.0), 0.0)
        seg_len = np.sqrt(l2)
        s0, s1 = self.s[:-1], self.s[1:]
        # restrict t to the part of each segment inside [lo, hi]
        t_lo = np.where(seg_len > 0, (lo - s0) / np.where(seg_len > 0, seg_len, 1.0), 0.0)
        t_hi = np.where(seg_len > 0, (hi - s0) / np.where(seg_len > 0, seg_len, 1.0), 1.0)
        t_lo, t_hi = np.clip(t_lo, 0.0, 1.0), np.clip(t_hi, 0.0, 1.0)
        usable = (s1 >= lo) & (s0 <= hi)
        if not np.any(usable):
            usable = np.ones_like(usable)
            t_lo, t_hi = np.zeros_like(t_lo), np.ones_like(t_hi)
        t = np.clip(t, t_lo, np.maximum(t_lo, t_hi))
        foot = a + t[:, None] * d
        dist = np.where(usable, np.hypot(*(foot - q).T), np.inf)
        i = int(np.argmin(dist))
        return float(s0[i] + t[i] * seg_len[i])

    def at(self, s: npt.ArrayLike) -> FloatArray:
        """Points (M,2) at arc lengths s (M,), clamped to [0, length]."""
        ss = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        x = np.interp(ss, self.s, self.points[:, 0])
        y = np.interp(ss, self.s, self.points[:, 1])
        return np.stack([x, y], axis=1)


@dataclass
class PathTracker:
    """The robot's place along one path.

    It is kept between steps so that the projection does not jump to a far part of a
    path that comes back near itself.
    """

    path: PathGeometry
    s: float | None = None

    def update(self, p: npt.ArrayLike, reach: float) -> float:
        """Project p [x, y] (m) near the last place; returns the arc length (m)."""
        if self.s is None:
            self.s = self.path.project(p)
        else:
            self.s = self.path.project(p, self.s - BACK_WINDOW, self.s + BACK_WINDOW + reach)
        return self.s

    def reference(self, s0: float, step: float, horizon: int) -> FloatArray:
        """Stage references (T+1,2): path points at s0 + k * step, k = 0..T."""
        return self.path.at(s0 + step * np.arange(horizon + 1))

    def remaining(self, s0: float) -> float:
        """Arc length still to go from s0 to the path's end, m (>= 0)."""
        return max(self.path.length - s0, 0.0)


@dataclass
class ProgressMonitor:
    """No progress for ``stuck_time`` s (simulation time) means stuck."""

    stuck_time: float
    """s."""
    stuck_progress: float
    """m: a drop in the distance to go by this much counts as progress."""
    best: float | None = None
    since: float | None = None

    def reset(self) -> None:
        """Forget the best distance: the count starts again with the next update."""
        self.best = None
        self.since = None

    def update(self, t: float, to_go: float) -> bool:
        """Feed the distance still to go (m) at time t (s); True when stuck."""
        if (
            self.best is None
            or self.since is None
            or t < self.since
            or to_go < self.best - self.stuck_progress
        ):
            self.best, self.since = to_go, t
            return False
        return t - self.since >= self.stuck_time
