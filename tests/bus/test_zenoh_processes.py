"""Two real processes exchanging messages over zenoh on a free loopback port."""

from __future__ import annotations

import os
import signal
import time

import numpy as np

from schemas.messages import Frame, Goal
from services.bus import Bus
from tests.conftest import Procs
from tests.schemas.samples import frame
from tests.util import wait_for


def start_ping(procs: Procs, router: str, test_bus: Bus) -> int:
    view = test_bus.liveliness()
    p = procs.start("-m", "services.bus.ping", "--connect", router, "--log-level", "WARNING")
    wait_for(lambda: view.is_alive("ping"), 20.0, "the ping process's liveliness token")
    return p.pid


def test_round_trip_between_processes(router: str, test_bus: Bus, procs: Procs) -> None:
    pongs = test_bus.queue("diag/pong/goal", Goal)
    frames = test_bus.queue("diag/pong/frame", Frame)
    start_ping(procs, router, test_bus)
    pub = test_bus.publisher("diag/ping/goal", Goal)
    fpub = test_bus.publisher("diag/ping/frame", Frame)
    # subscriptions propagate asynchronously: ping until the first answer comes back
    wait_for(lambda: pub.put(Goal(x=-1.0, y=0.0)) and pongs.drain(), 10.0, "first pong")
    sent = [pub.put(Goal(x=float(i), y=2.0 * i)) for i in range(20)]
    first = sent[0].seq
    got: list[Goal] = []

    def collect() -> bool:
        got.extend(g for g in pongs.drain() if g.frame_seq >= first)  # skip warm-up pongs
        return len(got) >= 20

    wait_for(collect, 10.0, "20 pongs")
    assert [g.frame_seq for g in got] == [s.seq for s in sent]
    assert [g.x for g in got] == [float(i) for i in range(20)]
    assert all(g.source == "ping" for g in got)
    f = frame()
    fpub.put(f)
    back = wait_for(frames.take, 10.0, "frame echo")
    np.testing.assert_array_equal(back.depth, f.depth)
    np.testing.assert_array_equal(back.instance, f.instance)


def test_killed_and_frozen_processes_leave_liveliness(
    router: str, test_bus: Bus, procs: Procs
) -> None:
    view = test_bus.liveliness()
    pid = start_ping(procs, router, test_bus)
    os.kill(pid, signal.SIGSTOP)
    t0 = time.monotonic()
    # the lease is 1 s (zenoh's default 10 s would leave a frozen service 'alive' for 10 s)
    wait_for(lambda: not view.is_alive("ping"), 8.0, "the frozen process's token to expire")
    frozen_for = time.monotonic() - t0
    os.kill(pid, signal.SIGCONT)
    os.kill(pid, signal.SIGKILL)
    assert frozen_for < 8.0
    pid2 = start_ping(procs, router, test_bus)
    os.kill(pid2, signal.SIGKILL)
    wait_for(lambda: not view.is_alive("ping"), 5.0, "the killed process's token to vanish")
