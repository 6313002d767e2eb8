"""The supervisor's start goal is served until a newer goal supersedes it, then withdrawn:
a service restarted after the newer goal's sender has gone gets no goal, never the
superseded start goal (a restarted controller drove back to it before)."""

from __future__ import annotations

import pytest

from schemas.keys import GOAL
from schemas.messages import Goal
from services.bus import Bus, BusConfig, FakeBus, FakeHub, open_bus
from services.supervisor.goal import StartGoal
from tests.util import wait_for

START, CLICK = Goal(x=8.0, y=0.0, tolerance=0.2), Goal(x=2.0, y=-1.5, tolerance=0.3)


def test_a_late_service_gets_the_start_goal_while_nothing_supersedes_it() -> None:
    hub = FakeHub()
    start = StartGoal(FakeBus("supervisor", hub), START)
    assert start.sent.source == "supervisor" and start.sent.seq == 0
    assert not start.check() and start.served  # its own goal supersedes nothing
    got = FakeBus("controller", hub).latest(GOAL).take()
    assert got is not None and (got.x, got.y, got.source) == (8.0, 0.0, "supervisor")
    assert not start.check() and start.superseded_by is None


def test_a_newer_goal_withdraws_the_start_goal_and_a_restarted_service_waits() -> None:
    hub = FakeHub()
    start = StartGoal(FakeBus("supervisor", hub), START)
    cli = FakeBus("cli", hub)
    cli.publisher(GOAL).put(CLICK)
    assert start.check()  # the loop's pass after the click
    assert not start.served and not start.check()  # once
    assert start.superseded_by is not None and start.superseded_by.x == CLICK.x
    # while the click's sender lives, a restarted controller gets the click
    got = FakeBus("controller", hub).latest(GOAL).take()
    assert got is not None and (got.x, got.source) == (CLICK.x, "cli")
    cli.close()
    # after it has gone: no goal at all, not the start goal the click replaced
    assert FakeBus("controller2", hub).latest(GOAL).take() is None


def test_an_older_goal_delivered_late_does_not_withdraw_it() -> None:
    hub = FakeHub()
    early = FakeBus("cli", hub)
    early.publisher(GOAL).put(CLICK)  # before the supervisor's start goal
    start = StartGoal(FakeBus("supervisor", hub), START)
    key, older = hub.sent[0]
    hub.put(key, older)  # e.g. a late history reply
    assert not start.check() and start.served
    early.close()
    got = FakeBus("controller", hub).latest(GOAL).take()
    assert got is not None and got.source == "supervisor"


def test_a_closed_publisher_refuses_to_put() -> None:
    pub = FakeBus("cli", FakeHub()).publisher(GOAL)
    pub.close()
    pub.close()  # idempotent
    with pytest.raises(RuntimeError, match="goal: the publisher is closed"):
        pub.put(CLICK)


def test_zenoh_withdrawn_start_goal_is_not_served_to_a_late_subscriber(router: str) -> None:
    sup = open_bus("supervisor", BusConfig(connect=[router]))
    buses: list[Bus] = [sup]
    try:
        witness = sup.publisher(GOAL)  # an older goal, kept by the same session
        witness.put(Goal(x=-1.0, y=0.0))
        start = StartGoal(sup, START)
        cli = open_bus("cli", BusConfig(connect=[router]))
        buses.append(cli)
        cli.publisher(GOAL).put(CLICK)
        wait_for(start.check, 10.0, "the supervisor to see the newer goal")
        cli.close()
        late = open_bus("controller", BusConfig(connect=[router]))
        buses.append(late)
        box = late.latest(GOAL)
        # the session answers the late subscriber's history query for both its publishers
        # at once: had the start goal's publisher stayed, the newer start goal would win
        got = wait_for(box.peek, 10.0, "the witness's goal")
        assert (got.x, got.source) == (-1.0, "supervisor")
        assert late.status.get("received.goal") == 1
    finally:
        for b in reversed(buses):
            b.close()
