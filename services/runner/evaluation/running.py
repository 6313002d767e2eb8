"""Running one episode: a guarded run on a shared or a fresh stack, its row stored.

A finished episode leaves ``episode.json`` (:data:`DONE_FILE`) in its folder, written
last, so that a resumed evaluation or a retried Dask batch skips it; a crash becomes an
``error`` row with its log instead.
"""

from __future__ import annotations

import contextlib
import json
import time
import traceback
from pathlib import Path
from typing import Any

from services.runner.config import RunSettings
from services.runner.evaluation.episodes import Episode, episode_row, error_row
from services.runner.shared import SharedStack

DONE_FILE = "episode.json"
"""The finished row of an episode in its folder (written last: its presence = done)."""


def done_row(ep: Episode) -> dict[str, Any] | None:
    """The stored row of an episode already done (not an error), else None."""
    path = Path(ep.out) / DONE_FILE
    with contextlib.suppress(OSError, ValueError):
        row: dict[str, Any] = json.loads(path.read_text())
        if row.get("end_reason") != "error" and row.get("episode") == ep.episode:
            return row
    return None


def guard(stack_pid: int) -> None:
    """Start a watchdog that stops the stack of ``stack_pid`` if this process dies.

    See :mod:`services.runner.evaluation.watchdog`.
    """
    import os
    import subprocess
    import sys

    subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.runner.evaluation.watchdog",
            str(os.getpid()),
            str(stack_pid),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )


def _guarded_run(settings: RunSettings, shared: SharedStack | None) -> Any:
    """A :class:`services.runner.run.Run` on ``shared`` or on a guarded stack of its own.

    On ``shared`` the stack is reset before the run; a stack of its own is stopped by a
    watchdog if this process dies mid-episode.
    """
    from services.runner.run import Run

    class GuardedRun(Run):
        def _start_stack(self) -> None:
            super()._start_stack()
            if self.stack is not None and self.stack.proc is not None:
                guard(self.stack.proc.pid)

    return GuardedRun(settings, progress=False, shared=shared)


def run_episode(ep: Episode, worker: str = "", shared: SharedStack | None = None) -> dict[str, Any]:
    """Run one episode on ``shared`` (reset first) or on a fresh stack.

    A crash becomes an ``error`` row with its log (``error.log`` in the folder). Never
    raises (but lets KeyboardInterrupt through).
    """
    start = time.monotonic()
    out = Path(ep.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / DONE_FILE).unlink(missing_ok=True)
    try:
        _guarded_run(ep.run_settings(), shared).execute()
        row = episode_row(ep)
    except Exception as exc:  # the episode is lost, the evaluation goes on
        log = traceback.format_exc()
        stack_log = out / "stack.log" if shared is None else shared.log_file
        if stack_log.is_file():
            log += "\n--- stack.log (last 200 lines) ---\n" + "\n".join(
                stack_log.read_text(errors="replace").splitlines()[-200:]
            )
        (out / "error.log").write_text(log)
        row = error_row(ep, f"{type(exc).__name__}: {exc}"[:300])
    if ep.record == "failures" and row.get("end_reason") == "goal_reached":
        (out / "run.mcap").unlink(missing_ok=True)  # kept for the failures only
    wall = time.monotonic() - start
    row["wall_time"] = wall
    run_wall = row.get("run_wall_time")
    row["overhead"] = None if run_wall is None else wall - float(run_wall)
    row["worker"] = worker
    tmp = out / (DONE_FILE + ".tmp")
    tmp.write_text(json.dumps(row, indent=1))
    tmp.replace(out / DONE_FILE)
    return row
