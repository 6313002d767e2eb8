"""The closed loop as a whole: issue 16's figures 5 (lockstep) and 7 (realtime, 10 Hz).

    python -m benchmarks.bench_loop [--scenario narrow_gap] [--rate 10] [--only lockstep|realtime]

Figure 5: one lockstep run; the loop period (1 / loop_rate_hz) over the simulator's own
stage (``stage_ms.simulator`` median, step and render) from the same run.json.

Figure 7: one realtime run with the dashboard at ``simulator.rate = 10`` Hz (twice the
paper's 5 Hz). A step is on time when its frame is published before the next step is due
(wall time of frame k - wall time of frame 0 < (k + 1) / rate, on the simulator's
schedule); frame to command p99 is compared with one period (100 ms).
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
from pathlib import Path

from benchmarks.common import median, record
from services.runner.config import RunSettings
from services.runner.run import Run


def lockstep(scenario: str, out: Path) -> None:
    run = Run(RunSettings(scenario=scenario, out=out), progress=False)
    summary = run.execute()
    period = 1e3 / float(summary["loop_rate_hz"])
    stages = summary["stage_ms"]
    sim = float(stages["simulator"]["median"])
    print(
        f"lockstep {scenario}: {summary['loop_rate_hz']:.1f} steps/s, period {period:.1f} ms, "
        f"simulator stage {sim:.1f} ms -> ratio {period / sim:.2f}"
    )
    for name, st in stages.items():
        print(f"  stage {name:<11} median {st['median']:7.2f} ms  p99 {st['p99']:7.2f} ms")
    record("5", period / sim, f"{scenario}: period {period:.1f} ms, simulator {sim:.1f} ms")


def realtime(scenario: str, out: Path, rate: float) -> None:
    settings = RunSettings(
        scenario=scenario,
        out=out,
        clock="realtime",
        dashboard=True,
        set={"simulator": {"rate": rate}},
    )
    run = Run(settings, progress=False)
    summary = run.execute()
    rec = run.record
    assert rec is not None
    walls = [t.wall_time for t in rec.truth]
    t0 = walls[0]
    on_time = sum(1 for k, w in enumerate(walls) if w - t0 < (k + 1) / rate)
    p99 = float(summary["latency_ms"]["p99"])
    periods = [b - a for a, b in itertools.pairwise(walls)]
    print(
        f"realtime {scenario} at {rate:g} Hz with the dashboard: {len(walls)} steps, "
        f"{on_time} on time, loop {summary['loop_rate_hz']:.2f} Hz, step period median "
        f"{1e3 * median(periods):.1f} ms, frame to command median "
        f"{summary['latency_ms']['median']:.1f} ms p99 {p99:.1f} ms; reached goal "
        f"{summary['reached_goal']}, collisions {summary['collisions']}"
    )
    record("7", on_time / len(walls), f"{on_time}/{len(walls)} on time at {rate:g} Hz")
    record("7b", p99 / (1e3 / rate), f"frame-to-command p99 {p99:.1f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="narrow_gap")
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--only", choices=["lockstep", "realtime"])
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if args.only in (None, "lockstep"):
            lockstep(args.scenario, Path(tmp) / "lockstep")
        if args.only in (None, "realtime"):
            realtime(args.scenario, Path(tmp) / "realtime", args.rate)


if __name__ == "__main__":
    main()
