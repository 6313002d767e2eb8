"""The library at a subscriber's bus edge: ObjectLibrary/2 in, full libraries out, a key
library asked for when the deltas cannot be rebuilt."""

from __future__ import annotations

import numpy as np

from schemas.keys import LIBRARY_REQUEST, OBJECTS
from schemas.library import key_library
from schemas.messages import (
    GaussBetaState,
    MappedObject,
    ObjectLibrary,
    ObjectLibraryDelta,
    Tsdf,
)
from services.bus import FakeBus, FakeHub
from services.bus import library as bus_library


def full(fill: float, n: int = 2) -> ObjectLibrary:
    d = np.full((2, 2, 2), fill, np.float32)
    return ObjectLibrary(
        objects=[
            MappedObject(
                id=i,
                class_name="box",
                stationarity=1,
                position=[float(i), 0.0, 0.2],
                heading=0.0,
                consistency=0.8,
                state=GaussBetaState(mu=0.0, sigma=0.1, alpha=2.0, beta=1.0),
                n_observations=2,
                last_seen=0.0,
                tsdf=Tsdf(origin=[0.0, 0.0, 0.0], voxel_size=0.05, distance=d, weight=d + 1),
            )
            for i in range(n)
        ]
    )


def delta_of(key: ObjectLibraryDelta, frame: int) -> ObjectLibraryDelta:
    """The next frame's delta: nothing changed, so no TSDF."""
    return key.model_copy(
        update={
            "key": False,
            "frame_seq": frame,
            "objects": [o.model_copy(update={"tsdf": None}) for o in key.objects],
        }
    )


def test_full_libraries_come_out_and_a_late_subscriber_asks_for_a_key() -> None:
    hub = FakeHub()
    mapper, early = FakeBus("mapper", hub), FakeBus("cbf", hub)
    requests = mapper.queue(LIBRARY_REQUEST)
    libs = early.library_queue()
    pub = mapper.publisher(OBJECTS)
    key = key_library(full(0.3), "s")
    pub.put(key.model_copy(update={"frame_seq": 0}))
    pub.put(delta_of(key, 1))
    got = libs.drain()
    assert [(lib.frame_seq, lib.seq) for lib in got] == [(0, 0), (1, 1)]
    assert all(isinstance(lib, ObjectLibrary) for lib in got)
    assert float(got[1].objects[1].tsdf.distance[0, 0, 0]) == np.float32(0.3)
    assert not requests.drain()

    late = FakeBus("dashboard", hub)
    late_libs = late.latest_library()
    pub.put(delta_of(key, 2))  # the early one rebuilds it, the late one cannot
    assert late_libs.take() is None
    assert [lib.frame_seq for lib in libs.drain()] == [2]
    (req,) = requests.drain()
    assert req.source == "dashboard" and "before any key library" in req.reason
    assert late.status.get("library_gaps") == 1 and late.status.get("library_requests") == 1
    assert late.status.last_error is not None and "library seq 2" in late.status.last_error
    pub.put(key.model_copy(update={"frame_seq": 3}))  # the mapper answers with a key
    lib = late_libs.take()
    assert lib is not None and lib.frame_seq == 3 and len(lib.objects) == 2
    for bus in (mapper, early, late):
        bus.close()


def test_requests_are_rate_limited(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    now = [100.0]
    monkeypatch.setattr("services.bus.library.time.monotonic", lambda: now[0])
    hub = FakeHub()
    mapper, late = FakeBus("mapper", hub), FakeBus("planner", hub)
    requests = mapper.queue(LIBRARY_REQUEST)
    late.latest_library()
    pub = mapper.publisher(OBJECTS)
    key = key_library(full(0.1), "s")
    for frame in range(3):
        pub.put(delta_of(key, frame))
    assert len(requests.drain()) == 1 and late.status.get("library_gaps") == 3
    now[0] += bus_library.REQUEST_EVERY
    pub.put(delta_of(key, 3))
    assert len(requests.drain()) == 1
    mapper.close()
    late.close()
