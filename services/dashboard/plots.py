"""Live plots rendered to RGB images with matplotlib's Agg canvas (no pyplot, no window).

Only the render loop calls these, at ``plot_rate``; each call builds a fresh figure so
the functions are pure (same series in, same pixels out).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray

from services.dashboard.errors import DashboardError

Series = tuple[NDArray[np.float64], NDArray[np.float64]]
"""(t, v): sim time, s, and values, equal lengths."""


def render_plot(
    series: Mapping[str, Series],
    *,
    title: str,
    ylabel: str,
    width: int,
    height: int,
    colors: Mapping[str, tuple[int, int, int]] | None = None,
    ylim: tuple[float, float] | None = None,
    hlines: Mapping[str, float] | None = None,
) -> NDArray[np.uint8]:
    """An RGB image (height, width, 3) uint8 of line plots over sim time.

    ``series`` maps a legend label to ``(t, v)``; ``colors`` optionally maps labels to
    RGB 0-255; ``hlines`` draws dashed horizontal reference lines (label -> y). With no
    data the plot says "no data yet".
    """
    if width < 50 or height < 50:
        raise DashboardError(f"width, height: {width}x{height}, need at least 50x50 px")
    dpi = 100.0
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("sim time (s)", fontsize=8)
    ax.set_ylabel(ylabel, fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, alpha=0.3)
    drawn = 0
    for label, (t, v) in series.items():
        if t.shape != v.shape:
            raise DashboardError(f"series {label!r}: t {t.shape} and v {v.shape} differ")
        if t.size == 0:
            continue
        rgb = None if colors is None or label not in colors else colors[label]
        color = None if rgb is None else tuple(c / 255.0 for c in rgb)
        ax.plot(t, v, label=label, color=color, linewidth=1.2)
        drawn += 1
    for label, y in (hlines or {}).items():
        ax.axhline(y, linestyle="--", linewidth=0.8, color="0.4")
        ax.annotate(
            label,
            xy=(0.01, y),
            xycoords=("axes fraction", "data"),
            fontsize=6,
            color="0.3",
            va="bottom",
        )
    if ylim is not None:
        ax.set_ylim(*ylim)
    if drawn == 0:
        ax.text(
            0.5,
            0.5,
            "no data yet",
            transform=ax.transAxes,
            ha="center",
            va="center",
            fontsize=10,
            color="0.5",
        )
    elif drawn <= 10:
        ax.legend(fontsize=6, loc="best", ncol=2 if drawn > 4 else 1)
    fig.tight_layout(pad=0.4)
    canvas.draw()  # type: ignore[no-untyped-call]
    buf = np.asarray(canvas.buffer_rgba())  # type: ignore[no-untyped-call]
    return np.ascontiguousarray(buf[..., :3])
