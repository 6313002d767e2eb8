"""Fixtures shared by the multi-process tests."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from services.bus import Bus, BusConfig, open_bus
from services.bus.config import RouterConfig
from services.bus.zenoh_bus import Router
from tests.util import free_port


@pytest.fixture
def router() -> Iterator[str]:
    """An embedded zenoh router on a free loopback port; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    r = Router(RouterConfig(listen=[endpoint]))
    yield endpoint
    r.close()


@pytest.fixture
def test_bus(router: str) -> Iterator[Bus]:
    """The test's own client session on the router."""
    bus = open_bus("test", BusConfig(connect=[router]))
    yield bus
    bus.close()


class Procs:
    """Child processes started by a test; all are killed at teardown."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(self, *args: str, **kw: Any) -> subprocess.Popen[bytes]:
        p = subprocess.Popen([sys.executable, *args], start_new_session=True, **kw)
        self.procs.append(p)
        return p

    def service(self, name: str, router: str, *sets: str, **kw: Any) -> subprocess.Popen[bytes]:
        """``python -m services.<name>`` as a client of ``router``, logging warnings only,
        with one ``--set`` for each ``key=value`` of ``sets``."""
        options = [arg for item in sets for arg in ("--set", item)]
        return self.start(
            "-m", f"services.{name}", "--connect", router, "--log-level", "WARNING", *options, **kw
        )

    def supervisor(self, stack: Path, **kw: Any) -> subprocess.Popen[bytes]:
        """The supervisor of the stack file ``stack``, logging warnings only."""
        return self.start(
            "-m", "services.supervisor", "--stack", str(stack), "--log-level", "WARNING", **kw
        )

    def cleanup(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):  # already gone
                    os.killpg(p.pid, signal.SIGCONT)
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait()


@pytest.fixture
def procs() -> Iterator[Procs]:
    ps = Procs()
    yield ps
    ps.cleanup()
