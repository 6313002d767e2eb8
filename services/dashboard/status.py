"""Status layers: the controller, events, health and streams panels, and the plots."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from schemas.messages import Path, Plan, VelocityCommand
from services.dashboard import panels, plots
from services.dashboard.config import DashboardSettings
from services.dashboard.health import health_markdown
from services.dashboard.layer import Clock, Rate, Text
from services.dashboard.state import EVENT_STREAM, STATE_STREAMS, STATUS_STREAM, DashboardState


class PanelsLayer:
    """The text panels refreshed at ``panel_rate`` Hz: controller, events, health, streams."""

    name = "panels"

    def __init__(
        self,
        settings: DashboardSettings,
        controller: Text,
        events: Text,
        health: Text,
        streams: Text,
    ) -> None:
        self.renders = 0
        self.controller = controller
        self.events = events
        self.health = health
        self.streams = streams
        self._rate = Rate(settings.panel_rate)

    def update(self, state: DashboardState, clock: Clock) -> None:
        """Rewrite the panels (only changed text is sent)."""
        if not self._rate.due(clock.now):
            return
        cmd = state.get("controller/cmd_vel", VelocityCommand)
        plan = state.get("controller/plan", Plan)
        self.controller.content = panels.controller_markdown(
            cmd,
            plan,
            state.solve_ms,
            state.command_status,
            state.get("planner/path", Path),
            state.waiting_commands,
        )
        self.events.content = panels.events_markdown(state.events)
        self.health.content = "**Service health**\n\n" + health_markdown(
            state.health.rows(clock.now)
        )
        self.streams.content = "**Streams**\n\n" + panels.streams_markdown(
            state.latest,
            state.versions,
            [*STATE_STREAMS, EVENT_STREAM, STATUS_STREAM],
            clock.wall,
        )
        self.renders += 1


class PlotsLayer:
    """The consistency E[v] per object and the true clearance over time, as images."""

    name = "plots"

    def __init__(self, settings: DashboardSettings, consistency: Any, clearance: Any) -> None:
        self.renders = 0
        self.settings = settings
        self.consistency = consistency
        self.clearance = clearance
        self._rate = Rate(settings.plot_rate)
        self._drawn: tuple[int, int] | None = None

    def update(self, state: DashboardState, clock: Clock) -> None:
        """Redraw both plots when a series changed (at most ``plot_rate`` Hz)."""
        if not self._rate.due(clock.now):
            return
        key = (state.consistency.version, state.clearance.version)
        if self._drawn == key:
            return
        self._drawn = key
        s = self.settings
        series = {k: state.consistency.series(k) for k in state.consistency.labels()}
        self.consistency.image = plots.render_plot(
            series,
            title="consistency E[v] per object",
            ylabel="E[v]",
            width=s.plot_width,
            height=s.plot_height,
            ylim=(0.0, 1.02),
        )
        self.clearance.image = plots.render_plot(
            {"clearance": state.clearance.series("clearance")},
            title="clearance (truth)",
            ylabel="m",
            width=s.plot_width,
            height=s.plot_height,
            colors={"clearance": (0, 0, 0)},
            hlines={"contact": 0.0},
        )
        self.renders += 1


def empty_plot(settings: DashboardSettings, title: str, ylabel: str) -> NDArray[np.uint8]:
    """The PNG image (uint8 (H, W, 3)) of a plot without data, for the initial panel."""
    return plots.render_plot(
        {}, title=title, ylabel=ylabel, width=settings.plot_width, height=settings.plot_height
    )
