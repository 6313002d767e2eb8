"""Services forked from the fork server behave as ``python -m`` would start them."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from services.supervisor.forked import ForkedService, ForkServer, entry_imports
from tests.util import wait_for

CHILD = "tests.supervisor.forked_child"


def test_entry_imports_are_the_top_level_imports_of_the_package_main() -> None:
    mods = entry_imports(["services.cbf", "no.such.module"])
    assert mods == ["sys", "services.cbf.config", "services.cbf.node", "services.runtime"]
    # a plain module contributes its own top-level imports
    assert entry_imports([CHILD]) == ["atexit", "json", "os", "signal", "sys", "pathlib"]


@pytest.fixture(scope="module")
def forks() -> ForkServer:
    server = ForkServer([CHILD])
    server.start()
    return server


def waiting_child(forks: ForkServer, out: Path) -> ForkedService:
    """A forked child that waits for a signal, once it has started (written ``out``)."""
    p = forks.spawn(CHILD, [str(out), "wait"], dict(os.environ))
    wait_for(out.exists, 30.0, f"the child writing {out.name} to start")
    return p


def test_a_forked_child_runs_as_main_with_its_argv_env_and_own_session(
    forks: ForkServer, tmp_path: Path
) -> None:
    out = tmp_path / "seen.json"
    env = {**os.environ, "FORKED_CHILD_MARKER": "m1"}
    p = forks.spawn(CHILD, [str(out), "3"], env)
    assert p.wait(timeout=30) == 3 and p.poll() == 3 and p.returncode == 3
    seen = json.loads(out.read_text())
    assert seen["name"] == "__main__"
    assert seen["argv"] == [str(out), "3"]
    assert seen["marker"] == "m1"
    assert seen["pid"] == p.pid == seen["pgid"] == seen["sid"]  # setsid: own group
    assert out.with_suffix(".atexit").read_text() == "ran"  # as at a python -m exit


def test_ps_shows_the_forked_child_as_its_python_m_command(
    forks: ForkServer, tmp_path: Path
) -> None:
    out = tmp_path / "seen.json"
    p = waiting_child(forks, out)
    try:
        cmdline = Path(f"/proc/{p.pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        assert cmdline.strip() == f"{sys.executable} -m {CHILD} {out} wait"
    finally:
        p.kill()
        p.wait(timeout=30)


def test_a_forked_child_reports_signals_and_wait_times_out(
    forks: ForkServer, tmp_path: Path
) -> None:
    p = waiting_child(forks, tmp_path / "seen.json")
    assert p.poll() is None
    with pytest.raises(subprocess.TimeoutExpired):
        p.wait(timeout=0.05)
    os.kill(p.pid, signal.SIGSTOP)  # a freeze is not an exit
    assert p.poll() is None
    os.kill(p.pid, signal.SIGCONT)
    p.terminate()
    assert p.wait(timeout=30) == -signal.SIGTERM
    p.kill()  # after the exit: a no-op, as Popen's
    q = waiting_child(forks, tmp_path / "q.json")
    q.kill()
    assert q.wait(timeout=30) == -signal.SIGKILL
    assert not (tmp_path / "q.atexit").exists()  # SIGKILL: no atexit, as for any process
