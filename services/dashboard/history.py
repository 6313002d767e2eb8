"""Bounded histories for the trajectories and the live plots (pure)."""

from __future__ import annotations

import collections
import math

import numpy as np
from numpy.typing import NDArray

from services.dashboard.errors import DashboardError


class TrajectoryBuffer:
    """The last ``maxlen`` planar positions of a pose stream, world frame, m.

    A position closer than ``min_step`` to the last kept one is not appended (a robot
    standing still does not fill the buffer); a stamp earlier than the last one means
    the simulation restarted, so the buffer is cleared first.
    """

    def __init__(self, maxlen: int, min_step: float = 0.0) -> None:
        if maxlen < 2:
            raise DashboardError(f"maxlen: {maxlen}, must be >= 2")
        if min_step < 0.0:
            raise DashboardError(f"min_step: {min_step}, must be >= 0")
        self.min_step = min_step
        self._xy: collections.deque[tuple[float, float]] = collections.deque(maxlen=maxlen)
        self._last_stamp = -math.inf
        self.version = 0
        """Incremented whenever the content changes (a renderer compares it)."""

    def append(self, stamp: float, x: float, y: float) -> bool:
        """Add one position at sim time ``stamp`` (s); True if it was kept."""
        if stamp < self._last_stamp:
            self._xy.clear()
            self.version += 1
        self._last_stamp = stamp
        if self._xy:
            lx, ly = self._xy[-1]
            if math.hypot(x - lx, y - ly) < self.min_step:
                return False
        self._xy.append((x, y))
        self.version += 1
        return True

    def clear(self) -> None:
        """Forget every point (a new run started)."""
        self._xy.clear()
        self._last_stamp = -math.inf
        self.version += 1

    def __len__(self) -> int:
        return len(self._xy)

    def xy(self) -> NDArray[np.float64]:
        """(N, 2) positions, oldest first."""
        return np.array(self._xy, dtype=np.float64).reshape(-1, 2)

    def segments(self, z: float) -> NDArray[np.float32]:
        """(N-1, 2, 3) float32 line segments joining consecutive positions at height z."""
        p = self.xy()
        if p.shape[0] < 2:
            return np.zeros((0, 2, 3), dtype=np.float32)
        p3 = np.c_[p, np.full(p.shape[0], z)]
        return np.stack([p3[:-1], p3[1:]], axis=1).astype(np.float32)


class SeriesHistory:
    """Time series per key (e.g. E[v] per object id) over a sliding window of sim time.

    Points older than ``window`` seconds before the newest stamp are dropped; at most
    ``maxlen`` points are kept per key. A stamp earlier than the newest seen clears
    every series (simulation restart).
    """

    def __init__(self, window: float, maxlen: int = 5000) -> None:
        if not window > 0.0:
            raise DashboardError(f"window: {window}, must be > 0")
        if maxlen < 1:
            raise DashboardError(f"maxlen: {maxlen}, must be >= 1")
        self.window = window
        self.maxlen = maxlen
        self._data: dict[str, collections.deque[tuple[float, float]]] = {}
        self._newest = -math.inf
        self.version = 0

    def add(self, key: str, stamp: float, value: float) -> None:
        """Record ``value`` of series ``key`` at sim time ``stamp`` (s)."""
        if stamp < self._newest:
            self._data.clear()
            self._newest = -math.inf
        self._newest = max(self._newest, stamp)
        d = self._data.setdefault(key, collections.deque(maxlen=self.maxlen))
        d.append((stamp, value))
        self._trim()
        self.version += 1

    def _trim(self) -> None:
        start = self._newest - self.window
        for key in list(self._data):
            d = self._data[key]
            while d and d[0][0] < start:
                d.popleft()
            if not d:
                del self._data[key]

    def labels(self) -> list[str]:
        """The series keys present, sorted."""
        return sorted(self._data)

    def series(self, key: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(t, v) arrays of one series, oldest first (empty if unknown)."""
        d = self._data.get(key)
        if not d:
            return np.zeros(0), np.zeros(0)
        a = np.array(d, dtype=np.float64)
        return a[:, 0], a[:, 1]

    def __len__(self) -> int:
        return sum(len(d) for d in self._data.values())
