"""Reset over the wire (``services.runtime.reset``) and the bus scopes it stands on."""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

import pytest
from pydantic import BaseModel, ConfigDict, Field

from schemas.keys import CMD_VEL, GOAL, POSE, RESET, status_topic
from schemas.messages import Goal, PoseEstimate, Reset, ServiceStatus, VelocityCommand
from services.bus import Bus, FakeBus, FakeHub, Queue
from services.runtime import build_settings, handed_over, serve
from services.runtime.reset import Resettable
from tests.schemas.samples import velocity_command
from tests.util import wait_for


def _pose(x: float) -> PoseEstimate:
    return PoseEstimate(x=x, y=0.0, theta=0.0, localisation="odometry")


def test_a_scope_undeclares_what_was_declared_inside_and_nothing_else() -> None:
    hub = FakeHub()
    bus, peer = FakeBus("node", hub), FakeBus("peer", hub)
    bus.start()
    pub = peer.publisher(POSE)
    outside = bus.queue(POSE, maxlen=10)
    with bus.scope():
        inside = bus.queue(POSE, maxlen=10)
        goal_pub = bus.publisher(GOAL)
        goal_pub.put(Goal(x=1.0, y=2.0))
        pub.put(_pose(1.0))
    pub.put(_pose(2.0))
    assert [m.x for m in inside.drain()] == [1.0]  # nothing after the scope ended
    assert [m.x for m in outside.drain()] == [1.0, 2.0]
    late = peer.latest(GOAL)  # the scoped latched publisher no longer serves its goal
    assert late.take() is None
    statuses = peer.latest(status_topic("node"))
    bus.publish_status()  # what start() declared outlives the scope
    assert statuses.take() is not None
    for b in (bus, peer):
        b.close()


def test_start_again_keeps_one_heartbeat_and_publishes_the_status_at_once() -> None:
    hub = FakeHub()
    bus, peer = FakeBus("node", hub), FakeBus("peer", hub)
    statuses: Queue[ServiceStatus] = peer.queue(status_topic("node"), maxlen=10)
    bus.start()
    heartbeat = bus._heartbeat
    bus.run_id = "run-7"
    bus.start("degraded")
    assert bus._heartbeat is heartbeat
    got = statuses.drain()
    assert [(s.state, s.run_id) for s in got] == [("degraded", "run-7")]
    bus.close()
    peer.close()


class _Settings(BaseModel):
    model_config = ConfigDict(extra="forbid")
    gain: float = Field(1.0, gt=0.0)
    label: str = "start"


class _Node:
    """Answers every pose with a command ``gain * x``; counts what it saw."""

    def __init__(self, bus: Bus, settings: _Settings, seen: list[tuple[str, float]]) -> None:
        self.bus, self.settings, self.seen = bus, settings, seen
        self.poses = bus.queue(POSE, maxlen=100)
        self.pub = bus.publisher(CMD_VEL)

    def step(self) -> None:
        for pose in self.poses.drain():
            self.seen.append((self.settings.label, pose.x))
            self.bus.status.count("poses")
            self.pub.put(velocity_command(self.settings.gain * pose.x))


