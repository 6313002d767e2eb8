"""A stack kept across runs: started once, reset over the wire (Reset/1) before each run.

``semnav evaluate`` runs many episodes; starting seven processes per episode (about 4 s
of imports and start-up) would cost more than many episodes' own lockstep runs. A
:class:`SharedStack` starts one supervisor for a given set of services and, before each
run, publishes a Reset/1 ``from_defaults`` with the run's whole per-service settings
table, the table a fresh stack of that run would get as ``--set`` (``service_settings``).
Every service then restarts its node fresh in its process, so the run's trajectory is
byte for byte the one of a freshly started stack (``tests/evaluation``). The reset is
done when every service's status reports the run's id.

Files: the stack's own (its stack file, log, and the snapshot and journal of the mapper
it starts, all in its ``directory``); each run's reset points the mapper at the run's
output directory (``service_settings``), so the runs' maps never share a file.
"""

from __future__ import annotations

import logging
import time
import uuid
from pathlib import Path
from typing import Any

import httpx

from schemas.keys import ALL_STATUS, CMD_VEL, RESET, SIM_CONTROL, SIM_TRUTH
from schemas.messages import GroundTruth, Reset, ServiceStatus, SimControl, VelocityCommand
from services.bus import Bus, BusConfig, Publisher, Queue, open_bus
from services.foundation.stack_process import StackProcess, free_port
from services.runner.stack import SNAPSHOT_NAME, stack_header
from services.runtime import toml_value

log = logging.getLogger("semnav.runner")

READY_STATES = ("running", "degraded")
QUIET = 0.3
"""s of wall time without a new frame after which a paused stack counts as quiet"""
QUIESCE_TIMEOUT = 30.0
"""s of wall time a stack may take to answer its last frame before it is reset anyway"""


class SharedStackError(RuntimeError):
    """The stack did not come up, or did not report a reset in time."""


