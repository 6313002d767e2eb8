"""Every benchmark of `make bench` runs to completion with small arguments.

Benchmarks reach into the cores they time (the controller's, the mapper's, ...); a core
that changes can leave a benchmark calling what is no longer there, and `make bench`
would only say so when someone runs it. Nothing here looks at a time: a benchmark passes
when it exits 0 and prints its table. Slow (each bench imports its stack and measures a
few repetitions; the stack-based ones start processes): `pytest -m slow tests/bench`.
Figures go to a temporary `SEMNAV_BENCH_RESULTS`, so the recorded ones stay.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

SMALL: dict[str, list[str]] = {
    "bench_bus": ["--repeats", "5"],
    "bench_cbf": ["--repeats", "2"],
    "bench_controller": ["--repeats", "1", "--slsqp-cases", "1"],
    "bench_library": ["--repeats", "5", "--max-time", "1.0"],
    "bench_planner": ["--repeats", "2"],
    "bench_mapper": ["--frames", "3"],
    "bench_mapper_persistence": [],
    "bench_perception": ["--frames", "3", "--steps", "5", "--seeds", "1"],
    "bench_simulator": ["--frames", "3"],
    "bench_recorder": ["--messages", "10", "--repeats", "1"],
    "bench_loop": [],
    "bench_dashboard": ["--seconds", "3", "--frames", "5", "--no-browser"],
    "bench_evaluate": ["--episodes", "2"],
}
"""bench module -> the smallest arguments that still run every table."""


def test_every_bench_is_listed() -> None:
    on_disk = {p.stem for p in (ROOT / "benchmarks").glob("bench_*.py")}
    assert on_disk == set(SMALL)


@pytest.mark.slow
@pytest.mark.timeout(1800)
@pytest.mark.parametrize("bench", sorted(SMALL))
def test_bench_runs_to_completion(bench: str, tmp_path: Path) -> None:
    env = {**os.environ, "SEMNAV_BENCH_RESULTS": str(tmp_path / "results")}
    args = SMALL[bench]
    if bench == "bench_evaluate":
        args = [*args, "--out", str(tmp_path / "eval")]
    done = subprocess.run(
        [sys.executable, "-m", f"benchmarks.{bench}", *args],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=1700,
    )
    assert done.returncode == 0, f"{bench} exited {done.returncode}:\n{done.stderr[-3000:]}"
    assert done.stdout.strip(), f"{bench} printed nothing"
