"""Sampling a CBF grid at arbitrary points.

Sampling a CBF grid at arbitrary points: the one function the controller and the
dashboard share, so both see the same continuous ``h`` (docs/math.md, section 2).

Value: bilinear interpolation of the cell values, where ``h[iy, ix]`` sits at
``origin + (ix, iy) * resolution``. Outside the grid the query point is first clamped
to the grid's rectangle of cell centres, i.e. ``h`` holds its border value. The grid
extends a margin past every mapped object, so the border is at the cutoff in every
normal case and "outside" reads as "far from everything"; where an object's cautious
band is clipped by the border, holding the border value stays continuous and never
reports more safety than the grid does.

Gradient: central differences of that same (clamped) bilinear interpolant,
``(f(p + d e_k) - f(p - d e_k)) / 2d`` with ``d = resolution / 2`` by default. Inside a
cell the interpolant is linear along each axis, so this is its exact partial
derivative wherever ``p +- d e_k`` stay in one cell, and the mean slope over
``[p - d, p + d]`` across cell boundaries. More than ``d`` outside the grid the
component normal to the border is zero. ``h`` depends on position only, so
``d h / d theta = 0`` and callers extend the gradient with a zero.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from services.foundation.arrays import FloatArray
from services.foundation.errors import GridFieldError

__all__ = ["GridField"]


class GridField:
    """A continuous field over a 2D grid (world frame, metres)."""

    def __init__(
        self,
        origin: npt.ArrayLike,
        resolution: float,
        h: npt.ArrayLike,
        step: float | None = None,
    ) -> None:
        """Wrap a grid.

        origin: (2,) world xy of the centre of cell [0, 0], m.
        resolution: cell size, m.
        h: (ny, nx) values indexed [iy, ix] (copied as float64).
        step: finite-difference half-step d, m; default resolution / 2.
        """
        o = np.asarray(origin, dtype=np.float64)
        if o.shape != (2,) or not np.all(np.isfinite(o)):
            raise GridFieldError(f"origin must be a finite (2,) vector, got {origin!r}")
        if not (np.isfinite(resolution) and resolution > 0):
            raise GridFieldError(f"resolution must be finite and > 0, got {resolution!r}")
        values = np.array(h, dtype=np.float64)
        if values.ndim != 2 or values.size == 0:
            raise GridFieldError(f"h must be a non-empty (ny, nx) array, got shape {values.shape}")
        if not np.all(np.isfinite(values)):
            raise GridFieldError("h contains NaN or inf")
        d = resolution / 2.0 if step is None else float(step)
        if not (np.isfinite(d) and d > 0):
            raise GridFieldError(f"step must be finite and > 0, got {step!r}")
        self.origin: FloatArray = o
        self.resolution = float(resolution)
        self.h: FloatArray = values
        self.step = d

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) of the grid."""
        ny, nx = self.h.shape
        return int(ny), int(nx)

    def _check(self, xy: npt.ArrayLike) -> FloatArray:
        p = np.asarray(xy, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2:
            raise GridFieldError(f"xy must have shape (N, 2), got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise GridFieldError("xy contains NaN or inf")
        return p

    def _bilinear(self, p: FloatArray) -> FloatArray:
        ny, nx = self.h.shape
        f = (p - self.origin) / self.resolution
        fx = np.clip(f[:, 0], 0.0, nx - 1)
        fy = np.clip(f[:, 1], 0.0, ny - 1)
        i0 = np.minimum(np.floor(fx).astype(np.intp), max(nx - 2, 0))
        j0 = np.minimum(np.floor(fy).astype(np.intp), max(ny - 2, 0))
        i1 = np.minimum(i0 + 1, nx - 1)
        j1 = np.minimum(j0 + 1, ny - 1)
        tx = fx - i0
        ty = fy - j0
        h = self.h
        top = (1.0 - tx) * h[j0, i0] + tx * h[j0, i1]
        bottom = (1.0 - tx) * h[j1, i0] + tx * h[j1, i1]
        out: FloatArray = (1.0 - ty) * top + ty * bottom
        return out

    def value(self, xy: npt.ArrayLike) -> FloatArray:
        """H at world points ``xy`` (N, 2), m -> (N,) float64."""
        return self._bilinear(self._check(xy))

    def _gradient(self, p: FloatArray) -> FloatArray:
        d = self.step
        ex = np.array([d, 0.0])
        ey = np.array([0.0, d])
        g = np.empty_like(p)
        g[:, 0] = (self._bilinear(p + ex) - self._bilinear(p - ex)) / (2.0 * d)
        g[:, 1] = (self._bilinear(p + ey) - self._bilinear(p - ey)) / (2.0 * d)
        return g

    def gradient(self, xy: npt.ArrayLike) -> FloatArray:
        """Grad h at world points ``xy`` (N, 2), m -> (N, 2) float64 (dh/dx, dh/dy), 1/m."""
        return self._gradient(self._check(xy))

    def value_and_gradient(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """H (N,) and grad_h (N, 2), float64, at world points ``xy`` (N, 2), m."""
        p = self._check(xy)
        return self._bilinear(p), self._gradient(p)
