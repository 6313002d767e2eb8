"""Helpers shared by the tests: free loopback ports, waiting on conditions, a stack's
readiness, a one-service stack file."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import httpx

from services.foundation.stack_process import free_port as free_port

T = TypeVar("T")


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


def ping_stack(
    path: Path, name: str = "test", *, namespace: str | None = None, ping: str = ""
) -> str:
    """Write to ``path`` a stack file of one service, ``services.ping`` (never restarted),
    with its router and API on free loopback ports; return the API's base URL.

    ``namespace`` sets the stack's namespace; ``ping`` is TOML added to the ping service's
    table (e.g. ``args``, ``ready_timeout``).
    """
    api_port = free_port()
    top = "" if namespace is None else f'namespace = "{namespace}"\n'
    path.write_text(
        f'name = "{name}"\n{top}'
        f'[router]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n'
        f"[api]\nport = {api_port}\n"
        f'[[services]]\nname = "ping"\nmodule = "services.ping"\nrestart = "never"\n{ping}'
    )
    return f"http://127.0.0.1:{api_port}"
