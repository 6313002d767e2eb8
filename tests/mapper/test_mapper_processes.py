"""The mapper as a real process on a zenoh router: killed mid-run and restarted from its
snapshot; and in the scene_change stack (simulator, perception, mapper) with the test as
the controller."""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np
import pytest

from schemas.keys import (
    CMD_VEL,
    OBSERVATIONS,
    SIM_CONTROL,
    SIM_FRAME,
    SIM_TRUTH,
    status_topic,
)
from schemas.messages import (
    Frame,
    GroundTruth,
    MappedObject,
    ObjectLibrary,
    ServiceStatus,
    SimControl,
    TruthObject,
)
from services.bus import Bus, BusConfig, Latest, Queue, open_bus
from services.mapper.integration import ObjectMap
from services.mapper.persistence import load_snapshot
from tests.conftest import Procs
from tests.mapper.test_mapper_node import observation_message, scene_frame
from tests.schemas.samples import velocity_command
from tests.util import wait_for

SNAPSHOT_EVERY = 3
OBSERVATION_RANGE = 5.0
"""m: perception depth_cutoff and mapper depth_range of the scene_change test."""
STOP_X = 2.0
"""m: the test's controller drives along +x up to here, then stands still."""
MAX_FRAMES = 80
"""scene_change frames at most (0.2 s each; the push is at 6-7 s)."""


def _start_mapper(procs: Procs, router: str, snapshot: Path, every: int) -> None:
    procs.service(
        "mapper",
        router,
        f"snapshot_path={str(snapshot)!r}",
        f"snapshot_every={every}",
        "run_id='one-stack-start'",  # a restart inside the same run
    )


def _on_disk(path: Path) -> ObjectMap | None:
    """The snapshot at ``path`` if there is one (read without moving anything)."""
    return load_snapshot(path.read_bytes())[0] if path.exists() else None


@pytest.mark.parametrize("every", [SNAPSHOT_EVERY, 1], ids=["every-3", "every-frame"])
def test_killed_mapper_restarts_with_the_same_library(
    router: str, test_bus: Bus, procs: Procs, tmp_path: Path, every: int
) -> None:
    """SIGKILL mid-run, then a restart from the snapshot. Snapshots are written by a
    background thread; with one due every frame the kill comes while a write is under
    way, and the file must still be the latest complete snapshot."""
    snapshot = tmp_path / "mapper" / "library.msgpack"
    libraries = test_bus.library_queue(maxlen=1000)
    status = test_bus.queue(status_topic("mapper"), maxlen=1000)
    observations = test_bus.publisher(OBSERVATIONS)
    view = test_bus.liveliness()

    _start_mapper(procs, router, snapshot, every)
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
        answered[0.2 * n] = wait_for(partial(answer_to, n, False), 15.0, f"frame {n}")
        on_disk = _on_disk(snapshot)
        if on_disk is not None and on_disk.frame_count >= 2 * SNAPSHOT_EVERY:
            break
    procs.procs[-1].kill()  # SIGKILL: no shutdown snapshot
    procs.procs[-1].wait()
    saved = _on_disk(snapshot)  # complete: it passes its crc32 check
    assert saved is not None and saved.frame_count % every == 0
    before = answered[saved.stamp]  # the library published for the snapshot's frame
    assert [(o.id, o.class_name) for o in before.objects] == [
        (0, "drawer_wheeled"),
        (1, "drawer_static"),
    ]
    assert sorted(saved.objects) == [0, 1]
    wait_for(lambda: not view.is_alive("mapper"), 10.0, "the killed mapper's token to go")
    libraries.drain()
    status.drain()

    _start_mapper(procs, router, snapshot, every)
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
    last = max(answered)  # the stamp of the last library published before the kill
    if after.frame_seq == -1:  # snapshot + journal: at most the last frame's updates lost
        assert after.stamp >= last - 0.2 - 1e-9, (after.stamp, last)
        before = answered[after.stamp]
    else:
        before = answered[last]
    assert [(o.id, o.class_name, o.stationarity) for o in after.objects] == [
        (o.id, o.class_name, o.stationarity) for o in before.objects
    ]
    ev_before = np.array([o.consistency for o in before.objects])
    ev_after = np.array([o.consistency for o in after.objects])
    if after.frame_seq == -1:  # exactly what was published for that frame
        np.testing.assert_allclose(ev_after, ev_before, atol=1e-9)
        assert [o.n_observations for o in after.objects] == [
            o.n_observations for o in before.objects
        ]
    else:  # one more (consistent) frame on top of it (or of the frame before it)
        np.testing.assert_allclose(ev_after, ev_before, atol=0.05)
        assert all(
            a.n_observations - b.n_observations in (0, 1)
            for a, b in zip(after.objects, before.objects, strict=True)
        )
    for a, b in zip(after.objects, before.objects, strict=True):
        assert np.linalg.norm(np.subtract(a.position, b.position)) < 0.05


