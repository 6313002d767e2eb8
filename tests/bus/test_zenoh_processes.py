"""Two real processes exchanging messages over zenoh on a free loopback port."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest
import zenoh

from schemas.keys import SIM_FRAME, Topic
from schemas.messages import Frame, Goal
from services.bus import Bus, BusConfig
from services.bus.config import RouterConfig
from services.bus.zenoh_bus import Router, zenoh_config
from tests.conftest import Procs
from tests.schemas.samples import frame
from tests.util import free_port, wait_for


def start_ping(procs: Procs, router: str, test_bus: Bus) -> int:
    view = test_bus.liveliness()
    p = procs.service("ping", router)
    wait_for(lambda: view.is_alive("ping"), 20.0, "the ping process's liveliness token")
    return p.pid


def test_round_trip_between_processes(router: str, test_bus: Bus, procs: Procs) -> None:
    pongs = test_bus.queue(Topic("diag/pong/goal", Goal))
    frames = test_bus.queue(Topic("diag/pong/frame", Frame))
    start_ping(procs, router, test_bus)
    pub = test_bus.publisher(Topic("diag/ping/goal", Goal))
    fpub = test_bus.publisher(Topic("diag/ping/frame", Frame))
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


@pytest.mark.parametrize("shared_memory", [True, False])
def test_large_payloads_go_through_shared_memory_when_enabled(shared_memory: bool) -> None:
    """BusConfig.shared_memory decides whether zenoh hands a 1.2 MB payload (a 640x480
    float32 depth image) over as shared memory or copies it through the TCP link."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = Router(RouterConfig(listen=[endpoint]))
    cfg = BusConfig(connect=[endpoint], shared_memory=shared_memory)
    a, b = zenoh.open(zenoh_config(cfg)), zenoh.open(zenoh_config(cfg))
    try:
        got: list[tuple[bool, int]] = []
        arrived = threading.Event()

        def on_sample(sample: zenoh.Sample) -> None:
            got.append((sample.payload.as_shm() is not None, len(sample.payload.to_bytes())))
            arrived.set()

        b.declare_subscriber("semnav/test/shm", on_sample)
        pub = a.declare_publisher("semnav/test/shm")
        payload = bytes(640 * 480 * 4)
        for _ in range(20):  # zenoh sets its shared-memory pool up with the first payloads
            arrived.clear()
            wait_for(lambda: (pub.put(payload), arrived.wait(0.2))[1], 20.0, "the payload")
        assert all(n == len(payload) for _, n in got)
        assert got[-1][0] is shared_memory
        if not shared_memory:
            assert not any(shm for shm, _ in got)
    finally:
        a.close()  # type: ignore[no-untyped-call]
        b.close()  # type: ignore[no-untyped-call]
        router.close()


@pytest.mark.parametrize("pool_mb", [32, 1])
def test_bus_writes_large_payloads_into_its_own_shared_memory_pool(pool_mb: int) -> None:
    """A large payload is written into the bus's pool and reaches a plain zenoh subscriber
    as shared memory with the exact bytes; a pool too small for it falls back to zenoh's
    copy (counted as shm_fallback) and the payload still arrives whole."""
    from schemas.codec import encode
    from services.bus import open_bus

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = Router(RouterConfig(listen=[endpoint]))
    cfg = BusConfig(connect=[endpoint], shm_pool_mb=pool_mb)
    raw = zenoh.open(zenoh_config(cfg))
    bus = open_bus("shmtest", cfg)
    try:
        got: list[tuple[bool, bytes]] = []
        arrived = threading.Event()

        def on_sample(sample: zenoh.Sample) -> None:
            got.append((sample.payload.as_shm() is not None, sample.payload.to_bytes()))
            arrived.set()

        raw.declare_subscriber("semnav/sim/frame", on_sample)
        pub = bus.publisher(SIM_FRAME)
        base = frame()
        cam = base.camera.model_copy(update={"width": 640, "height": 480})
        f = base.model_copy(
            update={
                "depth": np.full((480, 640), 1.5, np.float32),
                "rgb": np.zeros((480, 640, 3), np.uint8),
                "instance": np.full((480, 640), -1, np.int32),
                "camera": cam,
            }
        )
        sent: list[Frame] = []

        def put_and_wait() -> bool:
            sent.append(pub.put(f))
            return arrived.wait(0.2)

        for _ in range(10):
            arrived.clear()
            wait_for(put_and_wait, 20.0, "frame")
        shm, payload = got[-1]
        assert payload == encode(sent[-1]) and len(payload) > 3 << 20
        fallbacks = bus.status.counters().get("shm_fallback", 0)
        if pool_mb == 32:
            assert shm and fallbacks == 0
        else:
            assert fallbacks == len(sent)
    finally:
        bus.close()
        raw.close()  # type: ignore[no-untyped-call]
        router.close()
