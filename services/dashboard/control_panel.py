"""The Controls tab: goal, CBF and controller settings, simulation control, scenario.

GUI callbacks run on viser's threads; they only build a message (pure functions of
:mod:`services.dashboard.controls`) and hand it to :class:`Actions`. A bad input is
reported through :meth:`Actions.report_error` and never kills the server.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

import viser

from schemas.messages import Goal, Reset, SettingsUpdate, SimControl
from services.dashboard import panels
from services.dashboard.config import DashboardSettings
from services.dashboard.controls import (
    CBF_RANGES,
    CHOICES,
    CONTROLLER_RANGES,
    goal_from_click,
    goal_message,
    load_scenario_reset,
    settings_update,
    sim_control,
)
from services.dashboard.layer import Clock, Stream, Text
from services.dashboard.state import DashboardState
from services.foundation.scenario import shipped_scenarios


class Actions(Protocol):
    """What the controls can do (the node implements it by publishing on the bus)."""

    def send_goal(self, goal: Goal) -> None:
        """Publish a goal."""
        ...

    def send_settings(self, update: SettingsUpdate) -> None:
        """Publish a live settings update."""
        ...

    def send_sim_control(self, control: SimControl) -> None:
        """Publish a simulation control."""
        ...

    def send_reset(self, reset: Reset) -> None:
        """Publish a stack reset."""
        ...

    def report_error(self, where: str, exc: BaseException) -> None:
        """Count and report a failed control."""
        ...


class ControlPanel:
    """The controls' widgets, and the goal on the bus shown beside them.

    Build it inside the tab it belongs to (viser places elements where they are made).
    """

    name = "controls"

    def __init__(self, gui: viser.GuiApi, settings: DashboardSettings, actions: Actions) -> None:
        self.renders = 0
        self.gui = gui
        self.settings = settings
        self.actions = actions
        self._goals = Stream("goal", Goal)
        with gui.add_folder("Goal"):
            self.md_goal = Text(gui.add_markdown(f"goal: {panels.NO_DATA}"))
            self.cb_click_goal = gui.add_checkbox(
                "Click floor sets goal", True, hint="a click on the floor sends Goal/1 there"
            )
            self.num_goal_x = gui.add_number("goal x (m)", 6.0, step=0.1)
            self.num_goal_y = gui.add_number("goal y (m)", 0.0, step=0.1)
            self.btn_goal = gui.add_button("Send goal")
            self.btn_goal.on_click(lambda _e: self.guard("goal", self.send_typed_goal))

        with gui.add_folder("CBF (settings/cbf)"):
            self.dd_mode = gui.add_dropdown(
                "mode", CHOICES[("cbf", "mode")], initial_value="semantic"
            )
            self.dd_mode.on_update(
                lambda _e: self.guard(
                    "settings", lambda: self._send("cbf", "mode", self.dd_mode.value)
                )
            )
            self.sliders: dict[str, Any] = {}
            names = {"lambda_c": "λc", "lambda_s": "λs", "bias": "b (m)"}
            for key, r in CBF_RANGES.items():
                self.sliders[key] = self._slider(
                    "cbf", key, names[key], r.lo, r.hi, r.step, r.default
                )
        with gui.add_folder("Controller (settings/controller)"):
            self.dd_controller = gui.add_dropdown(
                "controller", CHOICES[("controller", "controller")], initial_value="cbf"
            )
            self.dd_controller.on_update(
                lambda _e: self.guard(
                    "settings",
                    lambda: self._send("controller", "controller", self.dd_controller.value),
                )
            )
            g = CONTROLLER_RANGES["gamma_bar"]
            self.sliders["gamma_bar"] = self._slider(
                "controller", "gamma_bar", "γ̄", g.lo, g.hi, g.step, g.default
            )
        with gui.add_folder("Simulation (sim/control)"):
            self.btn_pause = gui.add_button("Pause")
            self.btn_resume = gui.add_button("Resume")
            self.num_event = gui.add_number("event index (-1 = next)", -1, min=-1, step=1)
            self.btn_trigger = gui.add_button("Trigger scene change now")
            self.btn_pause.on_click(
                lambda _e: self.guard(
                    "sim", lambda: self.actions.send_sim_control(sim_control("pause"))
                )
            )
            self.btn_resume.on_click(
                lambda _e: self.guard(
                    "sim", lambda: self.actions.send_sim_control(sim_control("resume"))
                )
            )
            self.btn_trigger.on_click(lambda _e: self.guard("sim", self.trigger_event))
        with gui.add_folder("Scenario (reset)"):
            shipped = shipped_scenarios()
            self.dd_scenario = gui.add_dropdown(
                "shipped", shipped, initial_value=shipped[0] if shipped else ""
            )
            self.txt_scenario = gui.add_text(
                "or a path", "", hint="a scenario .toml file; takes precedence when set"
            )
            self.num_seed = gui.add_number("seed", 0, min=0, step=1)
            self.btn_load = gui.add_button(
                "Load scenario", hint="resets every service of the stack (Reset/1)"
            )
            self.btn_load.on_click(lambda _e: self.guard("reset", self.load_scenario))

    def update(self, state: DashboardState, clock: Clock) -> None:
        """Show the goal on the bus when it changed."""
        goal = self._goals.fresh(state, clock.now)
        if goal is None:
            return
        self.md_goal.content = (
            f"goal on the bus: ({goal.x:.2f}, {goal.y:.2f}) m, "
            f"tolerance {goal.tolerance:.2f} m (from {goal.source or '?'})"
        )
        self.renders += 1

    def guard(self, where: str, fn: Callable[[], None]) -> None:
        """Run a control's action; an exception is reported, never raised into viser."""
        try:
            fn()
        except Exception as exc:  # a bad input in a control must not kill the server
            self.actions.report_error(where, exc)

    def on_scene_click(self, ray_origin: Sequence[float], ray_direction: Sequence[float]) -> None:
        """A click in the scene: send a goal where the ray meets the floor."""
        if not self.cb_click_goal.value:
            return
        goal = goal_from_click(ray_origin, ray_direction, self.settings.goal_tolerance)
        if goal is not None:
            self.actions.send_goal(goal)

    def send_typed_goal(self) -> None:
        """Send the goal typed in the x, y fields."""
        self.actions.send_goal(
            goal_message(
                float(self.num_goal_x.value),
                float(self.num_goal_y.value),
                self.settings.goal_tolerance,
            )
        )

    def trigger_event(self) -> None:
        """Ask the simulator to start the event of the index field (-1: the next one)."""
        idx = int(self.num_event.value)
        self.actions.send_sim_control(sim_control("trigger_event", None if idx < 0 else idx))

    def load_scenario(self) -> None:
        """Reset the stack to the scenario of the path field, else of the dropdown."""
        chosen = str(self.txt_scenario.value).strip() or str(self.dd_scenario.value)
        reset = load_scenario_reset(chosen, int(self.num_seed.value), classes=self.settings.classes)
        self.actions.send_reset(reset)

    def _slider(
        self, service: str, key: str, label: str, lo: float, hi: float, step: float, value: float
    ) -> Any:
        h = self.gui.add_slider(label, min=lo, max=hi, step=step, initial_value=value)
        h.on_update(
            lambda _e: self.guard("settings", lambda: self._send(service, key, float(h.value)))
        )
        return h

    def _send(self, service: str, key: str, value: float | str) -> None:
        self.actions.send_settings(settings_update(service, {key: value}))
