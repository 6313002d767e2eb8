"""One supervised service: its book-keeping, and how a ``--set`` value is passed to it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from schemas.messages import ServiceStatus
from services.bus import Latest
from services.foundation.stack import ServiceSpec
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


def set_value(v: Any, top: bool = True) -> str:
    """A ``--set`` value as the service's TOML-literal parser reads it.

    A top-level string goes raw (``mode=geometric``), strings inside lists and tables quoted.
    """
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return v if top else '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(set_value(x, False) for x in v) + "]"
    if isinstance(v, dict):
        items = (f'"{k}" = {set_value(x, False)}' for k, x in v.items())
        return "{ " + ", ".join(items) + " }"
    raise TypeError(f"cannot pass {type(v).__name__} as --set value")