class _Stack:
    """A resettable ``_Node`` service in a thread on a fake hub, and a peer."""

    def __init__(self, fail_label: str | None = None, inherited: str | None = None) -> None:
        self.hub = FakeHub()
        self.bus = FakeBus("node", self.hub)
        self.peer = FakeBus("peer", self.hub)
        self.peer.start()
        self.cmds: Queue[VelocityCommand] = self.peer.queue(CMD_VEL, maxlen=100)
        self.status = self.peer.latest(status_topic("node"))
        self.poses = self.peer.publisher(POSE)
        self.resets = self.peer.publisher(RESET)
        self.seen: list[tuple[str, float]] = []
        self.nodes: list[_Node] = []
        self.stop = threading.Event()

        def run(bus: Bus, settings: _Settings, stop: threading.Event) -> None:
            if settings.label == fail_label:
                raise SystemExit(2)
            node = _Node(bus, settings, self.seen)
            self.nodes.append(node)
            bus.start()
            serve(bus, node.step, stop, poll_s=0.01)

        def build(extra: Mapping[str, Any], from_defaults: bool) -> _Settings:
            return build_settings(_Settings, None, [] if from_defaults else ["gain=2.0"], extra)

        self.service = Resettable(self.bus, run, build, build({}, False), self.stop, inherited)
        self.thread = threading.Thread(target=self.service.serve, daemon=True)

    def command_for(self, x: float) -> VelocityCommand:
        wait_for(lambda: self.nodes, 10.0, "the first node")  # subscribed: the pose is not lost
        self.poses.put(_pose(x))
        return wait_for(self.cmds.take, 10.0, f"the command for pose {x}")

    def reset(self, run_id: str, from_defaults: bool = False, **values: Any) -> None:
        settings = {"node": values} if values else {}
        self.resets.put(Reset(run_id=run_id, settings=settings, from_defaults=from_defaults))


@pytest.fixture
def stack() -> Iterator[_Stack]:
    yield from _running(_Stack(fail_label="broken"))


def _running(s: _Stack) -> Iterator[_Stack]:
    old = os.environ.get("SEMNAV_STACK_ID")
    s.thread.start()
    yield s
    s.stop.set()
    s.thread.join(10.0)
    assert not s.thread.is_alive()
    s.bus.close()
    s.peer.close()
    if old is None:
        os.environ.pop("SEMNAV_STACK_ID", None)
    else:
        os.environ["SEMNAV_STACK_ID"] = old


def _status_of(stack: _Stack, run_id: str) -> ServiceStatus:
    def up() -> ServiceStatus | None:
        s = stack.status.take()
        return s if s is not None and s.run_id == run_id and s.state == "running" else None

    return wait_for(up, 10.0, f"the status of run {run_id}")


def test_a_reset_restarts_the_node_fresh_with_the_reset_settings(stack: _Stack) -> None:
    assert stack.command_for(1.5).vx == 3.0  # start settings: gain 2 from --set
    first = stack.nodes[0]
    assert stack.bus.status.get("poses") == 1
    stack.reset("run-1", gain=0.5, label="episode")
    status = _status_of(stack, "run-1")
    assert status.counters.get("poses", 0) == 0 and status.counters["resets"] == 1
    assert os.environ["SEMNAV_STACK_ID"] == "run-1"
    cmd = stack.command_for(4.0)
    assert cmd.vx == 2.0 and cmd.seq == 0  # the new node's publisher counts from 0
    assert stack.nodes[1] is not first
    assert stack.seen == [("start", 1.5), ("episode", 4.0)]  # the old node saw nothing more
    assert len(first.poses) == 0


def test_a_reset_without_settings_goes_back_to_the_start_settings(stack: _Stack) -> None:
    stack.reset("run-1", gain=0.5)
    _status_of(stack, "run-1")
    stack.reset("run-2")
    _status_of(stack, "run-2")
    assert stack.command_for(1.0).vx == 2.0


def test_a_reset_from_defaults_drops_the_start_overrides(stack: _Stack) -> None:
    stack.reset("run-1", from_defaults=True, label="episode")
    _status_of(stack, "run-1")
    assert stack.command_for(3.0).vx == 3.0  # gain back at its default 1.0, not --set's 2.0
    stack.reset("run-2", from_defaults=True, gain=4.0)
    _status_of(stack, "run-2")
    assert stack.command_for(1.0).vx == 4.0
    assert stack.seen[-1] == ("start", 1.0)