class SharedStack:
    """One supervisor running ``services``, reset before each run.

    ``directory`` holds its stack file and log (``shared-stack.toml``,
    ``shared-stack.log``) and the snapshot of the mapper as started (before the first
    reset: ``mapper_snapshot.msgpack`` and its journal), never the working directory.
    """

    def __init__(self, directory: Path, services: tuple[str, ...], ready_timeout: float) -> None:
        self.directory = directory
        self.services = services
        self.ready_timeout = ready_timeout
        self.router_port = free_port()
        self.api_port = free_port()
        self.stack: StackProcess | None = None
        self._bus: Bus | None = None
        self._statuses: Queue[ServiceStatus] | None = None
        self._truth: Queue[GroundTruth] | None = None
        self._cmds: Queue[VelocityCommand] | None = None
        self._control: Publisher[SimControl] | None = None
        self._resets: Publisher[Reset] | None = None
        self.runs = 0
        """Reset/1s published (a retried reset counts twice)."""
        self.restarted: list[str] = []
        """Services restarted because they did not report a reset, in order."""

    @property
    def log_file(self) -> Path:
        """The supervisor's log (every service's output)."""
        return self.directory / "shared-stack.log"

    @property
    def router(self) -> str:
        """The zenoh endpoint of the stack's router."""
        return f"tcp/127.0.0.1:{self.router_port}"

    def start_settings(self) -> dict[str, dict[str, Any]]:
        """The ``--set`` of each service as started, before the first reset.

        The simulator starts paused (until the first run's reset and resume); the mapper
        keeps its snapshot in :attr:`directory` (absolute), not in the working directory.
        """
        sets: dict[str, dict[str, Any]] = {
            "simulator": {"start_paused": True},
            "mapper": {"snapshot_path": str((self.directory / SNAPSHOT_NAME).resolve())},
        }
        return {name: sets[name] for name in self.services if name in sets}

    def stack_text(self) -> str:
        """The supervisor's stack file: the services on the stack's ports, start settings."""
        lines = stack_header("shared", self.router_port, self.api_port, self.ready_timeout)
        sets = self.start_settings()
        for name in self.services:
            lines += ["[[services]]", f'name = "{name}"']
            if name in sets:
                lines.append(f"set = {toml_value(sets[name])}")
        return "\n".join(lines) + "\n"

    def start(self) -> None:
        """Start the supervisor on the stack's services (start settings) and wait."""
        self.directory.mkdir(parents=True, exist_ok=True)
        stack_file = self.directory / "shared-stack.toml"
        stack_file.write_text(self.stack_text())
        self.stack = StackProcess(stack_file, self.log_file, self.api_port)
        self.stack.start()
        self.stack.wait_ready(self.ready_timeout)
        self._bus = open_bus("runner-reset", BusConfig(connect=[self.router]))
        self._statuses = self._bus.queue(ALL_STATUS, maxlen=4096)
        self._truth = self._bus.queue(SIM_TRUTH, maxlen=100_000)
        self._cmds = self._bus.queue(CMD_VEL, maxlen=100_000)
        self._control = self._bus.publisher(SIM_CONTROL)
        self._resets = self._bus.publisher(RESET)
        self._bus.start()

    def reset(self, settings: dict[str, dict[str, Any]], timeout: float = 60.0) -> str:
        """Reset every service to a fresh node with ``settings``; returns the run id.

        ``settings`` is the run's whole per-service table; the call returns once every
        service reports the reset. A service that does not report it within ``timeout`` s
        (hung, e.g. blocked in a send) is restarted through the supervisor's API, and the
        whole stack is reset once more (a new run id), again within ``timeout`` s; the
        restarted services are added to :attr:`restarted`.

        Raises:
            SharedStackError: a service did not report the reset, also after its restart
                (naming it and its last error).
        """
        if self.runs:
            self.quiesce()
        table = {name: settings.get(name, {}) for name in self.services}
        run_id, pending, why = self._reset_once(table, timeout)
        if not pending:
            return run_id
        log.warning("no reset of %s within %s s (%s): restarting them", pending, timeout, why)
        for name in pending:
            self._restart(name, timeout)
        self.restarted.extend(pending)
        run_id, still, why = self._reset_once(table, timeout)
        if still:
            raise SharedStackError(
                f"no reset of {still} within {timeout} s, also after restarting {pending} ({why})"
            )
        return run_id

    def _reset_once(
        self, table: dict[str, dict[str, Any]], timeout: float
    ) -> tuple[str, list[str], str]:
        """Publish one Reset/1 of ``table`` and wait for it.

        Returns its run id, the services that did not report it within ``timeout`` s and
        their last errors.
        """
        assert self._bus is not None and self._resets is not None
        assert self._statuses is not None
        self.runs += 1
        run_id = f"shared-{uuid.uuid4().hex[:12]}-{self.runs}"
        self._resets.put(Reset(run_id=run_id, settings=table, from_defaults=True))
        pending = set(self.services)
        last: dict[str, ServiceStatus] = {}
        deadline = time.monotonic() + timeout
        while pending and time.monotonic() < deadline:
            for s in self._statuses.drain():
                last[s.service] = s
                if s.run_id == run_id and s.state in READY_STATES:
                    pending.discard(s.service)
            self._bus.wait(0.05)
        why = "; ".join(
            f"{n}: {getattr(last.get(n), 'last_error', None) or 'no status'}"
            for n in sorted(pending)
        )
        return run_id, sorted(pending), why

    def _restart(self, name: str, timeout: float) -> None:
        """Restart service ``name`` through the supervisor; wait for its first status.

        Raises:
            SharedStackError: the API refused, or no status came within ``timeout`` s.
        """
        assert self._bus is not None and self._statuses is not None
        assert self.stack is not None
        try:
            r = httpx.post(f"{self.stack.api}/services/{name}/restart", timeout=timeout + 60.0)
            r.raise_for_status()
        except httpx.HTTPError as exc:
            raise SharedStackError(f"restart of {name} through the API failed: {exc}") from None
        self._statuses.drain()  # a status from before the restart is the old process'
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(s.service == name for s in self._statuses.drain()):
                return
            self._bus.wait(0.05)
        raise SharedStackError(f"{name} sent no status within {timeout} s of its restart")

    def quiesce(self) -> bool:
        """Pause the clock and wait until the pipeline has answered its last frame.

        A run ends while the simulator steps on; a reset in the middle of a frame's chain
        would let a message of the old run reach a fresh node (a grid of frame 25 passing
        for frame 0). Once the command of the newest frame is out and no frame came for
        ``QUIET`` s, nothing of the old run is in flight. False if that took longer than
        ``QUIESCE_TIMEOUT`` (the reset goes ahead; a new node still starts empty).
        """
        assert self._bus is not None and self._control is not None
        assert self._truth is not None and self._cmds is not None
        self._control.put(SimControl(action="pause"))
        newest_frame = newest_cmd = -1
        since = time.monotonic()
        deadline = since + QUIESCE_TIMEOUT
        while time.monotonic() < deadline:
            frames = [t.frame_seq for t in self._truth.drain()]
            if frames and max(frames) != newest_frame:
                newest_frame, since = max(newest_frame, *frames), time.monotonic()
            cmds = [c.frame_seq for c in self._cmds.drain()]
            newest_cmd = max(newest_cmd, *cmds) if cmds else newest_cmd
            if newest_cmd >= newest_frame and time.monotonic() - since >= QUIET:
                return True
            self._bus.wait(0.05)
        return False

    def stop(self) -> None:
        """Close the reset bus and stop the supervisor (its services in reverse order)."""
        if self._bus is not None:
            self._bus.close()
            self._bus = None
        if self.stack is not None:
            self.stack.stop()
            self.stack = None
