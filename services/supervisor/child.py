"""One supervised service: its book-keeping, and how a ``--set`` value is passed to it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from schemas.messages import ServiceStatus
from services.bus import Latest
from services.foundation.stack import ServiceSpec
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
    restart_at: float | None = None
    resume_at: float | None = None
    exit_code: int | None = None
    status: Latest[ServiceStatus] | None = None
    history: list[str] = field(default_factory=list)

    @property
    def pid(self) -> int | None:
        """The child's process id (None: not running)."""
        return self.proc.pid if self.proc is not None and self.proc.poll() is None else None


def set_value(v: Any) -> str:
    """A ``--set`` value as the service's TOML-literal parser reads it.

    A top-level string goes raw (``mode=geometric``: the runtime's ``parse_value`` reads
    it as the string); every other value, strings inside lists and tables too, as its
    TOML literal.
    """
    return v if isinstance(v, str) else toml_value(v)
