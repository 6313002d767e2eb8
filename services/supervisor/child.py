"""One supervised service: its book-keeping, and how a ``--set`` value is passed to it."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal

from schemas.messages import ServiceStatus
from services.bus import Latest
from services.foundation.stack import ServiceSpec, Stack
from services.runtime import toml_value
from services.supervisor.forked import ServiceProcess

ChildState = Literal[
    "pending", "starting", "running", "frozen", "backoff", "exited", "failed", "stopped"
]


@dataclass
class Child:
    """Book-keeping of one supervised service."""

    spec: ServiceSpec
    proc: ServiceProcess | None = None
    state: ChildState = "pending"
    restarts: int = 0
    failures: int = 0
    started_at: float = 0.0
    spawned_wall: float = 0.0
    """Unix time just before its process started: a status stamped earlier is an
    earlier process's."""
    restart_at: float | None = None
    resume_at: float | None = None
    exit_code: int | None = None
    status: Latest[ServiceStatus] | None = None
    history: list[str] = field(default_factory=list)

    @property
    def pid(self) -> int | None:
        """The child's process id (None: not running)."""
        return self.proc.pid if self.proc is not None and self.proc.poll() is None else None

    def row(self, alive: bool) -> dict[str, Any]:
        """What the API shows of it; ``alive``: whether it holds its liveliness token."""
        st = self.status.peek() if self.status is not None else None
        if st is not None and st.wall_time < self.spawned_wall:
            st = None  # the previous process's
        return {
            "name": self.spec.name,
            "pid": self.pid,
            "state": self.state,
            "alive": alive,
            "restarts": self.restarts,
            "exit_code": self.exit_code,
            "restart_policy": self.spec.restart,
            "uptime": round(time.monotonic() - self.started_at, 3) if self.pid else None,
            "last_status": None
            if st is None
            else {
                "state": st.state,
                "rate_hz": st.rate_hz,
                "last_error": st.last_error,
                "counters": st.counters,
                "wall_time": st.wall_time,
                "age": round(time.time() - st.wall_time, 3),
                "run_id": st.run_id,
            },
        }


def service_arguments(stack: Stack, spec: ServiceSpec) -> list[str]:
    """The arguments of ``python -m <module>`` for ``spec`` (namespace, router, settings)."""
    cmd = ["--namespace", stack.namespace]
    for ep in stack.router.client_endpoints():
        cmd += ["--connect", ep]
    cmd += stack.router.client_args()  # credentials: names of files, no secrets
    if spec.config:
        cmd += ["--config", str(stack.base_dir / spec.config)]
    for k, v in spec.set.items():
        cmd += ["--set", f"{k}={set_value(v)}"]
    return cmd + list(spec.args)


def set_value(v: Any) -> str:
    """A ``--set`` value as the service's TOML-literal parser reads it.

    A top-level string goes raw (``mode=geometric``: the runtime's ``parse_value`` reads
    it as the string); every other value, strings inside lists and tables too, as its
    TOML literal.
    """
    return v if isinstance(v, str) else toml_value(v)
