"""Reset over the wire: one process, a fresh node for every run.

A stack that runs many episodes (``semnav evaluate``) keeps its processes and resets
them between episodes instead of starting seven new ones. Every service started through
``services.runtime.service_main`` obeys Reset/1 on ``<ns>/reset``:

1. the running node is stopped (its ``stop`` event is set, as on SIGTERM);
2. everything the node declared on the bus is undeclared (``Bus.scope``), its status
   counters and last error are cleared, and a fault-injection delay is switched off;
3. a fresh node starts from the service's start settings (defaults, ``--config``,
   ``--set``; without the ``--set`` overrides if the reset says ``from_defaults``) with
   the reset's ``settings[<service>]`` applied on top (dotted keys);
4. the process' ``SEMNAV_STACK_ID`` and the status' ``run_id`` become the reset's
   ``run_id``, so the mapper treats its earlier snapshots as another run's and a client
   can wait until every service reports the new run.

Nothing of the old node survives but what the process itself caches (imports, pure
look-up tables), so a reset service behaves exactly as a freshly started one. A reset
whose settings do not validate (or whose node cannot start, e.g. a scenario file that
is not there) is refused (``reset_rejected``, the reason in ``last_error``) and the
service comes back with the settings it had.

A process that the supervisor starts again after the stack was reset (a crash, a kill,
``semnav restart``) starts as of the newest reset: the supervisor hands it over in the
environment (:data:`RESET_ENV`, the Reset/1 as JSON with this service's settings only),
and the process applies it before its first node exactly as it would have applied it
on the wire (settings, ``run_id``, ``SEMNAV_STACK_ID``). Without that, a service that
crashed in the middle of an evaluation episode, or after a scenario was loaded from the
dashboard, came back with the stack file's settings while the rest of the stack ran the
reset's; a restarted mapper now restores the map of the run it belongs to. A hand-over
that does not parse is refused like a reset (``reset_rejected``).
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable, Mapping
from typing import Any, Generic, TypeVar

from pydantic import BaseModel, ValidationError

from schemas.keys import RESET
from schemas.messages import Reset
from services.bus import Bus
from services.bus.mailbox import Mailbox

S = TypeVar("S", bound=BaseModel)
RunFn = Callable[[Bus, S, threading.Event], None]
BuildFn = Callable[[Mapping[str, Any], bool], S]
"""``build(settings, from_defaults)``: a node's settings after a reset."""

log = logging.getLogger("semnav.runtime")

RESET_ENV = "SEMNAV_RESET"
"""Environment variable of a restarted service: the Reset/1 (JSON) it starts as of."""


def handed_over(reset: Reset, service: str) -> str:
    """What :data:`RESET_ENV` holds for ``service`` restarted after ``reset``.

    The reset with only ``service``'s settings (its run id and ``from_defaults`` kept).
    """
    own = {service: reset.settings[service]} if service in reset.settings else {}
    return reset.model_copy(update={"settings": own}).model_dump_json()


class ResetInbox(Mailbox[Reset]):
    """Keeps the newest Reset/1 and stops the node that runs (in the transport's thread)."""

    def __init__(self) -> None:
        super().__init__(None)
        self._guard = threading.Lock()
        self._pending: Reset | None = None
        self._node_stop: threading.Event | None = None

    def _put(self, item: Reset) -> None:
        with self._guard:
            self._pending = item
            if self._node_stop is not None:
                self._node_stop.set()

    def arm(self, node_stop: threading.Event) -> None:
        """``node_stop`` is the running node's: a reset (also one already pending) sets it."""
        with self._guard:
            self._node_stop = node_stop
            if self._pending is not None:
                node_stop.set()

    def interrupt(self) -> None:
        """Stop the running node without a reset (the process is stopping)."""
        with self._guard:
            if self._node_stop is not None:
                self._node_stop.set()

    def take(self) -> Reset | None:
        """The pending reset, if any (then no longer pending)."""
        with self._guard:
            pending, self._pending = self._pending, None
            return pending


class Resettable(Generic[S]):
    """Runs a service's node until ``stop``, restarting it fresh on every Reset/1."""

    def __init__(
        self,
        bus: Bus,
        run: RunFn[S],
        build: BuildFn[S],
        settings: S,
        stop: threading.Event,
        inherited: str | None = None,
    ) -> None:
        """``inherited``: the :data:`RESET_ENV` the process was started with, if any."""
        self.bus = bus
        self.inherited = inherited
        self.run = run
        self.build = build
        self.settings = settings
        self.stop = stop
        self.inbox = ResetInbox()
        self.resets = 0
        bus.subscribe(RESET, self.inbox)  # outlives every node's scope
        threading.Thread(target=self._forward_stop, name="reset-stop", daemon=True).start()

    def _forward_stop(self) -> None:
        self.stop.wait()
        self.inbox.interrupt()

    def serve(self) -> None:
        """Run node after node until ``stop`` is set or a node returns by itself."""
        current = self.settings
        fallback: S | None = None  # the settings to come back with if this node fails
        if self.inherited:
            try:
                taken = Reset.model_validate_json(self.inherited)
            except ValidationError as exc:
                self.bus.status.refuse("reset", f"{RESET_ENV}: {exc.errors()[0]['msg']}")
            else:
                fallback = current
                current = self._apply(taken, current)
        while not self.stop.is_set():
            node_stop = threading.Event()
            self.inbox.arm(node_stop)
            try:
                with self.bus.scope():
                    self.run(self.bus, current, node_stop)
            except SystemExit as exc:
                if fallback is None:
                    raise
                self.bus.status.refuse("reset", f"the node did not start: {exc}")
                current, fallback = fallback, None
                continue
            reset = self.inbox.take()
            if reset is None or self.stop.is_set():
                return
            fallback = current
            current = self._apply(reset, current)

    def _apply(self, reset: Reset, current: S) -> S:
        """The settings of the node after ``reset``; ``current`` if they are refused."""
        service = self.bus.service
        try:
            new = self.build(reset.settings.get(service, {}), reset.from_defaults)
        except ValueError as exc:
            self.bus.status.refuse("reset", str(exc))
            return current
        self.resets += 1
        os.environ["SEMNAV_STACK_ID"] = reset.run_id
        self.bus.run_id = reset.run_id
        self.bus.status.clear()
        self.bus.status.state = "starting"
        self.bus.delay.set(0)
        self.bus.status.count("resets", self.resets)
        log.info("%s: reset to run %s", service, reset.run_id)
        return new
