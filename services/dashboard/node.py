"""The dashboard's bus shell: every stream in, goals/settings/sim control out.

Bus callbacks only hand messages over (latest-wins mailboxes for state streams, bounded
queues for events and status); the render loop at ``render_rate`` moves them into the
:class:`~services.dashboard.state.DashboardState` and lets the view redraw what changed.
GUI callbacks (viser's threads) publish through the same thread-safe publishers.
"""

from __future__ import annotations

import logging
import threading
import time

import viser

from schemas.keys import GOAL, RESET, SIM_CONTROL, Topic, settings_topic
from schemas.messages import (
    Goal,
    Message,
    Reset,
    ServiceStatus,
    SettingsUpdate,
    SimControl,
    SimEvent,
)
from services.bus import Bus, Latest, LivelinessView, Queue
from services.dashboard.config import DashboardSettings
from services.dashboard.controls import scenario_goal
from services.dashboard.state import (
    EVENT_STREAM,
    LIBRARY_STREAM,
    STATE_STREAMS,
    STATUS_STREAM,
    DashboardState,
)
from services.dashboard.view import DashboardView

log = logging.getLogger("semnav.dashboard")


class DashboardNode:
    """Owns the subscriptions, the state, the viser server and the view."""

    def __init__(
        self, bus: Bus, settings: DashboardSettings, server: viser.ViserServer | None = None
    ) -> None:
        self.bus = bus
        self.settings = settings
        self.state = DashboardState(settings)
        self.boxes: dict[str, Latest[Message]] = {
            suffix: bus.latest(Topic(suffix, model))
            for suffix, model in STATE_STREAMS.items()
            if suffix != LIBRARY_STREAM
        }
        # full libraries, rebuilt from ObjectLibrary/2 at the bus edge
        self.boxes[LIBRARY_STREAM] = bus.latest_library()  # type: ignore[assignment]
        self.events: Queue[SimEvent] = bus.queue(Topic(EVENT_STREAM, SimEvent), maxlen=256)
        self.statuses: Queue[ServiceStatus] = bus.queue(Topic(STATUS_STREAM, ServiceStatus), 512)
        self.alive: LivelinessView = bus.liveliness()
        self.pub_goal = bus.publisher(GOAL)
        self.pub_settings = {
            "cbf": bus.publisher(settings_topic("cbf")),
            "controller": bus.publisher(settings_topic("controller")),
        }
        self.pub_sim = bus.publisher(SIM_CONTROL)
        self.pub_reset = bus.publisher(RESET)
        self._owns_server = server is None
        self.server = server or open_server(settings)
        self.view = DashboardView(self.server, settings, self)
        self.view.enable_click()

    # -- Actions (called from viser's threads) ---------------------------------------
    def send_goal(self, goal: Goal) -> None:
        """Publish a goal once.

        The goal key is latched, so a controller that starts or restarts later gets it
        from the bus while this dashboard runs.
        """
        sent = self.pub_goal.put(goal)
        self.bus.status.count("goals_sent")
        log.info("goal (%.2f, %.2f) sent (seq %d)", sent.x, sent.y, sent.seq)

    def send_settings(self, update: SettingsUpdate) -> None:
        """Publish a live settings update on ``settings/<its service>``."""
        self.pub_settings[update.service].put(update)
        self.bus.status.count("settings_sent")

    def send_sim_control(self, control: SimControl) -> None:
        """Publish a simulation control (pause, resume, trigger an event)."""
        self.pub_sim.put(control)
        self.bus.status.count("sim_controls_sent")

    def send_reset(self, reset: Reset) -> None:
        """Publish a stack reset ("Load scenario"); this node too restarts on it."""
        self.pub_reset.put(reset)
        self.bus.status.count("resets_sent")
        log.info("reset %s sent: %s", reset.run_id, reset.settings)

    def send_scenario_goal(self) -> None:
        """Publish the goal of ``settings.scenario`` (after a 'Load scenario' reset).

        A scenario that no longer loads is counted in the status, not raised.
        """
        if self.settings.scenario is None:
            return
        try:
            goal = scenario_goal(self.settings.scenario, self.settings.classes)
        except Exception as exc:  # a file removed since the reset must not stop the server
            self.report_error("scenario", exc)
            return
        self.send_goal(goal)

    def report_error(self, where: str, exc: BaseException) -> None:
        """Count a failed control in the status (``errors``, ``last_error``)."""
        self.bus.status.error(where, exc)

    # -- loop --------------------------------------------------------------------------
    def poll(self, now: float | None = None) -> int:
        """Move every waiting message into the state; returns how many."""
        t = time.monotonic() if now is None else now
        n = 0
        for suffix, box in self.boxes.items():
            msg = box.take()
            if msg is not None:
                self.state.ingest(suffix, msg, t)
                n += 1
        for ev in self.events.drain():
            self.state.ingest(EVENT_STREAM, ev, t)
            n += 1
        for st in self.statuses.drain():
            self.state.ingest(STATUS_STREAM, st, t)
            n += 1
        self.state.set_alive(self.alive.alive())
        return n

    def step(self, now: float | None = None) -> None:
        """One render-loop iteration: take the newest data, redraw what changed."""
        self.poll(now)
        self.view.render(self.state, now)

    def run(self, stop: threading.Event) -> None:
        """The render loop at ``render_rate`` Hz until ``stop`` is set; errors are counted."""
        period = 1.0 / self.settings.render_rate
        while not stop.is_set():
            t0 = time.monotonic()
            try:
                self.step()
                self.bus.status.tick()
            except Exception as exc:  # keep serving; the error is counted and shown
                self.bus.status.error("render", exc)
            stop.wait(max(0.0, period - (time.monotonic() - t0)))

    def close(self) -> None:
        """Stop the viser server if this node opened it."""
        if self._owns_server:
            self.server.stop()


class PortTakenError(RuntimeError):
    """The configured port is taken; the message names it and the setting to change."""


def open_server(settings: DashboardSettings) -> viser.ViserServer:
    """The viser server on exactly ``settings.host:settings.port``.

    viser moves to the next free port when the one asked for is taken, which would leave
    the dashboard where nobody looks (the supervisor prints the configured URL); this
    stops that server again and raises :class:`PortTakenError` instead.
    """
    server = viser.ViserServer(
        host=settings.host, port=settings.port, label="semnav", verbose=False
    )
    got = server.get_port()
    if got != settings.port:
        server.stop()
        raise PortTakenError(
            f"dashboard: port {settings.port} on {settings.host} is taken (another "
            f"dashboard or program listens there); choose another with --set "
            f"port=N (semnav up: --set dashboard.port=N)"
        )
    return server


def run(bus: Bus, settings: DashboardSettings, stop: threading.Event) -> None:
    """The service's entry point; a taken port exits with status 2 and the reason."""
    try:
        node = DashboardNode(bus, settings)
    except PortTakenError as exc:
        log.error("%s", exc)
        raise SystemExit(2) from None
    bus.start()
    node.send_scenario_goal()
    log.info("dashboard on http://%s:%d", settings.host, node.server.get_port())
    try:
        node.run(stop)
    finally:
        node.close()
