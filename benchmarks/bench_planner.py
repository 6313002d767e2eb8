"""Global planning time: a 10 m x 10 m CBF grid at 5 cm, against one whole-grid EDT.

Run: ``python -m benchmarks.bench_planner [--repeats N]``. The grid holds 12 random
boxes (static and dynamic h, as the CBF makes them); the start and goal are opposite
corners, so Dijkstra settles nearly every cell. Rows, medians over the repeats, each as a
ratio to one ``scipy.ndimage.distance_transform_edt`` of the same 200 x 200 grid measured
in the same run (target: the planner's default <= 5x):

* planner, default (0.1 m cells): cost map (pooling, band cost, window) + MCP_Geometric
  search + line-of-sight shortening, i.e. one replan of the service;
* the same at 0.05 m (no pooling: the search on the grid itself);
* the same at 0.2 m;
* scipy.sparse.csgraph.dijkstra at 0.1 m, graph built from the same cost map (the
  alternative library; the build is part of its cost);
* one check of a kept path against a new grid (the cost map and the path's cost: what
  the service does per grid when it does not replan).

The cases are timed in turn within each repeat, so that load from other work on the
machine falls on all of them alike.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from benchmarks.common import Column, Table, interleaved, median
from services.planner.config import PlannerSettings
from services.planner.costmap import build_costmap
from services.planner.search import path_cost, plan
from tests.planner.csgraph_reference import csgraph_distance

RES = 0.05
N = 200
CUTOFF = 1.8


def grid(seed: int = 0) -> npt.NDArray[np.float32]:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:N, 0:N] * RES
    h = np.full((N, N), CUTOFF)
    for _ in range(12):
        x0, y0 = rng.uniform(1.0, 8.5, 2)
        w, d = rng.uniform(0.3, 1.2, 2)
        dx = np.maximum(np.maximum(x0 - xx, xx - (x0 + w)), 0.0)
        dy = np.maximum(np.maximum(y0 - yy, yy - (y0 + d)), 0.0)
        bias = 0.75 * (2.0 if rng.random() < 0.5 else 1.0)
        h = np.minimum(h, 3.0 * np.hypot(dx, dy) - bias)
    out: npt.NDArray[np.float32] = np.minimum(h, CUTOFF).astype(np.float32)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    h = grid()
    start_xy, goal_xy = (0.2, 0.2), (9.8, 9.8)  # m; the cost map takes them as given
    start, goal = np.array(start_xy), np.array(goal_xy)  # the search takes arrays
    blocked = ~(h > 0)

    def planner(res: float) -> Callable[[], object]:
        s = PlannerSettings(resolution=res, window_margin=0.0)

        def run() -> object:
            cmap = build_costmap(
                h, (0.0, 0.0), RES, CUTOFF, s, include=[start_xy, goal_xy], escape_from=start_xy
            )
            return plan(cmap, start, goal, s)

        return run

    s10 = PlannerSettings(window_margin=0.0)
    cmap10 = build_costmap(h, (0.0, 0.0), RES, CUTOFF, s10, include=[start_xy, goal_xy])
    kept = plan(cmap10, start, goal, s10)
    assert kept.status == "ok", kept.status

    def check() -> object:
        cmap = build_costmap(
            h, (0.0, 0.0), RES, CUTOFF, s10, include=[start_xy, goal_xy], escape_from=start_xy
        )
        return path_cost(cmap, kept.waypoints)

    edt_name = "scipy distance_transform_edt, whole grid (reference)"
    times = interleaved(
        {
            edt_name: lambda: ndimage.distance_transform_edt(~blocked),
            "planner, default 0.1 m cells": planner(0.1),
            "planner, 0.05 m cells (the grid's own)": planner(0.05),
            "planner, 0.2 m cells": planner(0.2),
            "scipy csgraph Dijkstra, 0.1 m (graph build + search)": lambda: csgraph_distance(
                cmap10, cmap10.cell(start), cmap10.cell(goal)
            ),
            "check of a kept path (cost map + path cost), 0.1 m": check,
        },
        args.repeats,
    )
    ms = {k: 1e3 * median(v) for k, v in times.items()}
    edt = ms.pop(edt_name)
    table = Table(
        [Column("case", 56, align="<"), Column("median ms", 10, ".2f"), Column("x EDT", 7, ".2f")],
        title=f"10 m x 10 m at 5 cm ({N} x {N}), corner to corner, {args.repeats} repeats",
    )
    table.row(edt_name, edt, 1.0)
    for name, t in ms.items():
        table.row(name, t, t / edt)
    print(
        f"path: {kept.waypoints.shape[0]} waypoints, {kept.length:.2f} m, "
        f"cost {kept.cost:.2f} (cell path {kept.cells} cells)"
    )


if __name__ == "__main__":
    main()
