"""A dashboard node on a fake hub with a 'stack' peer that feeds it and records its output.

The node is not run in a thread: the tests drive its render loop with ``node.step(now)``.
"""

from __future__ import annotations

from typing import Protocol, TypeVar

from schemas.keys import GOAL, RESET, SIM_CONTROL, Topic, schema_for, settings_topic
from schemas.messages import Goal, Message, Reset, SettingsUpdate, SimControl
from services.bus import Queue
from services.dashboard.config import DashboardSettings
from services.dashboard.node import DashboardNode
from tests.node_harness import NodeHarness
from tests.util import free_port

T = TypeVar("T")
T_co = TypeVar("T_co", covariant=True)


class GuiInput(Protocol[T_co]):
    """A viser GUI input handle (number, dropdown, text, checkbox, button): its value."""

    @property
    def value(self) -> T_co: ...


def edit(handle: GuiInput[T], value: T) -> None:
    """Set ``handle.value`` as an edit in the browser does: viser runs the handle's update
    (for a button: click) callbacks.

    viser 1.1 declares the setter of ``value`` apart from its getter (another method
    between them), which mypy reads as a read-only property; ``setattr`` calls the same
    setter as the plain assignment.
    """
    setattr(handle, "value", value)  # noqa: B010 - the assignment mypy cannot see


class Harness(NodeHarness[DashboardNode]):
    """``stack`` publishes every stream and listens to what the dashboard sends."""

    def __init__(self, **overrides: object) -> None:
        settings = DashboardSettings.model_validate({"port": free_port(), **overrides})
        super().__init__("dashboard", lambda bus: DashboardNode(bus, settings), start_bus=False)
        self.stack = self.peer("simulator")
        self.goals: Queue[Goal] = self.stack.queue(GOAL, 100)
        self.cbf: Queue[SettingsUpdate] = self.stack.queue(settings_topic("cbf"), 100)
        self.ctl: Queue[SettingsUpdate] = self.stack.queue(settings_topic("controller"), 100)
        self.sim: Queue[SimControl] = self.stack.queue(SIM_CONTROL, 100)
        self.resets: Queue[Reset] = self.stack.queue(RESET, 10)

    def publish_stream(self, suffix: str, msg: Message) -> Message:
        """Publish ``msg`` on the stream ``suffix`` from the stack; returns it as stamped."""
        topic: Topic[Message] = Topic(suffix, schema_for(suffix))
        return super().publish("simulator", topic, msg)

    @property
    def url(self) -> str:
        """The dashboard's page."""
        return f"http://127.0.0.1:{self.node.server.get_port()}"

    def close(self) -> None:
        """Stop the viser server and close both buses."""
        self.node.close()
        self.bus.close()
        self.stack.close()