def test_a_reset_with_bad_settings_is_refused_and_the_node_comes_back(stack: _Stack) -> None:
    stack.reset("run-1", gain=0.5, label="episode")
    _status_of(stack, "run-1")
    stack.reset("run-2", gain=-1.0)
    wait_for(lambda: stack.bus.status.get("reset_rejected") == 1, 10.0, "the refusal")
    assert "gain" in (stack.bus.status.last_error or "")
    assert stack.command_for(2.0).vx == 1.0  # back with run-1's settings
    assert stack.bus.run_id == "run-1"


def test_a_reset_whose_node_cannot_start_falls_back(stack: _Stack) -> None:
    stack.reset("run-1", label="broken")
    wait_for(lambda: stack.bus.status.get("reset_rejected") == 1, 10.0, "the refusal")
    assert "did not start" in (stack.bus.status.last_error or "")
    assert stack.command_for(1.0).vx == 2.0
    assert stack.thread.is_alive()


def test_stop_ends_the_service_without_a_reset(stack: _Stack) -> None:
    stack.command_for(1.0)
    stack.stop.set()
    stack.thread.join(10.0)
    assert not stack.thread.is_alive()
    assert len(stack.nodes) == 1


@contextmanager
def _restarted(inherited: str) -> Iterator[_Stack]:
    """A process started again by the supervisor, handed ``inherited`` (RESET_ENV)."""
    yield from _running(_Stack(fail_label="broken", inherited=inherited))


def _handed(run_id: str, from_defaults: bool = False, **values: Any) -> str:
    reset = Reset(
        run_id=run_id, settings={"node": values, "other": {"x": 1}}, from_defaults=from_defaults
    )
    return handed_over(reset, "node")


def test_the_hand_over_holds_the_services_own_settings_only() -> None:
    got = Reset.model_validate_json(_handed("ep-3", True, gain=0.5))
    assert (got.run_id, got.settings, got.from_defaults) == ("ep-3", {"node": {"gain": 0.5}}, True)
    bare = Reset(run_id="ep-4", settings={"other": {"x": 1}})
    assert Reset.model_validate_json(handed_over(bare, "node")).settings == {}


def test_a_restarted_process_starts_as_of_the_reset_it_was_handed() -> None:
    with _restarted(_handed("ep-3", gain=0.5, label="episode")) as s:
        status = _status_of(s, "ep-3")  # its very first node belongs to the episode
        assert status.counters["resets"] == 1
        assert os.environ["SEMNAV_STACK_ID"] == "ep-3"  # the mapper restores that run's map
        assert s.command_for(2.0).vx == 1.0  # gain 0.5, not the start's 2.0
        assert s.seen == [("episode", 2.0)] and len(s.nodes) == 1
        s.reset("ep-4")  # the next reset as for any process
        _status_of(s, "ep-4")
        assert s.command_for(1.0).vx == 2.0


def test_a_hand_over_from_defaults_drops_the_start_overrides() -> None:
    with _restarted(_handed("ep-3", from_defaults=True, label="episode")) as s:
        _status_of(s, "ep-3")
        assert s.command_for(3.0).vx == 3.0  # default gain 1.0, --set's 2.0 dropped


@pytest.mark.parametrize(
    ("inherited", "reason"),
    [("{not json", "SEMNAV_RESET: Invalid JSON"), (_handed("ep-3", gain=-1.0), "gain")],
)
def test_a_bad_hand_over_is_refused_and_the_process_starts_with_its_start_settings(
    inherited: str, reason: str
) -> None:
    with _restarted(inherited) as s:
        assert s.command_for(1.0).vx == 2.0
        assert s.bus.status.get("reset_rejected") == 1
        assert reason in (s.bus.status.last_error or "")
        assert s.bus.run_id is None


def test_a_hand_over_whose_node_cannot_start_falls_back_to_the_start_settings() -> None:
    with _restarted(_handed("ep-3", label="broken")) as s:
        wait_for(lambda: s.bus.status.get("reset_rejected") == 1, 10.0, "the refusal")
        assert "did not start" in (s.bus.status.last_error or "")
        assert s.command_for(1.0).vx == 2.0
