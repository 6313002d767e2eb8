"""A dashboard node on a FakeHub with a 'stack' bus that feeds it and records its output."""

from __future__ import annotations

from schemas.keys import GOAL, SIM_CONTROL, Topic, schema_for, settings_topic
from schemas.messages import Goal, Message, SettingsUpdate, SimControl
from services.bus import FakeBus, FakeHub, Queue
from services.dashboard.config import DashboardSettings
from services.dashboard.node import DashboardNode
from tests.util import free_port


class Harness:
    """``stack`` publishes every stream and listens to what the dashboard sends."""

    def __init__(self, **overrides: object) -> None:
        self.hub = FakeHub()
        self.stack = FakeBus("simulator", self.hub)
        self.goals: Queue[Goal] = self.stack.queue(GOAL, 100)
        self.cbf: Queue[SettingsUpdate] = self.stack.queue(settings_topic("cbf"), 100)
        self.ctl: Queue[SettingsUpdate] = self.stack.queue(settings_topic("controller"), 100)
        self.sim: Queue[SimControl] = self.stack.queue(SIM_CONTROL, 100)
        self.stack.start()
        self.bus = FakeBus("dashboard", self.hub)
        settings = DashboardSettings.model_validate({"port": free_port(), **overrides})
        self.node = DashboardNode(self.bus, settings)
        self._pubs: dict[str, object] = {}

    def publish(self, suffix: str, msg: Message) -> Message:
        pub = self._pubs.get(suffix)
        if pub is None:
            pub = self._pubs[suffix] = self.stack.publisher(Topic(suffix, schema_for(suffix)))
        return pub.put(msg)  # type: ignore[attr-defined, no-any-return]

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.node.server.get_port()}"

    def close(self) -> None:
        self.node.close()
        self.bus.close()
        self.stack.close()
