"""A stack reset over the wire (Reset/1) gives exactly the run of a freshly started one.

The same lockstep run is made twice: on a fresh stack of its own, and on a shared stack
after that stack ran another scenario with other settings (another map mode, seed and
scene). ``trajectory.csv`` and ``objects.csv`` must be byte for byte the same, and the
shared stack's processes must be the ones it started with (reset, not restarted).
"""

from __future__ import annotations

from pathlib import Path

import httpx

from services.runner.config import RunSettings
from services.runner.evaluation.episodes import PATIENT_LOCKSTEP
from services.runner.run import Run
from services.runner.shared import SharedStack
from services.runner.stack import available_services, stack_services


def _settings(scenario: str, out: Path, **kw: object) -> RunSettings:
    return RunSettings.model_validate(
        {"scenario": scenario, "out": out, "max_time": 5.0, "set": PATIENT_LOCKSTEP, **kw}
    )


def _pids(stack: SharedStack) -> dict[str, int]:
    rows = httpx.get(f"http://127.0.0.1:{stack.api_port}/services", timeout=5.0).json()
    return {r["name"]: r["pid"] for r in rows}


def test_a_reset_stack_runs_exactly_as_a_fresh_one(tmp_path: Path) -> None:
    target = _settings("corridor", tmp_path / "fresh")
    Run(target, progress=False).execute()

    names = stack_services(target, available_services())
    shared = SharedStack(tmp_path / "stacks", names, ready_timeout=120.0)
    shared.start()
    try:
        before = _pids(shared)
        other = _settings("scene_change", tmp_path / "other", seed=3, map="geometric")
        Run(other, progress=False, shared=shared).execute()
        again = target.model_copy(update={"out": tmp_path / "reset"})
        Run(again, progress=False, shared=shared).execute()
        assert _pids(shared) == before  # the same processes, reset twice
    finally:
        shared.stop()
    for name in ("trajectory.csv", "objects.csv"):
        fresh = (tmp_path / "fresh" / name).read_bytes()
        assert (tmp_path / "reset" / name).read_bytes() == fresh, name
    assert (tmp_path / "other" / "trajectory.csv").read_bytes() != fresh
    assert shared.runs == 2
