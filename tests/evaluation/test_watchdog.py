"""The watchdog stops an episode's stack (a process group) when its runner dies."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _gone(pid: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


def test_the_stack_stops_when_its_runner_is_killed(tmp_path: Path) -> None:
    pidfile = tmp_path / "pids"
    # a "runner" that starts a "stack" in its own session and its watchdog, then waits
    runner_code = textwrap.dedent(f"""
        import os, subprocess, sys, time
        stack = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"],
                                 start_new_session=True)
        subprocess.Popen([sys.executable, "-m", "services.runner.evaluation.watchdog",
                          str(os.getpid()), str(stack.pid)], start_new_session=True)
        open({str(pidfile)!r}, "w").write(str(stack.pid))
        time.sleep(600)
    """)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    runner = subprocess.Popen([sys.executable, "-c", runner_code], env=env)
    try:
        deadline = time.monotonic() + 30
        while not (pidfile.exists() and pidfile.read_text()):
            assert time.monotonic() < deadline, "the runner did not start its stack"
            time.sleep(0.05)
        stack = int(pidfile.read_text())
        assert not _gone(stack, 1.0)  # alive while the runner is
        runner.send_signal(signal.SIGKILL)
        runner.wait()
        assert _gone(stack, 10.0), "the stack outlived its runner"
    finally:
        if runner.poll() is None:
            runner.kill()
