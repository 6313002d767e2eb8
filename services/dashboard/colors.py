"""Colour maps of the dashboard (pure numpy; colours are uint8 RGB or RGBA).

* :func:`consistency_colors`: E[v] in [0, 1] -> red (inconsistent) .. yellow .. green.
* :func:`h_heatmap`: the CBF ``h`` -> RGBA image, unsafe (h < 0) in saturated reds,
  cautious (0 <= h < cutoff) from orange to pale yellow, transparent at the cutoff.
* :func:`colorize_depth`: metres -> viridis-like RGB, near bright, black = no return.
* :func:`class_color`: the class table's colour of an object class.
"""

from __future__ import annotations

import zlib

import numpy as np
from numpy.typing import ArrayLike, NDArray

from schemas.classes import CLASS_TABLE
from services.dashboard.errors import DashboardError

RGB8 = tuple[int, int, int]

CONSISTENCY_STOPS: tuple[tuple[float, RGB8], ...] = (
    (0.0, (215, 48, 39)),
    (0.5, (240, 200, 40)),
    (1.0, (26, 152, 80)),
)
"""E[v] -> colour stops: 0 red, 0.5 yellow, 1 green."""

UNSAFE_STOPS: tuple[tuple[float, RGB8], ...] = ((-1.0, (110, 0, 10)), (0.0, (230, 40, 40)))
"""h / |b| in [-1, 0) -> colour: the deepest unsafe cell dark red, h -> 0- bright red."""

CAUTIOUS_STOPS: tuple[tuple[float, RGB8], ...] = ((0.0, (250, 140, 40)), (1.0, (255, 240, 190)))
"""h / cutoff in [0, 1) -> colour: orange at the zero contour, pale yellow at the cutoff."""

DEPTH_STOPS: tuple[tuple[float, RGB8], ...] = (
    (0.0, (253, 231, 37)),
    (0.25, (94, 201, 98)),
    (0.5, (33, 145, 140)),
    (0.75, (59, 82, 139)),
    (1.0, (68, 1, 84)),
)
"""depth / depth_max -> colour, near bright yellow, far dark purple."""

ZERO_CONTOUR_COLOR: RGB8 = (200, 0, 0)
"""Colour of the h = 0 contour (boundary of the unsafe region)."""
CUTOFF_CONTOUR_COLOR: RGB8 = (255, 150, 0)
"""Colour of the h = cutoff contour (boundary of the cautious region)."""
NO_RETURN_COLOR: RGB8 = (0, 0, 0)
"""Depth pixels without a return."""


def ramp(values: ArrayLike, stops: tuple[tuple[float, RGB8], ...]) -> NDArray[np.uint8]:
    """Piecewise-linear colour map: ``values`` (any shape) -> (..., 3) uint8.

    ``stops`` are ``(position, (r, g, b))`` with increasing positions; values outside
    the first/last position take the end colours. NaN maps to the first colour.
    """
    x = np.asarray(values, dtype=np.float64)
    xs = np.array([s[0] for s in stops], dtype=np.float64)
    if xs.size < 2 or np.any(np.diff(xs) <= 0):
        raise DashboardError("stops: need at least two strictly increasing positions")
    cs = np.array([s[1] for s in stops], dtype=np.float64)
    flat = np.nan_to_num(x.ravel(), nan=xs[0])
    out = np.empty((flat.size, 3), dtype=np.float64)
    for ch in range(3):
        out[:, ch] = np.interp(flat, xs, cs[:, ch])
    return np.rint(out).astype(np.uint8).reshape((*x.shape, 3))


def consistency_colors(consistency: ArrayLike) -> NDArray[np.uint8]:
    """E[v] (any shape, clipped to [0, 1]) -> (..., 3) uint8, red .. yellow .. green."""
    return ramp(np.clip(np.asarray(consistency, dtype=np.float64), 0.0, 1.0), CONSISTENCY_STOPS)


def consistency_legend(steps: int = 5) -> list[tuple[float, RGB8]]:
    """``steps`` evenly spaced (E[v], colour) pairs from 0 to 1, for a legend."""
    if steps < 2:
        raise DashboardError(f"steps: {steps}, need at least 2")
    ev = np.linspace(0.0, 1.0, steps)
    cols = consistency_colors(ev)
    return [(float(v), (int(c[0]), int(c[1]), int(c[2]))) for v, c in zip(ev, cols, strict=True)]


