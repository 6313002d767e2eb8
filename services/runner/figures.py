"""PNG figures of a run (matplotlib, Agg backend; pure: records in, files out)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.patches import Circle, Polygon

from services.runner.record import RunRecord

UNSAFE = "#d6336c"  # h < 0
CAUTIOUS = "#f59f00"  # h below the cutoff


@dataclass(frozen=True)
class GridSnapshot:
    """A CBF grid at one time, for drawing."""

    t: float
    origin: tuple[float, float]
    resolution: float
    h: np.ndarray
    """float32 (ny, nx) indexed [iy, ix]"""
    cutoff: float
    mode: str
    object_id: np.ndarray | None = None
    """int32 (ny, nx): object attaining the minimum, -1 none"""
    consistency: dict[int, float] | None = None
    """E[v] of each mapped object when the grid was built (the library of its frame)"""
    frame_seq: int = -1
    """the frame the grid answers (-1: not known)"""


def _footprint(box: tuple[float, float, float, float, float]) -> np.ndarray:
    cx, cy, th, sx, sy = box
    c, s = np.cos(th), np.sin(th)
    corners = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]]) / 2.0
    out: np.ndarray = corners @ np.array([[c, s], [-s, c]]) + [cx, cy]
    return out


def draw_grid(ax: Axes, g: GridSnapshot, heat: bool = True) -> None:
    """Heat map of h with the unsafe (h = 0) and cautious (h = cutoff) contours."""
    ny, nx = g.h.shape
    xs = g.origin[0] + g.resolution * np.arange(nx)
    ys = g.origin[1] + g.resolution * np.arange(ny)
    if heat:
        ext = (
            xs[0] - g.resolution / 2,
            xs[-1] + g.resolution / 2,
            ys[0] - g.resolution / 2,
            ys[-1] + g.resolution / 2,
        )
        # only where h is below the cutoff: beyond it the CBF says nothing
        shown = np.ma.masked_where(g.h >= g.cutoff - 1e-3, g.h)
        ax.imshow(
            shown,
            origin="lower",
            extent=ext,
            cmap="magma",
            alpha=0.45,
            vmin=float(min(g.h.min(), -0.5)),
            vmax=g.cutoff,
            interpolation="nearest",
        )
    if nx > 1 and ny > 1:
        ax.contourf(xs, ys, g.h, levels=[-1e9, 0.0], colors=[UNSAFE], alpha=0.25)
        ax.contour(xs, ys, g.h, levels=[0.0], colors=[UNSAFE], linewidths=1.6)
        ax.contour(xs, ys, g.h, levels=[g.cutoff - 1e-3], colors=[CAUTIOUS], linewidths=1.2)


def draw_scene(ax: Axes, rec: RunRecord, upto: float | None = None) -> None:
    """Draw the scene at time ``upto`` (default: the end), both paths and the goal."""
    rows = [r for r in rec.truth if upto is None or r.t <= upto + 1e-9]
    if rows:
        for name, box in rows[-1].boxes.items():
            ax.add_patch(
                Polygon(
                    _footprint(box),
                    closed=True,
                    fill=True,
                    fc="#adb5bd",
                    ec="#343a40",
                    lw=1.0,
                    zorder=3,
                )
            )
            if not name.startswith("wall"):
                ax.annotate(name, (box[0], box[1]), ha="center", va="center", fontsize=7, zorder=4)
        xy = np.array([[r.x, r.y] for r in rows])
        ax.plot(xy[:, 0], xy[:, 1], "-", color="#1c7ed6", lw=1.8, label="ground truth", zorder=5)
        ax.add_patch(
            Circle(
                (xy[-1, 0], xy[-1, 1]), rec.robot_radius, fc="none", ec="#1c7ed6", lw=1.2, zorder=5
            )
        )
    est = np.array([[p.x, p.y] for p in rec.poses if upto is None or p.t <= upto + 1e-9])
    if len(est):
        ax.plot(est[:, 0], est[:, 1], "--", color="#2b8a3e", lw=1.0, label="estimate", zorder=5)
    ax.plot(*rec.goal, marker="*", ms=14, color="#e8590c", zorder=6, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def _limits(ax: Axes, rec: RunRecord) -> None:
    pts = [(r.x, r.y) for r in rec.truth] + [rec.goal]
    if rec.truth:
        for box in rec.truth[-1].boxes.values():
            pts += [tuple(p) for p in _footprint(box)]
    a = np.array(pts)
    lo, hi = a.min(axis=0) - 0.8, a.max(axis=0) + 0.8
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])


def top_down(rec: RunRecord, grid: GridSnapshot | None, path: Path, title: str) -> None:
    """Top-down view: CBF heat map, unsafe and cautious regions, objects, path."""
    fig, ax = plt.subplots(figsize=(8, 6), dpi=110)
    if grid is not None:
        draw_grid(ax, grid)
    draw_scene(ax, rec)
    planned = [p for p in rec.paths if p["status"] == "ok"]
    if planned:  # the last global path the planner made
        way = np.asarray(planned[-1]["waypoints"], dtype=np.float64)
        ax.plot(
            way[:, 0],
            way[:, 1],
            "--",
            color="tab:purple",
            lw=1.2,
            label=f"last global path ({len(rec.paths)} planned)",
        )
    _limits(ax, rec)
    ax.plot([], [], color=UNSAFE, label="unsafe (h = 0)")
    ax.plot([], [], color=CAUTIOUS, label="cautious (h = cutoff)")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def regions_over_time(
    rec: RunRecord,
    grids: list[GridSnapshot],
    path: Path,
    title: str,
    captions: list[str] | None = None,
) -> None:
    """Up to four CBF snapshots (evenly spread unless chosen), each with the path so far."""
    mapped = [g for g in grids if g.consistency] or grids
    picks = (
        mapped
        if len(mapped) <= 4
        else [mapped[i] for i in np.linspace(0, len(mapped) - 1, 4).astype(int)]
    )
    n = max(1, len(picks))
    xy = np.array([[r.x, r.y] for r in rec.truth] + [list(rec.goal)])
    wide = np.ptp(xy[:, 0]) > 2.0 * max(np.ptp(xy[:, 1]), 2.0)
    cols = 2 if wide and n > 2 else n
    rows = (n + cols - 1) // cols
    size = (6.0 * cols, 3.0 * rows) if wide else (4.2 * cols, 4.2 * rows)
    fig, axes = plt.subplots(rows, cols, figsize=size, dpi=100, squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    for k, (ax, g) in enumerate(zip(axes.ravel(), picks, strict=False)):
        draw_grid(ax, g)
        draw_scene(ax, rec, upto=g.t)
        _limits(ax, rec)
        caption = f" ({captions[k]})" if captions and k < len(captions) else ""
        ax.set_title(f"t = {g.t:.1f} s{caption}", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def consistency_plot(rec: RunRecord, path: Path, title: str) -> None:
    """E[v] of every mapped object over time, with the pruning threshold."""
    fig, ax = plt.subplots(figsize=(8, 4), dpi=110)
    ids = sorted({o.id for o in rec.objects})
    for i in ids:
        rows = [o for o in rec.objects if o.id == i]
        if rows[0].class_name == "wall":
            ax.plot([o.t for o in rows], [o.consistency for o in rows], color="#adb5bd", lw=0.8)
            continue
        ax.plot(
            [o.t for o in rows],
            [o.consistency for o in rows],
            lw=1.6,
            label=f"{i}: {rows[0].class_name}",
        )
    ax.plot([], [], color="#adb5bd", lw=0.8, label="walls")
    ax.axhline(0.4, color="k", ls=":", lw=1.0, label="pruning (0.4)")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("consistency E[v]")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, ncol=2, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
