"""The service-health table: liveliness tokens plus each service's newest ServiceStatus.

Pure; times are the caller's monotonic seconds.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from schemas.messages import STATUS_STALE_AFTER, ServiceStatus


@dataclass(frozen=True)
class HealthRow:
    """One service as the health panel shows it."""

    service: str
    alive: bool
    """Its liveliness token is present."""
    state: str
    """``starting|running|degraded|stopping`` from its status, ``down`` without a token,
    ``no status`` with a token but no status yet, ``stale`` when the status is old."""
    rate_hz: float | None
    """Main-loop output rate from its last status (None without one)."""
    received: int
    rejected: int
    errors: int
    last_error: str | None
    status_age: float | None
    """Seconds since its last status arrived (None without one)."""

    @property
    def ok(self) -> bool:
        """Alive, status fresh, running, no rejected messages and no errors."""
        return self.alive and self.state == "running" and self.rejected == 0 and self.errors == 0


class HealthTable:
    """Who is up, how fast, and what went wrong, per service."""

    def __init__(
        self, expected: Iterable[str] = (), status_timeout: float = STATUS_STALE_AFTER
    ) -> None:
        self.expected = tuple(expected)
        self.status_timeout = status_timeout
        self._status: dict[str, tuple[ServiceStatus, float]] = {}
        self._alive: set[str] = set()
        self.version = 0

    def update_status(self, msg: ServiceStatus, now: float) -> None:
        """Record a status received at monotonic time ``now`` (s)."""
        self._status[msg.service] = (msg, now)
        self.version += 1

    def set_alive(self, services: Iterable[str]) -> None:
        """Replace the set of services holding a liveliness token."""
        alive = set(services)
        if alive != self._alive:
            self._alive = alive
            self.version += 1

    def rows(self, now: float) -> list[HealthRow]:
        """Expected services first (in the order given), then any other seen, by name."""
        names = list(self.expected)
        others = sorted((set(self._status) | self._alive) - set(names))
        return [self._row(n, now) for n in names + others]

    def _row(self, name: str, now: float) -> HealthRow:
        alive = name in self._alive
        entry = self._status.get(name)
        if entry is None:
            return HealthRow(
                name, alive, "no status" if alive else "down", None, 0, 0, 0, None, None
            )
        msg, t = entry
        age = now - t
        c = msg.counters
        if not alive:
            state = "down"
        elif age > self.status_timeout:
            state = "stale"
        else:
            state = msg.state
        return HealthRow(
            service=name,
            alive=alive,
            state=state,
            rate_hz=msg.rate_hz,
            received=int(c.get("received", 0)),
            rejected=int(c.get("rejected", 0)),
            errors=int(c.get("errors", 0)),
            last_error=msg.last_error,
            status_age=age,
        )


def health_markdown(rows: list[HealthRow]) -> str:
    """A markdown table of the rows (the dashboard's health panel)."""
    lines = [
        "| service | state | rate | recv | rejected | errors |",
        "|---|---|---:|---:|---:|---:|",
    ]
    errors: list[str] = []
    for r in rows:
        mark = "🟢" if r.ok else ("🔴" if not r.alive else "🟠")
        rate = "–" if r.rate_hz is None else f"{r.rate_hz:.1f} Hz"
        lines.append(
            f"| {mark} {r.service} | {r.state} | {rate} | {r.received} | {r.rejected} "
            f"| {r.errors} |"
        )
        if r.last_error:
            errors.append(f"- **{r.service}**: `{r.last_error[:160]}`")
    if errors:
        lines += ["", "Last errors:", *errors]
    return "\n".join(lines)