def test_scene_change_pushed_drawer_is_replaced_walls_stay(
    router: str, test_bus: Bus, procs: Procs, tmp_path: Path
) -> None:
    """Simulator, perception and mapper as processes; the test is the controller: it answers
    every frame (after the mapper has published that frame's library) with vx = 0.4 m/s
    until the robot is at x = 2 m, then stops, so the drawer stays in view 2.3 m ahead.

    The observation range is 5 m instead of the default 3 m (perception ``depth_cutoff``,
    mapper ``depth_range``): driving down the middle, the side walls enter the 69 degree
    view no nearer than 2.55 / tan(34.5 deg) = 3.7 m, so with 3 m they are never mapped."""
    frames = test_bus.queue(SIM_FRAME, maxlen=1000)
    truths = test_bus.queue(SIM_TRUTH, maxlen=1000)
    libraries = test_bus.library_queue(maxlen=1000)
    status = test_bus.latest(status_topic("mapper"))
    view = test_bus.liveliness()
    snapshot = tmp_path / "library.msgpack"
    procs.service(
        "mapper", router, f"snapshot_path={str(snapshot)!r}", f"depth_range={OBSERVATION_RANGE}"
    )
    procs.service("perception", router, f"depth_cutoff={OBSERVATION_RANGE}")
    procs.service(
        "simulator",
        router,
        "scenario=scene_change",
        "clock=lockstep",
        "camera.width=320",
        "camera.height=240",
        "start_paused=true",
    )
    with open_bus("controller", BusConfig(connect=[router])) as controller:
        commands = controller.publisher(CMD_VEL)
        control = controller.publisher(SIM_CONTROL)
        wait_for(
            lambda: all(view.is_alive(s) for s in ("mapper", "perception", "simulator")),
            30.0,
            "the three services' liveliness tokens",
        )
        # a heartbeat of each comes a second after its subscriptions were declared, so by
        # then the frames reach perception and the observations reach the mapper
        for service in ("perception", "mapper"):
            beat = test_bus.latest(status_topic(service))
            wait_for(beat.take, 20.0, f"a status of {service}")
        controller.start()  # the simulator now waits for our commands

        def resumed() -> Frame | None:
            control.put(SimControl(action="resume"))
            return frames.take()

        first = wait_for(resumed, 20.0, "the first frame", interval=0.3)
        pending = [first]
        runs: list[tuple[GroundTruth, ObjectLibrary]] = []
        truth_by_seq: dict[int, GroundTruth] = {}
        replaced_at: int | None = None
        for n in range(MAX_FRAMES):
            if not pending:
                pending = [wait_for(frames.take, 10.0, f"frame {n}")]
            frame = pending.pop(0)
            assert frame.frame_seq == n

            def truth_of_frame(n: int = n) -> GroundTruth | None:
                truth_by_seq.update((g.frame_seq, g) for g in truths.drain())
                return truth_by_seq.get(n)

            truth = wait_for(truth_of_frame, 10.0, f"the truth of frame {n}")
            library = wait_for(
                partial(_library_of, libraries, n), 10.0, f"the library of frame {n}"
            )
            runs.append((truth, library))
            vx = 0.4 if truth.robot.x < STOP_X else 0.0
            commands.put(velocity_command(vx, pose_seq=n, frame_seq=n))
            if replaced_at is None and _respawned(runs):
                replaced_at = n
            if replaced_at is not None and n >= replaced_at + 5:
                break
        counters = wait_for(
            partial(_counters_after, status, len(runs)), 10.0, "a status with every frame"
        )

    drawer_y = np.array([_truth_drawer(t).position[1] for t, _ in runs])
    moving = np.flatnonzero(np.abs(drawer_y - drawer_y[0]) > 1e-6)
    assert moving.size > 0, "the scripted push never happened"
    push_start = int(moving[0])
    push_end = int(np.flatnonzero(np.abs(drawer_y - drawer_y[-1]) < 1e-6)[0])
    assert drawer_y[0] == pytest.approx(1.25) and drawer_y[-1] == pytest.approx(0.75)

    # the drawer before the push: one consistent drawer_wheeled object at its pose
    _, lib0 = runs[push_start - 1]
    drawers0 = [o for o in lib0.objects if o.class_name == "drawer_wheeled"]
    assert len(drawers0) == 1 and drawers0[0].stationarity == 0
    old = drawers0[0]
    assert old.consistency > 0.9
    assert _xy_error(old, runs[push_start - 1][0]) <= 0.05

    # after the push its E[v] falls; it is removed (E[v] < theta_stat = 0.4) while in view
    old_ev = [_consistency(lib, old.id) for _, lib in runs]
    removed_at = next(i for i in range(push_start, len(runs)) if old_ev[i] is None)
    assert push_end < removed_at <= push_end + 12, (push_end, removed_at)
    seen_after = [v for v in old_ev[push_end:removed_at] if v is not None]
    assert seen_after[-1] < 0.5 and np.all(np.diff(seen_after) < 0)
    assert counters["objects_removed"] == 1

    # a new drawer object at the new pose, within one voxel (5 cm) in the floor plane
    assert replaced_at is not None and replaced_at >= removed_at
    truth_n, lib_n = runs[-1]
    new = [o for o in lib_n.objects if o.class_name == "drawer_wheeled"]
    assert len(new) == 1 and new[0].id != old.id
    error = _xy_error(new[0], truth_n)
    print(
        f"scene_change: push frames {push_start}-{push_end}, old drawer removed at frame "
        f"{removed_at} (last E[v] {seen_after[-1]:.3f}), new drawer at frame {replaced_at}, "
        f"{error * 100:.1f} cm from the truth"
    )
    assert error <= 0.05

    # the walls: both side walls mapped and above 0.9 from the push to the end
    walls = {o.id for o in lib0.objects if o.class_name == "wall"}
    assert len(walls) == 2
    for _, lib in runs[push_start:]:
        evs = {o.id: o.consistency for o in lib.objects if o.class_name == "wall"}
        assert set(evs) == walls and min(evs.values()) > 0.9, evs
    assert counters.get("observations_rejected", 0) == 0 and counters.get("errors", 0) == 0


def _counters_after(status: Latest[ServiceStatus], frames: int) -> dict[str, int] | None:
    s = status.take()
    ok = s is not None and s.counters.get("frames_integrated", 0) >= frames
    return s.counters if s is not None and ok else None


def _library_of(libraries: Queue[ObjectLibrary], n: int) -> ObjectLibrary | None:
    return next((lib for lib in libraries.drain() if lib.frame_seq == n), None)


def _truth_drawer(truth: GroundTruth) -> TruthObject:
    return next(o for o in truth.objects if o.name == "drawer")


def _xy_error(obj: MappedObject, truth: GroundTruth) -> float:
    d = _truth_drawer(truth)
    return float(np.hypot(obj.position[0] - d.position[0], obj.position[1] - d.position[1]))


def _consistency(library: ObjectLibrary, object_id: int) -> float | None:
    return next((o.consistency for o in library.objects if o.id == object_id), None)


def _respawned(runs: list[tuple[GroundTruth, ObjectLibrary]]) -> bool:
    """A drawer object appeared whose id is newer than the first drawer's."""
    ids = [o.id for _, lib in runs for o in lib.objects if o.class_name == "drawer_wheeled"]
    return len(set(ids)) >= 2
