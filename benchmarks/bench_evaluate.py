"""Evaluation throughput: the same episodes on 1 and on 2 Dask workers, side by side.

Run: `python -m benchmarks.bench_evaluate [--episodes N] [--out DIR]`.

Both runs evaluate the same N episodes (gap and push scenes, object-aware, nominal and
high noise; 4 by default) on a LocalCluster, one after the other in this process. The
table gives, per worker count: wall time, episodes per hour, the median episode's wall
time, its own lockstep run time (run.json ``wall_time``: the drive loop from the clock's
start to the scenario's end) and the overhead (the rest: stack start and stop, figures,
bookkeeping) as a fraction of the run; and the throughput of 2 workers as a ratio to 1
(targets: overhead <= 10 % of the run, 2 workers >= 1.6 x). Rows of both runs are
checked identical except the wall-time columns.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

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
    for workers in (1, 2):
        out = base / f"w{workers}"
        s = EvaluationSettings(
            families="gap,push",
            scenes_per_family=scenes,
            seed=0,
            controllers="object-aware",
            noise="nominal,high",
            workers=workers,
            out=out,
            time_limit_factor=2.0,
        )
        summary = evaluate(s)
        results[workers] = summary["throughput"]
        tables[workers] = [
            {k: v.replace(str(out.resolve()), "OUT") for k, v in r.items() if k not in WALL_COLUMNS}
            for r in read_csv(out / "episodes.csv")
        ]
    n = len(tables[1])
    print(f"\n{n} episodes (gap, push; object-aware; nominal, high), LocalCluster")
    table = Table(
        [
            Column("workers", 7),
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
    ratio = results[2]["episodes_per_hour"] / results[1]["episodes_per_hour"]
    print(
        f"throughput 2 workers / 1 worker: {ratio:.2f}x (target >= 1.6x); overhead "
        f"target <= 10 % of the run"
    )
    print(f"rows identical with 1 and 2 workers: {tables[1] == tables[2]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
