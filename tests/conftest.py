"""Fixtures shared by the multi-process tests."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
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
