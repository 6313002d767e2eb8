"""Latched topics: a late subscriber gets the current goal, on the fake and the zenoh bus;
a restarted controller gets its goal back without anyone sending it again."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from schemas.keys import CBF_GRID, CMD_VEL, GOAL, LATCHED, POSE
from schemas.messages import CbfGrid, CbfParams, Goal, PoseEstimate, VelocityCommand
from services.bus import Bus, BusConfig, FakeBus, FakeHub, open_bus
from services.controller.config import ControllerSettings
from services.controller.node import ControllerNode
from tests.util import wait_for


def test_goal_is_latched_in_the_contract() -> None:
    assert "goal" in LATCHED


def test_fake_bus_late_subscriber_gets_the_newest_goal_of_live_publishers() -> None:
    hub = FakeHub()
    cli, dash = FakeBus("cli", hub), FakeBus("dashboard", hub)
    cli.publisher(GOAL).put(Goal(x=1.0, y=0.0))
    dash.publisher(GOAL).put(Goal(x=2.0, y=0.0))  # the newer one
    late = FakeBus("controller", hub)
    box = late.latest(GOAL)
    got = box.take()
    assert got is not None and (got.x, got.source) == (2.0, "dashboard")
    # the cli's older goal arriving after it (a late history reply) is dropped and counted
    key, older = hub.sent[0]
    hub.put(key, older)
    assert late.status.get("latched_older.goal") == 1
    assert box.take() is None
    dash.close()  # its publisher is gone: nobody serves its goal any more
    after = FakeBus("controller2", hub).latest(GOAL).take()
    assert after is not None and after.x == 1.0


def test_fake_bus_non_latched_topics_are_not_replayed() -> None:
    hub = FakeHub()
    FakeBus("perception", hub).publisher(POSE).put(PoseEstimate(x=0.0, y=0.0, theta=0.0))
    assert FakeBus("late", hub).latest(POSE).take() is None


def test_zenoh_late_subscriber_gets_the_current_goal(router: str, test_bus: Bus) -> None:
    old = open_bus("cli", BusConfig(connect=[router]))
    new = open_bus("dashboard", BusConfig(connect=[router]))
    late: Bus | None = None
    try:
        old.publisher(GOAL).put(Goal(x=1.0, y=0.0))
        new.publisher(GOAL).put(Goal(x=2.0, y=0.5, tolerance=0.3))
        # nobody subscribed when they were put: only the publishers' caches hold them
        late = open_bus("controller", BusConfig(connect=[router]))
        box = late.latest(GOAL)
        wait_for(box.peek, 10.0, "the latched goal")
        # both caches answer; whichever comes first, the newest is what the box ends with
        wait_for(
            lambda: late is not None and late.status.get("received.goal") >= 2,
            10.0,
            "both publishers' goals",
        )
        got = box.peek()
        assert got is not None and (got.x, got.y, got.tolerance, got.source) == (
            2.0,
            0.5,
            0.3,
            "dashboard",
        )
        # a plain subscriber (any zenoh client) still sees every put live
        plain = test_bus.queue(GOAL)  # latched too, through the bus: starts with it
        wait_for(lambda: len(plain) >= 1, 10.0, "goal on the test bus")
        plain.drain()
        new.publisher(GOAL).put(Goal(x=3.0, y=0.0))
        live = wait_for(
            lambda: next((g for g in plain.drain() if g.x == 3.0), None), 10.0, "the live put"
        )
        assert live.source == "dashboard"
        wait_for(
            lambda: (g := box.peek()) is not None and g.x == 3.0,
            10.0,
            "the new goal at the late subscriber",
        )
    finally:
        for b in (late, new, old):
            if b is not None:
                b.close()


def _grid() -> CbfGrid:
    h = np.full((41, 81), 1.8, np.float32)  # open floor: x in [-1, 3], y in [-1, 1]
    return CbfGrid(
        origin=[-1.0, -1.0],
        resolution=0.05,
        h=h,
        object_id=np.full(h.shape, -1, np.int32),
        mode="semantic",
        params=CbfParams(
            theta_z=1.0, theta_zero=0.15, cutoff=1.8, bias=0.75, lambda_c=3.0, lambda_s=2.0
        ),
        library_seq=0,
        library_stamp=0.0,
        library_frame_seq=0,
    )


@contextmanager
def controller(router: str) -> Iterator[None]:
    """A controller node (realtime clock) on its own zenoh session, in a thread."""
    bus = open_bus("controller", BusConfig(connect=[router]))
    node = ControllerNode(bus, ControllerSettings(clock="realtime"))
    bus.start()
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(10.0)
        bus.close()


def test_a_restarted_controller_gets_its_goal_back(router: str, test_bus: Bus) -> None:
    """The goal is sent once, to the first controller; a second one, started after the
    first stopped, drives to it (status ok, towards +x) without the goal being sent again."""
    cmds = test_bus.queue(CMD_VEL, maxlen=1000)
    grids = test_bus.publisher(CBF_GRID)
    poses = test_bus.publisher(POSE)
    goals = test_bus.publisher(GOAL)
    n = iter(range(100_000))

    def drive() -> VelocityCommand | None:
        k = next(n)
        grids.put(_grid().model_copy(update={"frame_seq": k, "library_frame_seq": k}))
        poses.put(PoseEstimate(x=0.0, y=0.0, theta=0.0, frame_seq=k))
        return next((c for c in cmds.drain() if c.status == "ok"), None)

    with controller(router):
        goals.put(Goal(x=2.0, y=0.0))
        first = wait_for(drive, 20.0, "the first controller driving", interval=0.05)
        assert first.vx > 0.1
    cmds.drain()
    with controller(router):
        statuses: list[str] = []

        def drive_again() -> VelocityCommand | None:
            c = drive()
            statuses.extend(x.status for x in cmds.drain())
            return c

        again = wait_for(drive_again, 20.0, "the restarted controller driving", interval=0.05)
        assert again.vx > 0.1 and again.source == "controller"
    assert test_bus.status.get("published") > 0
