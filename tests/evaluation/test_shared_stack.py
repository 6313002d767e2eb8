"""A stack reset over the wire (Reset/1) gives exactly the run of a freshly started one.

The same lockstep run is made twice: on a fresh stack of its own, and on a shared stack
after that stack ran another scenario with other settings (another map mode, seed and
scene). ``trajectory.csv`` and ``objects.csv`` must be byte for byte the same, and the
shared stack's processes must be the ones it started with (reset, not restarted).
"""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from services.runner.config import RunSettings
from services.runner.evaluation.episodes import PATIENT_LOCKSTEP
from services.runner.run import Run
from services.runner.shared import SharedStack
from services.runner.stack import available_services, stack_services


def _settings(scenario: str, out: Path, **kw: object) -> RunSettings:
    return RunSettings.model_validate(
        {"scenario": scenario, "out": out, "max_time": 5.0, "set": PATIENT_LOCKSTEP, **kw}
    )


def _api(stack: SharedStack) -> str:
    return f"http://127.0.0.1:{stack.api_port}"


def _pids(stack: SharedStack) -> dict[str, int]:
    rows = httpx.get(f"{_api(stack)}/services", timeout=5.0).json()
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


def test_a_service_that_does_not_answer_a_reset_is_restarted_and_the_reset_retried(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Class F of the evaluation: a hung service (here frozen with SIGSTOP) does not end
    the shared stack; the reset restarts it through the supervisor and resets again."""
    shared = SharedStack(tmp_path / "stacks", ("simulator", "controller"), ready_timeout=120.0)
    # no run between these resets, so no frame is in flight: nothing for quiesce to wait for
    # (it would wait its whole timeout for a command the paused, unstarted loop never sends)
    monkeypatch.setattr(shared, "quiesce", lambda: True)
    shared.start()
    try:
        shared.reset({})
        before = _pids(shared)
        r = httpx.post(f"{_api(shared)}/services/controller/freeze", timeout=10.0)
        r.raise_for_status()
        run_id = shared.reset({}, timeout=3.0)
        assert shared.restarted == ["controller"]
        after = _pids(shared)
        assert after["simulator"] == before["simulator"]  # reset, not restarted
        assert after["controller"] != before["controller"]
        rows = httpx.get(f"{_api(shared)}/services", timeout=5.0).json()
        ctrl = next(row for row in rows if row["name"] == "controller")
        assert ctrl["restarts"] == 1 and ctrl["state"] == "running"
        assert run_id.endswith("-3")  # the first reset, the one not answered, the retry
        shared.reset({}, timeout=30.0)  # and the stack goes on as before
        assert shared.restarted == ["controller"]
    finally:
        shared.stop()
