"""Evaluation throughput: the same episodes on fresh and on reset stacks, 1 and 2 workers.

Run: `python -m benchmarks.bench_evaluate [--episodes N] [--out DIR]`.

Four runs evaluate the same N episodes (gap and push scenes, object-aware, nominal and
high noise; 4 by default) on a LocalCluster, one after the other in this process: 1
worker with a fresh stack per episode (``--fresh-stacks``), 1 worker with one stack per
task reset over the wire between episodes drawing every episode's top_down.png
(``--figures all``) and drawing it for the failed ones only (the default), and 2 workers
(reset, default figures). The table gives, per run: wall
time, episodes per hour, the median episode's wall time, its own lockstep run time
(run.json ``wall_time``: the drive loop from the clock's start to the scenario's end)
and the overhead (the rest: stack start or reset, figures, bookkeeping) as a fraction of
the run; and the ratios reset / fresh, figures for failures only / for all, and 2 workers / 1
worker (targets: overhead <= 10 % of the run, 2 workers >= 1.6 x). Rows of all runs are
checked identical except the wall-time columns.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Literal

from benchmarks.common import Column, Table
from services.runner.evaluation.config import EvaluationSettings
from services.runner.evaluation.episodes import WALL_COLUMNS
from services.runner.evaluation.evaluate import evaluate, read_csv


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=4, help="2, 4, 6, ... (<= 12)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    scenes = max(1, args.episodes // 4)
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_eval_"))
    results = {}
    tables = {}
    runs: dict[str, tuple[int, bool, Literal["failures", "all"]]] = {
        "1 fresh": (1, True, "failures"),
        "1 reset all figures": (1, False, "all"),
        "1 reset": (1, False, "failures"),
        "2 reset": (2, False, "failures"),
    }
    for name, (workers, fresh, figures) in runs.items():
        out = base / name.replace(" ", "-")
        s = EvaluationSettings(
            families=["gap", "push"],
            scenes_per_family=scenes,
            seed=0,
            controllers=["object-aware"],
            noise=["nominal", "high"],
            workers=workers,
            out=out,
            time_limit_factor=2.0,
            fresh_stacks=fresh,
            figures=figures,
        )
        summary = evaluate(s)
        results[name] = summary["throughput"]
        tables[name] = [
            {k: v.replace(str(out.resolve()), "OUT") for k, v in r.items() if k not in WALL_COLUMNS}
            for r in read_csv(out / "episodes.csv")
        ]
    n = len(tables["1 fresh"])
    print(f"\n{n} episodes (gap, push; object-aware; nominal, high), LocalCluster")
    table = Table(
        [
            Column("run", 19),
            Column("wall s", 8, ".1f"),
            Column("ep/h", 7, ".1f"),
            Column("episode s", 9, ".1f"),
            Column("run s", 7, ".1f"),
            Column("overhead s", 10, ".1f"),
            Column("overhead/run", 12, lambda v: f"{v:.0f}%"),
        ]
    )
    for w, t in results.items():
        table.row(
            w,
            t["wall_time"],
            t["episodes_per_hour"],
            t["episode_wall_time_median"],
            t["run_wall_time_median"],
            t["overhead_median"],
            100 * t["overhead_over_run_median"],
        )
    eph = {k: t["episodes_per_hour"] for k, t in results.items()}
    print(
        f"throughput reset / fresh stacks (1 worker): {eph['1 reset'] / eph['1 fresh']:.2f}x; "
        f"figures for failures only / for all (1 worker, reset): "
        f"{eph['1 reset'] / eph['1 reset all figures']:.2f}x; "
        f"2 workers / 1 worker (reset): {eph['2 reset'] / eph['1 reset']:.2f}x (target >= 1.6x); "
        "overhead target <= 10 % of the run"
    )
    same = all(rows == tables["1 fresh"] for rows in tables.values())
    print(f"rows identical in all {len(tables)} runs: {same}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
