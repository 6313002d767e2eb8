"""The controller's view of the control barrier function h(x, y), and analytic references.

The controller sees the CBF only through `Barrier.value_and_gradient`; the CBF service's grid
sampler implements it, and so do the analytic barriers here (tests, benchmarks).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from services.controller.errors import ControllerError
from services.foundation.arrays import FloatArray


@runtime_checkable
class Barrier(Protocol):
    """A CBF over the world x-y plane; it does not depend on the heading."""

    def value_and_gradient(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Xy (N,2) world metres -> h (N,) float64, grad_h (N,2) float64 (per metre)."""
        ...


def evaluate_barrier(barrier: Barrier, xy: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Call `barrier` on xy (N,2) and check its answer: h (N,), grad_h (N,2), all finite.

    Raises ControllerError naming the offending output otherwise.
    """
    h, grad_h = barrier.value_and_gradient(xy)
    h = np.asarray(h, dtype=np.float64)
    grad_h = np.asarray(grad_h, dtype=np.float64)
    n = xy.shape[0]
    if h.shape != (n,):
        raise ControllerError(f"barrier h has shape {h.shape}, expected ({n},)")
    if grad_h.shape != (n, 2):
        raise ControllerError(f"barrier grad_h has shape {grad_h.shape}, expected ({n}, 2)")
    if not np.isfinite(h).all():
        raise ControllerError(f"barrier h is not finite at xy={xy[~np.isfinite(h)][0].tolist()}")
    if not np.isfinite(grad_h).all():
        bad = ~np.all(np.isfinite(grad_h), axis=1)
        raise ControllerError(f"barrier grad_h is not finite at xy={xy[bad][0].tolist()}")
    return h, grad_h


@dataclass(frozen=True, eq=False)
class BarrierSample:
    """`evaluate_barrier`'s answer at one point, kept for a later batch that contains it.

    A barrier's value at a point does not depend on the other points of a batch, so the
    batch need not evaluate the point again.
    """

    xy: FloatArray
    """The point (2,) world metres."""
    h: FloatArray
    """h there (1,)."""
    grad_h: FloatArray
    """grad h there (1,2) (per metre)."""


def sample_barrier(barrier: Barrier, xy: FloatArray) -> BarrierSample:
    """`evaluate_barrier` at the one point xy (2,); raises ControllerError like it."""
    point = np.array(xy[:2], dtype=np.float64)
    h, grad_h = evaluate_barrier(barrier, point[None, :])
    return BarrierSample(point, h, grad_h)


@dataclass(frozen=True)
class DiskBarrier:
    """Analytic CBF of disk obstacles, shaped like the paper's (docs/math.md section 2).

    `h(p) = min(min_i slope * (||p - c_i|| - r_i) - bias, cutoff)`; the zero contour lies at
    `r_i + bias/slope` from each centre. `cutoff = inf` gives a smooth barrier (away from the
    centres and from ties between disks).
    """

    centres: tuple[tuple[float, float], ...]
    """Disk centres (world x, y), metres."""
    radii: tuple[float, ...]
    """Disk radii, metres (the obstacle surface)."""
    slope: float = 1.0
    """Slope of h per metre of distance from the surface (paper: lambda_c E[v])."""
    bias: float = 0.0
    """Offset subtracted from the scaled distance (paper: b = 0.75, in units of h)."""
    cutoff: float = float("inf")
    """Upper clip of h (paper: theta_cutoff = 1.8)."""

    def __post_init__(self) -> None:
        if len(self.centres) != len(self.radii) or not self.centres:
            raise ControllerError("DiskBarrier needs as many radii as centres, at least one")

    def value_and_gradient(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Xy (N,2) world metres -> h (N,), grad_h (N,2)."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        c = np.asarray(self.centres, dtype=np.float64)  # (M,2)
        r = np.asarray(self.radii, dtype=np.float64)  # (M,)
        d = p[:, None, :] - c[None, :, :]  # (N,M,2)
        dist = np.linalg.norm(d, axis=2)  # (N,M)
        values = self.slope * (dist - r[None, :]) - self.bias
        nearest = np.argmin(values, axis=1)
        rows = np.arange(p.shape[0])
        h = values[rows, nearest]
        dn = d[rows, nearest]
        norm = np.maximum(dist[rows, nearest], 1e-12)[:, None]
        grad = self.slope * dn / norm
        clipped = h >= self.cutoff
        h = np.where(clipped, self.cutoff, h)
        grad[clipped] = 0.0
        return h, grad
