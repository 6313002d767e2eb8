"""A run's view of its supervisor over the HTTP API: the services' rows, faults in, recoveries.

Faults (``RunSettings.faults``) are injected through the API once the recorded simulation
time reaches their ``at`` (:class:`~services.runner.faults.FaultSchedule`); a kill is over
when the service holds its liveliness token under a new pid, a freeze when it is resumed
and alive, a delay when its seconds are over.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import httpx

from services.runner.faults import FaultEvent, FaultSchedule
from services.runner.record import TruthRow

log = logging.getLogger("semnav.run")
API_TIMEOUT = 10.0  # s, one HTTP request to the supervisor


def service_row(name: str, rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The row of service ``name`` among GET /services ``rows`` (None: not there)."""
    return next((r for r in rows if r.get("name") == name), None)


class SupervisorApi:
    """The HTTP API of a run's supervisor at ``api`` (``http://127.0.0.1:PORT``).

    One HTTP client for the run's lifetime: a client per request builds a TLS context
    each time (CA bundle loaded), which was a third of an evaluation worker's CPU at the
    run's two looks per second. :meth:`close` releases its connection.
    """

    def __init__(self, api: str) -> None:
        self.api = api
        self._http = httpx.Client(timeout=API_TIMEOUT, trust_env=False)

    def close(self) -> None:
        """Close the HTTP client (its keep-alive connection to the supervisor)."""
        self._http.close()

    def services(self) -> list[dict[str, Any]]:
        """GET /services: one row per service.

        GET /services: one row per service (state, pid, restarts, alive, last status);
        empty (and logged) when the API does not answer.
        """
        try:
            rows: list[dict[str, Any]] = self._http.get(f"{self.api}/services").json()
        except (httpx.HTTPError, ValueError) as exc:
            log.warning("GET /services failed: %s", exc)
            return []
        return rows

    def inject(self, ev: FaultEvent, at: TruthRow) -> None:
        """One fault through the API, at the newest truth the run has seen.

        One fault through the API, ``at`` the newest truth the run has seen; fills
        ``ev``'s injection fields (or its ``error``).
        """
        spec = ev.spec
        params: dict[str, float | int] = {}
        if spec.action == "freeze":
            assert spec.seconds is not None
            params = {"seconds": spec.seconds}
        elif spec.action == "delay":
            assert spec.ms is not None and spec.seconds is not None
            params = {"ms": spec.ms, "seconds": spec.seconds}
        url = f"{self.api}/services/{spec.service}/{spec.action}"
        ev.injected_sim, ev.injected_frame = at.t, at.frame_seq
        ev.pid_before = (service_row(spec.service, self.services()) or {}).get("pid")
        try:
            r = self._http.post(url, params=params)
        except httpx.HTTPError as exc:
            ev.error = f"{type(exc).__name__}: {exc}"
        else:
            if r.status_code != 200:
                ev.error = f"HTTP {r.status_code}: {r.text[:200]}"
        ev.injected_wall = time.time()  # the signal is delivered when the API answers
        if ev.error is not None:
            log.error("fault %s not injected: %s", spec.label, ev.error)
        else:
            log.info("fault injected: %s (frame %d)", spec.label, at.frame_seq)

    def check_recovery(self, faults: FaultSchedule) -> None:
        """Mark the faults awaiting recovery that are over (module docstring)."""
        rows = self.services()
        now = time.time()
        for ev in faults.awaiting_recovery():
            row = service_row(ev.spec.service, rows)
            if row is None:
                continue
            due = ev.recovery_due()
            if ev.spec.action == "kill":
                back = row["alive"] and row["pid"] is not None and row["pid"] != ev.pid_before
            elif ev.spec.action == "freeze":
                back = due is not None and now >= due and row["state"] != "frozen" and row["alive"]
            else:
                back = due is not None and now >= due
            if back:
                ev.recovered_wall, ev.pid_after = now, row["pid"]
                log.info(
                    "recovered from %s after %.2f s", ev.spec.label, now - (ev.injected_wall or now)
                )
