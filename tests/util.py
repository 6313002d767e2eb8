"""Helpers shared by the tests: free loopback ports, waiting on conditions, a stack's
readiness."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from typing import TypeVar

import httpx

T = TypeVar("T")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(
    predicate: Callable[[], T | None], timeout: float, what: str, interval: float = 0.02
) -> T:
    """Poll ``predicate`` until it returns something truthy; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


def stack_ready(api: str) -> bool:
    """Whether the supervisor at ``api`` (``http://127.0.0.1:PORT``) says ready on
    /health; False while it is not answering yet."""
    try:
        return bool(httpx.get(api + "/health", timeout=2.0).json()["ready"])
    except httpx.HTTPError:
        return False
