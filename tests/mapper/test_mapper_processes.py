"""The mapper as a real process on a zenoh router: killed mid-run and restarted from its
snapshot; and in the scene_change stack (simulator, perception, mapper) with the test as
the controller."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from schemas.messages import ObjectLibrary, Observations, ServiceStatus
from services.bus import Bus
from services.mapper.library import ObjectLibrary as Library
from tests.conftest import Procs
from tests.mapper.test_mapper_node import observation_message, scene_frame
from tests.util import wait_for

SNAPSHOT_EVERY = 3


def _start_mapper(procs: Procs, router: str, snapshot: Path) -> None:
    procs.start(
        "-m", "services.mapper", "--connect", router, "--log-level", "WARNING",
        "--set", f"snapshot_path={str(snapshot)!r}", "--set", f"snapshot_every={SNAPSHOT_EVERY}",
    )


def _on_disk(path: Path) -> Library | None:
    """The snapshot at ``path`` if there is one (read without moving anything)."""
    return Library.from_snapshot_bytes(path.read_bytes()) if path.exists() else None


def test_killed_mapper_restarts_with_the_same_library(
    router: str, test_bus: Bus, procs: Procs, tmp_path: Path
) -> None:
    snapshot = tmp_path / "mapper" / "library.msgpack"
    libraries = test_bus.queue("mapper/objects", ObjectLibrary, maxlen=1000)
    status = test_bus.queue("status/mapper", ServiceStatus, maxlen=1000)
    observations = test_bus.publisher("perception/observations", Observations)
    view = test_bus.liveliness()

    _start_mapper(procs, router, snapshot)
    wait_for(lambda: view.is_alive("mapper"), 20.0, "the mapper's liveliness token")

    def answer_to(n: int, resend: bool) -> ObjectLibrary | None:
        if resend:
            observations.put(observation_message(scene_frame(n), 0.2 * n, n))
        return next((lib for lib in libraries.drain() if lib.frame_seq == n), None)

    # subscriptions propagate asynchronously: re-send frame 0 until it is answered (the
    # mapper may integrate it more than once; that only adds observations of frame 0)
    answered = {0.0: wait_for(lambda: answer_to(0, True), 15.0, "frame 0", interval=0.3)}
    # feed frames until the second snapshot is on disk, then kill the mapper mid-run
    for n in range(1, 6 * SNAPSHOT_EVERY):
        observations.put(observation_message(scene_frame(n), 0.2 * n, n))
        answered[0.2 * n] = wait_for(lambda n=n: answer_to(n, False), 15.0, f"frame {n}")
        on_disk = _on_disk(snapshot)
        if on_disk is not None and on_disk.frame_count >= 2 * SNAPSHOT_EVERY:
            break
    procs.procs[-1].kill()  # SIGKILL: no shutdown snapshot
    procs.procs[-1].wait()
    saved = _on_disk(snapshot)
    assert saved is not None and saved.frame_count % SNAPSHOT_EVERY == 0
    before = answered[saved.stamp]  # the library published for the snapshot's frame
    assert [(o.id, o.class_name) for o in before.objects] == [
        (0, "drawer_wheeled"),
        (1, "drawer_static"),
    ]
    assert sorted(saved.objects) == [0, 1]
    wait_for(lambda: not view.is_alive("mapper"), 10.0, "the killed mapper's token to go")
    libraries.drain()
    status.drain()

    _start_mapper(procs, router, snapshot)
    wait_for(lambda: view.is_alive("mapper"), 20.0, "the restarted mapper's token")
    restored_status = wait_for(
        lambda: next((s for s in status.drain() if s.state != "starting"), None),
        10.0,
        "a status of the restarted mapper",
    )
    assert restored_status.counters.get("snapshot_restored") == 1
    assert restored_status.counters.get("objects") == 2
    assert restored_status.counters.get("snapshot_corrupt", 0) == 0

    # the first library the restarted mapper publishes: the restored one (frame_seq -1)
    # if it reached us, else the one of the next frame we send
    n_next = 100

    def first_after_restart() -> ObjectLibrary | None:
        got = libraries.drain()
        if got:
            return got[0]
        observations.put(observation_message(scene_frame(n_next), 0.2 * n_next, n_next))
        return None

    after = wait_for(first_after_restart, 15.0, "the first library after restart", interval=0.3)
    assert after.frame_seq in (-1, n_next)
    assert [(o.id, o.class_name, o.stationarity) for o in after.objects] == [
        (o.id, o.class_name, o.stationarity) for o in before.objects
    ]
    ev_before = np.array([o.consistency for o in before.objects])
    ev_after = np.array([o.consistency for o in after.objects])
    if after.frame_seq == -1:  # exactly what was snapshot
        np.testing.assert_allclose(ev_after, ev_before, atol=1e-9)
        assert [o.n_observations for o in after.objects] == [
            o.n_observations for o in before.objects
        ]
    else:  # one more (consistent) frame on top of it
        np.testing.assert_allclose(ev_after, ev_before, atol=0.05)
        assert [o.n_observations for o in after.objects] == [
            o.n_observations + 1 for o in before.objects
        ]
    for a, b in zip(after.objects, before.objects, strict=True):
        assert np.linalg.norm(np.subtract(a.position, b.position)) < 0.05

