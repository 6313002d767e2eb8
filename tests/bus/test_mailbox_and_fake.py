"""Mailboxes, status counting and the fake bus (no zenoh)."""

from __future__ import annotations

import threading
import time

import pytest

from schemas import decode, encode
from schemas.keys import ALL_STATUS, GOAL, POSE, Topic
from schemas.messages import Goal, PoseEstimate
from services.bus import FakeBus, FakeHub, Latest, Queue, StatusReporter, Wakeup


def test_latest_wins_and_counts_drops() -> None:
    box: Latest[int] = Latest()
    assert box.take() is None
    for i in range(5):
        box.put(i)
    assert box.take() == 4
    assert box.take() is None
    assert box.peek() == 4
    assert (box.received, box.dropped) == (5, 4)


def test_queue_keeps_order_and_bounds() -> None:
    q: Queue[int] = Queue(maxlen=3)
    for i in range(5):
        q.put(i)
    assert len(q) == 3 and q.dropped == 2
    assert q.take() == 2
    assert q.drain() == [3, 4]
    assert q.take() is None


def test_wakeup_is_not_lost_between_wait_and_check() -> None:
    w = Wakeup()
    box: Queue[int] = Queue(wakeup=w)
    box.put(1)
    assert w.wait(0.0) is True
    assert box.drain() == [1]
    assert w.wait(0.0) is False
    t = threading.Thread(target=box.put, args=(2,))
    t.start()
    assert w.wait(5.0) is True
    t.join()
    assert box.drain() == [2]


def test_status_rate_window_and_log_once(caplog: pytest.LogCaptureFixture) -> None:
    s = StatusReporter("svc")
    for k in range(10):
        s.tick(now=100.0 + 0.1 * k)
    assert s.rate_hz(now=100.95) == 10.0
    assert s.rate_hz(now=101.55) == 4.0  # ticks at 100.6 .. 100.9 remain
    with caplog.at_level("WARNING"):
        for _ in range(50):
            s.reject("goal", "x: Input should be a valid number")
    assert s.get("rejected") == 50 and s.get("rejected.goal") == 50
    assert sum("rejected goal" in r.message for r in caplog.records) == 1


def test_fake_bus_typed_round_trip_and_header_stamping() -> None:
    hub = FakeHub()
    a, b = FakeBus("a", hub), FakeBus("b", hub)
    box = b.latest(GOAL)
    pub = a.publisher(GOAL)
    sent = [pub.put(Goal(x=float(i), y=0.0)) for i in range(3)]
    got = box.take()
    assert got is not None and got.x == 2.0 and got.seq == 2 and got.source == "a"
    assert [m.seq for m in sent] == [0, 1, 2]
    assert got.wall_time > 0


def test_publisher_refuses_the_wrong_model_for_a_contract_topic() -> None:
    bus = FakeBus("a", FakeHub())
    with pytest.raises(TypeError, match="carries Goal"):
        bus.publisher(Topic("goal", PoseEstimate))
    pub = bus.publisher(GOAL)
    with pytest.raises(TypeError):
        pub.put(PoseEstimate(x=0.0, y=0.0, theta=0.0))  # type: ignore[arg-type]


def test_malformed_payloads_are_counted_never_delivered() -> None:
    hub = FakeHub()
    bus = FakeBus("b", hub)
    box = bus.queue(POSE)
    hub.put("semnav/perception/pose", b"\x00garbage")
    hub.put("semnav/perception/pose", encode(Goal(x=1.0, y=1.0)))  # wrong schema
    good = PoseEstimate(x=1.0, y=2.0, theta=0.0)
    hub.put("semnav/perception/pose", encode(good))
    assert [m.x for m in box.drain()] == [1.0]
    c = bus.status.counters()
    assert c["received"] == 3 and c["rejected"] == 2 and c["rejected.perception/pose"] == 2


def test_liveliness_and_status_heartbeat() -> None:
    hub = FakeHub()
    watcher = FakeBus("watcher", hub)
    view = watcher.liveliness()
    statuses = watcher.queue(ALL_STATUS)
    svc = FakeBus("svc", hub)
    svc.start()
    assert view.alive() == {"svc"}
    svc.status.count("widgets", 3)
    svc.publish_status()
    st = statuses.drain()[-1]
    assert st.service == "svc" and st.state == "running" and st.counters["widgets"] == 3
    svc.close()
    assert view.alive() == set()
    assert statuses.drain()[-1].state == "stopping"


def test_wall_time_is_stamped_after_the_encode() -> None:
    """The header's wall_time is rewritten in the encoded bytes just before they go out:
    the subscriber decodes the same wall_time the publisher returns, and it is no earlier
    than the start of put."""
    hub = FakeHub()
    bus = FakeBus("pub", hub)
    pub = bus.publisher(GOAL)
    t0 = time.time()
    sent = pub.put(Goal(x=1.0, y=2.0))
    _, payload = hub.sent[-1]
    got = decode(payload, Goal)
    assert got.wall_time == sent.wall_time >= t0
    assert got.seq == sent.seq and got.x == 1.0 and got.source == "pub"