def h_heatmap(
    h: NDArray[np.floating], cutoff: float, bias: float, alpha: float = 0.75
) -> NDArray[np.uint8]:
    """RGBA image (ny, nx, 4) uint8 of the CBF ``h`` (ny, nx), row iy = grid row iy.

    Unsafe cells (h < 0) are red, scaled by ``bias`` (the deepest value a CBF reaches
    inside an object is about ``-lambda_s * b``), with opacity ``alpha``; cautious cells
    (0 <= h < cutoff, up to float32 rounding) fade from orange to pale yellow and from ``alpha`` to
    ``alpha / 4``; cells at or above the cutoff (and NaN) are fully transparent.
    """
    if h.ndim != 2:
        raise DashboardError(f"h: expected (ny, nx), got shape {h.shape}")
    if not cutoff > 0.0:
        raise DashboardError(f"cutoff: {cutoff}, must be > 0")
    if not 0.0 <= alpha <= 1.0:
        raise DashboardError(f"alpha: {alpha}, must be in [0, 1]")
    hv = np.asarray(h, dtype=np.float64)
    scale = max(abs(bias), 1e-6)
    unsafe = hv < 0.0
    cautious = (hv >= 0.0) & (hv < cutoff - cutoff_tolerance(cutoff))
    out = np.zeros((*hv.shape, 4), dtype=np.uint8)
    out[unsafe, :3] = ramp(hv[unsafe] / scale, UNSAFE_STOPS)
    out[unsafe, 3] = round(255 * alpha)
    frac = hv[cautious] / cutoff
    out[cautious, :3] = ramp(frac, CAUTIOUS_STOPS)
    out[cautious, 3] = np.rint(255 * alpha * (1.0 - 0.75 * frac)).astype(np.uint8)
    return out


def cutoff_tolerance(cutoff: float) -> float:
    """Cells within this of the cutoff count as at the cutoff (h travels as float32)."""
    return 1e-6 * max(1.0, abs(cutoff))


def colorize_depth(depth: NDArray[np.floating], depth_max: float) -> NDArray[np.uint8]:
    """Depth image (H, W) in metres -> (H, W, 3) uint8; 0 (no return) and NaN are black."""
    if depth.ndim != 2:
        raise DashboardError(f"depth: expected (H, W), got shape {depth.shape}")
    if not depth_max > 0.0:
        raise DashboardError(f"depth_max: {depth_max}, must be > 0")
    d = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(d) & (d > 0.0)
    out = np.empty((*d.shape, 3), dtype=np.uint8)
    out[...] = NO_RETURN_COLOR
    out[valid] = ramp(np.clip(d[valid] / depth_max, 0.0, 1.0), DEPTH_STOPS)
    return out


def class_color(class_name: str) -> RGB8:
    """The RGB colour (0-255) of ``class_name``.

    The class table's default colour; a stable hashed colour for classes it does not list.
    """
    info = CLASS_TABLE.get(class_name)
    if info is not None:
        r, g, b = info.default_color
        return (round(r * 255), round(g * 255), round(b * 255))
    k = zlib.crc32(class_name.encode())
    return (64 + k % 160, 64 + (k >> 8) % 160, 64 + (k >> 16) % 160)


def class_colors(class_names: list[str], counts: ArrayLike) -> NDArray[np.uint8]:
    """Per-point colours (sum(counts), 3) uint8: ``counts[i]`` points of ``class_names[i]``."""
    n = np.asarray(counts, dtype=np.int64)
    if n.shape != (len(class_names),) or np.any(n < 0):
        raise DashboardError("counts: need one non-negative count per class name")
    table = np.array([class_color(c) for c in class_names], dtype=np.uint8).reshape(-1, 3)
    return np.repeat(table, n, axis=0)


def hex_color(rgb: RGB8) -> str:
    """``(r, g, b)`` -> ``"#rrggbb"``."""
    return "#{:02x}{:02x}{:02x}".format(*rgb)
