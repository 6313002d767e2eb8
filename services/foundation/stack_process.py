"""A supervisor in its own process: start it on a stack file, wait until it is ready, stop it.

Used by whatever runs a whole stack for itself (``semnav run``'s closed loop, a replay's
fresh pipeline): the supervisor (``python -m services.supervisor``) is started in a new
session with its output in a log file; readiness is its HTTP API's ``GET /health``
answering ``ready``; stopping is SIGTERM (the supervisor stops its services in reverse
order), then SIGKILL after ``stop_timeout`` s.
"""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx


class StackProcessError(RuntimeError):
    """The supervisor exited before it was ready, or was not ready in time."""


def free_port() -> int:
    """A free TCP port on 127.0.0.1 (the OS's pick; free when this returns)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class StackProcess:
    """One supervisor process running ``stack_file``, its API on ``api_port``.

    ``name`` says what the stack is in error messages ("the stack", "the replay stack").
    """

    def __init__(
        self,
        stack_file: Path,
        log_file: Path,
        api_port: int,
        name: str = "the stack",
        args: tuple[str, ...] = (),
    ) -> None:
        self.stack_file = stack_file
        self.log_file = log_file
        self.api = f"http://127.0.0.1:{api_port}"
        self.name = name
        self.args = args
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        """Start the supervisor (not waiting for it); its output goes to ``log_file``."""
        with self.log_file.open("wb") as log:  # the child keeps its own copy
            self.proc = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "services.supervisor",
                    "--stack",
                    str(self.stack_file),
                    *self.args,
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )

    def wait_ready(self, timeout: float) -> None:
        """Block until the API reports the stack ready, at most ``timeout`` s of wall time.

        Raises:
            StackProcessError: the supervisor exited first (naming its log) or the
                timeout passed.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc is not None and self.proc.poll() is not None:
                raise StackProcessError(
                    f"{self.name} exited ({self.proc.returncode}); see {self.log_file}"
                )
            with contextlib.suppress(httpx.HTTPError, ValueError):  # the API is not up yet
                if httpx.get(f"{self.api}/health", timeout=1.0).json().get("ready"):
                    return
            time.sleep(0.1)
        raise StackProcessError(f"{self.name} was not ready after {timeout} s")

    def stop(self, stop_timeout: float = 60.0) -> None:
        """SIGTERM, then SIGKILL after ``stop_timeout`` s; nothing if it is not running."""
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=stop_timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
