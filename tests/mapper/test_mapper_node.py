"""The mapper's bus shell on a fake bus: libraries per observation, rejection, snapshots,
restart, corrupt snapshot, live settings, realtime drops."""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from schemas.codec import encode
from schemas.keys import LIBRARY_REQUEST, OBJECTS, OBSERVATIONS
from schemas.library import LibraryAssembler
from schemas.messages import (
    LibraryObject,
    LibraryRequest,
    MappedObject,
    ObjectLibrary,
    ObservationCamera,
    Observations,
    Pose,
)
from schemas.messages import Segment as WireSegment
from services.bus import FakeBus, FakeHub
from services.mapper import snapshots
from services.mapper.config import MapperSettings
from services.mapper.euclidean import euclidean_estimate
from services.mapper.export import MapExporter
from services.mapper.integration import ObjectMap
from services.mapper.node import MapperNode, run
from services.mapper.observation import FrameObservation
from services.mapper.persistence import (
    default_header,
    load_map,
    load_snapshot,
    save_atomic,
    snapshot_bytes,
)
from services.mapper.snapshots import SnapshotWriter
from tests.mapper.mapper_scene import Box, drawer, orbit_pose, render
from tests.node_harness import NodeHarness
from tests.util import wait_for

TWO_DRAWERS = [drawer(1, y=-0.45, stationarity=0), drawer(2, y=0.45, stationarity=1)]


def observation_message(frame: FrameObservation, stamp: float, frame_seq: int) -> Observations:
    """Observations/1 carrying a rendered frame exactly (the render's camera, its
    intrinsics and mount, at its world pose; the base pose is the camera's position)."""
    T = frame.T_world_camera
    return Observations(
        stamp=stamp,
        frame_seq=frame_seq,
        pose=Pose(x=float(T[0, 3]), y=float(T[1, 3]), theta=0.0),
        camera=ObservationCamera(
            **dataclasses.asdict(frame.camera),
            T_world_camera=np.ascontiguousarray(T, dtype=np.float64),
        ),
        depth=frame.depth,
        instance=frame.instance,
        segments=[
            WireSegment(
                instance_id=s.instance_id,
                class_name=s.class_name,
                stationarity=1 if s.stationarity else 0,
                points=s.points,
                centroid=[float(c) for c in s.centroid],
            )
            for s in frame.segments
        ],
    )


def scene_frame(i: int, boxes: list[Box] = TWO_DRAWERS) -> FrameObservation:
    return render(boxes, orbit_pose(i), seed=i)


def assert_same_objects(lib: ObjectLibrary, ref: ObjectMap, tol: float = 0.0) -> None:
    """The wire library carries exactly the core map's objects."""
    core = sorted(ref.objects.values(), key=lambda e: e.id)
    assert [o.id for o in lib.objects] == [e.id for e in core]
    for o, e in zip(lib.objects, core, strict=True):
        assert (o.class_name, o.stationarity, o.n_observations) == (
            e.class_name,
            e.stationarity,
            e.n_observations,
        )
        assert o.consistency == pytest.approx(e.consistency, abs=tol)
        assert [o.state.mu, o.state.sigma, o.state.alpha, o.state.beta] == pytest.approx(
            [e.state.mu, e.state.sigma, e.state.alpha, e.state.beta], abs=tol
        )
        np.testing.assert_allclose(o.position, e.position, atol=tol)
        np.testing.assert_allclose(o.tsdf.origin, e.tsdf.origin, atol=1e-12)
        t = e.tsdf
        want = euclidean_estimate(t.distance, t.weight, t.voxel_size)
        np.testing.assert_array_equal(o.tsdf.distance, want)
        np.testing.assert_array_equal(o.tsdf.weight, t.weight)
        assert o.tsdf.voxel_size == t.voxel_size and o.last_seen == e.last_seen


class _Service:
    """The mapper service as ``python -m services.mapper`` runs it (restore, start, loop)."""

    def __init__(self, bus: FakeBus, settings: MapperSettings) -> None:
        self.bus, self.settings = bus, settings

    def run(self, stop: threading.Event) -> None:
        run(self.bus, self.settings, stop)


class Harness(NodeHarness[_Service]):
    """The mapper service in a thread on a fake hub, with a fake perception and CBF."""

    def __init__(self, settings: MapperSettings) -> None:
        super().__init__("mapper", lambda bus: _Service(bus, settings), start_bus=False)
        self.libraries = self.peer("cbf").library_queue(maxlen=1000)

    def __enter__(self) -> Harness:
        super().__enter__()
        wait_for(lambda: self.state != "starting", 10.0, "the mapper to start")
        return self

    def put(self, msg: Observations) -> None:
        """Publish an observation from the fake perception."""
        self.publish("perception", OBSERVATIONS, msg)

    def send(self, frame: FrameObservation, stamp: float, frame_seq: int) -> None:
        """Publish ``frame`` as Observations/1."""
        self.put(observation_message(frame, stamp, frame_seq))

    def library(self, what: str = "library") -> ObjectLibrary:
        """The next library the mapper publishes."""
        return wait_for(self.libraries.take, 20.0, what)


@pytest.fixture
def settings(tmp_path: Path) -> MapperSettings:
    return MapperSettings(
        snapshot_path=tmp_path / "snap" / "library.msgpack", snapshot_every=3, run_id="run-a"
    )


def test_observations_in_libraries_out_as_the_core_computes(settings: MapperSettings) -> None:
    ref = ObjectMap(settings)
    with Harness(settings) as h:
        for n in range(5):
            frame = scene_frame(n)
            h.send(frame, 0.2 * n, 10 + n)
            report = ref.integrate(frame, 0.2 * n)
            lib = h.library(f"library of frame {10 + n}")
            assert (lib.frame_seq, lib.stamp, lib.seq) == (10 + n, 0.2 * n, n)
            assert lib.source == "mapper" and lib.schema_ == "ObjectLibrary/1"
            assert_same_objects(lib, ref)
            assert report.matched or report.spawned
        assert [(o.id, o.class_name, o.stationarity) for o in lib.objects] == [
            (0, "drawer_wheeled", 0),
            (1, "drawer_static", 1),
        ]
        assert all(o.n_observations == 5 for o in lib.objects)
        # the static drawer rises faster than the dynamic one (k = 3 on its inliers)
        assert lib.objects[1].consistency > lib.objects[0].consistency > 2 / 3
        for o, box in zip(lib.objects, TWO_DRAWERS, strict=True):
            assert np.linalg.norm(np.subtract(o.position, box.center)) <= settings.voxel_size
        assert h.counter("frames_integrated") == 5
        assert h.counter("libraries_published") == 5
        assert h.counter("objects") == 2 and h.counter("objects_spawned") == 2
        assert h.counter("objects_removed") == 0 and h.counter("forced_outliers") == 0
        assert h.counter("update_us_last") > 0
        assert h.counter("observations_rejected") == 0 and h.counter("errors") == 0
        assert h.state == "running"


def test_malformed_observation_counted_library_unchanged_and_published(
    settings: MapperSettings,
) -> None:
    with Harness(settings) as h:
        for n in range(3):
            h.send(scene_frame(n), 0.2 * n, n)
            before = h.library()
        assert len(before.objects) == 2

        # codec-valid, rejected by the core: a scaled rotation in T_world_camera
        bad = observation_message(scene_frame(3), 0.6, 3)
        T = bad.camera.T_world_camera.copy()
        T[:3, :3] *= 1.1
        bad.camera.T_world_camera = T
        h.put(bad)
        lib = h.library("library of the rejected frame")
        assert (lib.frame_seq, lib.stamp) == (3, 0.6)
        assert before.map_stamp == pytest.approx(0.4)
        assert lib.map_stamp == pytest.approx(0.4)  # its content is still frame 2's map
        assert [o.model_dump() for o in lib.objects] == [o.model_dump() for o in before.objects]
        assert h.counter("observations_rejected") == 1
        assert h.counter("frames_integrated") == 3
        assert h.state == "degraded"
        assert "observations rejected" in (h.bus.status.last_error or "")
        assert h.counter("observation_rejected_seq") == 3
        assert "T_world_camera rotation is not orthonormal" in (h.bus.status.last_error or "")

        # duplicate segment ids: rejected the same way
        dup = observation_message(scene_frame(4), 0.8, 4)
        dup.segments[1].instance_id = dup.segments[0].instance_id
        h.put(dup)
        lib = h.library("library of the second rejected frame")
        assert lib.frame_seq == 4 and lib.map_stamp == pytest.approx(0.4)
        assert [o.model_dump() for o in lib.objects] == [o.model_dump() for o in before.objects]
        assert h.counter("observations_rejected") == 2
        assert "duplicate instance_id" in (h.bus.status.last_error or "")

        # the next good frame is integrated and the state recovers
        h.send(scene_frame(5), 1.0, 5)
        lib = h.library("library after recovery")
        assert lib.frame_seq == 5 and h.counter("frames_integrated") == 4
        assert lib.map_stamp == 1.0
        assert [o.n_observations for o in lib.objects] == [4, 4]
        assert h.state == "running"
        assert h.counter("errors") == 0


def test_snapshot_every_n_frames_and_on_stop(settings: MapperSettings) -> None:
    path = settings.snapshot_path
    ref = ObjectMap(settings)
    h = Harness(settings)
    with h:
        for n in range(3):
            frame = scene_frame(n)
            ref.integrate(frame, 0.2 * n)
            h.send(frame, 0.2 * n, n)
            h.library()
        wait_for(lambda: h.counter("snapshots_written") == 1, 10.0, "the first snapshot")
        assert not any(p.name.startswith(".") for p in path.parent.iterdir())  # no temp left
        at3 = load_map(path, settings)
        assert at3.status == "loaded" and at3.objects.frame_count == 3
        assert snapshot_bytes(at3.objects) == snapshot_bytes(ref)
        for n in range(3, 5):
            frame = scene_frame(n)
            ref.integrate(frame, 0.2 * n)
            h.send(frame, 0.2 * n, n)
            h.library()
        assert h.counter("snapshots_written") == 1  # not due at frames 4 and 5
    assert h.counter("snapshots_written") == 2  # on stop
    at5 = load_map(path, settings)
    assert at5.status == "loaded" and at5.objects.frame_count == 5
    assert snapshot_bytes(at5.objects) == snapshot_bytes(ref)


def test_restart_from_the_snapshot_restores_the_same_objects(settings: MapperSettings) -> None:
    with Harness(settings) as h:
        for n in range(4):
            h.send(scene_frame(n), 0.2 * n, n)
            last = h.library()
    assert len(last.objects) == 2

    with Harness(settings) as h2:
        restored = h2.library("the restored library")
        assert h2.counter("snapshot_restored") == 1 and h2.counter("objects") == 2
        assert (restored.frame_seq, restored.stamp) == (-1, last.stamp)
        assert [(o.id, o.class_name, o.n_observations) for o in restored.objects] == [
            (o.id, o.class_name, o.n_observations) for o in last.objects
        ]
        for a, b in zip(restored.objects, last.objects, strict=True):
            assert a.consistency == pytest.approx(b.consistency, abs=1e-9)
            np.testing.assert_allclose(a.position, b.position, atol=1e-9)
            np.testing.assert_array_equal(a.tsdf.distance, b.tsdf.distance)
            np.testing.assert_array_equal(a.tsdf.weight, b.tsdf.weight)
            assert a.tsdf.origin == b.tsdf.origin
        # the map continues: the next frame matches the restored objects, spawns nothing
        h2.send(scene_frame(4), 0.8, 4)
        lib = h2.library("library after restart")
        assert [o.id for o in lib.objects] == [0, 1]
        assert [o.n_observations for o in lib.objects] == [5, 5]
        assert h2.counter("objects_spawned") == 0


def test_corrupt_snapshot_is_moved_aside_and_reported(settings: MapperSettings) -> None:
    path = settings.snapshot_path
    path.parent.mkdir(parents=True)
    path.write_bytes(b"\x93not a snapshot")
    with Harness(settings) as h:
        assert h.counter("snapshot_corrupt") == 1 and h.counter("snapshot_restored") == 0
        moved = list(path.parent.glob("library.msgpack.corrupt-*"))
        assert len(moved) == 1 and moved[0].read_bytes() == b"\x93not a snapshot"
        assert not path.exists()
        assert str(moved[0]) in (h.bus.status.last_error or "")
        h.send(scene_frame(0), 0.0, 0)
        lib = h.library("first library")
        assert [o.id for o in lib.objects] == [0, 1]  # started empty
    assert load_map(path, settings).status == "loaded"  # written on stop


def test_failing_snapshot_is_counted_and_not_fatal(tmp_path: Path) -> None:
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("a file where the snapshot directory should be")
    settings = MapperSettings(snapshot_path=blocker / "library.msgpack", snapshot_every=2)
    with Harness(settings) as h:
        for n in range(3):
            h.send(scene_frame(n), 0.2 * n, n)
            lib = h.library()
            assert lib.frame_seq == n
        # the write runs in the background: wait for its report
        wait_for(lambda: h.state == "degraded", 10.0, "the failed snapshot's report")
        assert h.counter("snapshot_failed") == 1 and h.counter("snapshots_written") == 0
        assert "snapshot (periodic)" in (h.bus.status.last_error or "")
        assert h.counter("frames_integrated") == 3
    assert h.counter("snapshot_failed") == 2  # the one on stop too


def test_live_settings_all_or_nothing(settings: MapperSettings) -> None:
    with Harness(settings) as h:
        h.update({"prior.alpha": 8.0, "centroid_gate": 0.5})
        h.update({"tau": 0.05, "voxel_size": 0.1})  # voxel_size is not live: none applied
        h.update({"tau": -1.0})
        h.update({"tau": 0.05}, service="cbf")
        h.send(scene_frame(0), 0.0, 0)
        lib = h.library()
        assert h.counter("settings_applied") == 1 and h.counter("settings_rejected") == 3
        # objects spawned after the update start from the new prior: E[v] = 8 / (8 + 1)
        assert [o.consistency for o in lib.objects] == pytest.approx([8 / 9, 8 / 9], abs=1e-12)
        assert [o.state.alpha for o in lib.objects] == [8.0, 8.0]
        assert "service: update is for 'cbf'" in (h.bus.status.last_error or "")


def test_rejected_setting_names_the_key(settings: MapperSettings) -> None:
    with Harness(settings) as h:
        h.update({"voxel_size": 0.1})
        wait_for(lambda: h.counter("settings_rejected") == 1, 10.0, "the rejection")
        assert "voxel_size: cannot change at runtime" in (h.bus.status.last_error or "")
        h.update({"no_such_key": 1})
        wait_for(lambda: h.counter("settings_rejected") == 2, 10.0, "the second rejection")
        assert "no_such_key: unknown setting" in (h.bus.status.last_error or "")
        h.send(scene_frame(0), 0.0, 0)
        lib = h.library()
        assert [o.tsdf.voxel_size for o in lib.objects] == [0.05, 0.05]


def test_realtime_backlog_drops_the_oldest_and_counts(tmp_path: Path) -> None:
    settings = MapperSettings(snapshot_path=tmp_path / "lib.msgpack", observation_queue=2)
    hub = FakeHub()
    perception = FakeBus("perception", hub)
    pub = perception.publisher(OBSERVATIONS)
    cbf = FakeBus("cbf", hub)
    libraries = cbf.library_queue(maxlen=100)
    bus = FakeBus("mapper", hub)
    node = MapperNode(bus, settings)
    for n in range(5):  # the loop is busy elsewhere: the queue overflows
        pub.put(observation_message(scene_frame(n), 0.2 * n, n))
    node.step()
    assert [lib.frame_seq for lib in libraries.drain()] == [3, 4]
    assert bus.status.get("observations_dropped") == 3
    assert bus.status.get("frames_integrated") == 2
    for bus_ in (bus, cbf, perception):
        bus_.close()


def test_wire_tsdfs_are_reused_only_while_the_volume_is_unchanged() -> None:
    lib = ObjectMap(MapperSettings())
    near, far = drawer(1, y=-0.45), drawer(2, y=0.45, stationarity=1)
    for n in range(3):
        lib.integrate(render([near, far], orbit_pose(n), seed=n), 0.2 * n)
    cache = MapExporter("s")
    first = cache.message(lib, 0.4, 2, key=True)
    second = cache.message(lib, 0.4, 2, key=True)
    assert [a.tsdf is b.tsdf for a, b in zip(first.objects, second.objects, strict=True)] == [
        True,
        True,
    ]
    lib.integrate(render([near], orbit_pose(3), seed=3), 0.6)  # only one drawer seen
    third = cache.message(lib, 0.6, 3, key=True)
    uncached = MapExporter("s").message(lib, 0.6, 3)
    assert sum(a.tsdf is b.tsdf for a, b in zip(second.objects, third.objects, strict=True)) == 1
    # the same TSDFs as a fresh exporter's (whose versions are numbered from scratch)
    assert [encode_tsdf(o) for o in third.objects] == [encode_tsdf(o) for o in uncached.objects]
    del lib.objects[min(lib.objects)]
    fourth = cache.message(lib, 0.8, 4)
    assert len(fourth.objects) == 1 and len(cache._tsdfs) == 1


def encode_tsdf(o: LibraryObject | MappedObject) -> tuple[object, ...]:
    """An object's TSDF as comparable bytes."""
    t = o.tsdf
    assert t is not None
    return (t.origin, t.voxel_size, t.distance.tobytes(), t.weight.tobytes())


def test_unchanged_objects_are_sent_without_their_tsdf() -> None:
    """A delta carries only the TSDFs integration changed, under a new version; a key
    library (every key_every libraries, first, on request) carries every TSDF."""
    lib = ObjectMap(MapperSettings())
    near, far = drawer(1, y=-0.45), drawer(2, y=0.45, stationarity=1)
    for n in range(3):
        lib.integrate(render([near, far], orbit_pose(n), seed=n), 0.2 * n)
    exporter = MapExporter("s")
    first = exporter.message(lib, 0.4, 2)  # the first library is a key library
    assert first.key and all(o.tsdf is not None for o in first.objects)
    versions = {o.id: o.tsdf_version for o in first.objects}
    assert len(set(versions.values())) == 2  # one counter for the map: never shared
    same = exporter.message(lib, 0.4, 3)  # nothing integrated: no TSDF at all
    assert not same.key and [o.tsdf for o in same.objects] == [None, None]
    assert {o.id: o.tsdf_version for o in same.objects} == versions
    lib.integrate(render([near], orbit_pose(3), seed=3), 0.6)  # only one drawer seen
    delta = exporter.message(lib, 0.6, 4)
    sent = {o.id: o.tsdf_version for o in delta.objects if o.tsdf is not None}
    assert len(sent) == 1
    (oid, v) = next(iter(sent.items()))
    assert v == max(versions.values()) + 1 and lib.objects[oid].tsdf.weight.sum() > 0
    (other,) = [o for o in delta.objects if o.id != oid]
    assert other.tsdf is None and other.tsdf_version == versions[other.id]
    # the payload: the unchanged object costs no voxel
    assert len(encode(delta)) < 0.7 * len(encode(first))
    # a receiver rebuilds the map as a full library: TSDFs equal a full export's
    a = LibraryAssembler()
    full = [a.feed(m.model_copy(update={"seq": i})) for i, m in enumerate((first, same, delta))]
    want = exporter.message(lib, 0.6, 4, key=True)
    assert [encode_tsdf(o) for o in want.objects] == [encode_tsdf(o) for o in full[-1].objects]
    assert want.key and all(o.tsdf is not None for o in want.objects)
    # a map that replaced the exported one (a restored snapshot) goes out as a key library
    restored = exporter.message(lib.frozen_copy(), 0.8, 5)
    assert restored.key and all(o.tsdf is not None for o in restored.objects)
    assert exporter.message(lib.frozen_copy(), 0.8, 6).key


def test_the_node_sends_key_libraries_every_key_every_and_on_request() -> None:
    hub = FakeHub()
    mapper_bus = FakeBus("mapper", hub)
    client = FakeBus("client", hub)
    got = client.queue(OBJECTS, maxlen=64)
    node = MapperNode(mapper_bus, MapperSettings(key_every=3))
    keys = []
    for n in range(7):
        node.publish(0.2 * n, n)
        keys.append(got.take().key)  # type: ignore[union-attr]
    assert keys == [True, False, False, True, False, False, True]
    client.publisher(LIBRARY_REQUEST).put(LibraryRequest(reason="late"))
    node.publish(1.4, 7)
    assert got.take().key  # type: ignore[union-attr]
    assert mapper_bus.status.get("library_requests") == 1
    assert mapper_bus.status.get("key_libraries_published") == 4
    assert mapper_bus.status.get("library_bytes_last") > 0
    mapper_bus.close()
    client.close()


def test_snapshot_is_written_in_the_background_from_a_copy(
    settings: MapperSettings, monkeypatch: pytest.MonkeyPatch
) -> None:
    """While the disk is slow (a write blocked) the loop goes on publishing; the file then
    holds the library of the due frame (3), not what was integrated after it."""
    releases = [threading.Event(), threading.Event()]
    started: list[int] = []
    real_save = save_atomic

    def slow_save(objects: ObjectMap, path: Path | str, header: Any = None) -> Path:
        started.append(objects.frame_count)
        assert releases[len(started) - 1].wait(20.0)
        return real_save(objects, path, header)

    monkeypatch.setattr(snapshots, "save_atomic", slow_save)
    ref = ObjectMap(settings)
    with Harness(settings) as h:
        for n in range(6):
            frame = scene_frame(n)
            h.send(frame, 0.2 * n, n)
            assert h.library().frame_seq == n  # published although the write is stuck
            ref.integrate(frame, 0.2 * n)
            if n == 2:
                at3 = snapshot_bytes(ref)
                wait_for(lambda: started == [3], 10.0, "the snapshot write to start")
        assert h.counter("snapshots_written") == 0 and not settings.snapshot_path.exists()
        releases[0].set()
        wait_for(lambda: h.counter("snapshots_written") == 1, 10.0, "the first snapshot")
        assert snapshot_bytes(load_map(settings.snapshot_path, settings).objects) == at3
        wait_for(lambda: started == [3, 6], 10.0, "the second write to start")
        releases[1].set()
    at6 = load_map(settings.snapshot_path, settings).objects  # stop waits for writes
    assert at6.frame_count == 6 and snapshot_bytes(at6) == snapshot_bytes(ref)
    assert h.counter("snapshots_written") == 2


def test_snapshot_writer_keeps_only_the_newest_waiting_and_reports_each_write(
    tmp_path: Path,
) -> None:
    done: list[tuple[str, int, Exception | None]] = []
    gate = threading.Event()

    def on_done(
        why: str, path: Path, saved: ObjectMap, header: Any, error: Exception | None
    ) -> None:
        gate.wait(10.0)
        done.append((why, saved.frame_count, error))

    writer = SnapshotWriter(on_done)
    lib = ObjectMap(MapperSettings())
    path = tmp_path / "lib.msgpack"
    for n in range(1, 5):  # the first is being written (held in on_done); 2 and 3 replaced
        lib.frame_count = n
        writer.submit(f"f{n}", path, lib.frozen_copy(), default_header(lib))
        if n == 1:
            wait_for(lambda: path.exists(), 10.0, "the first write")
    assert not writer.flush(timeout=0.05)
    gate.set()
    assert writer.flush(timeout=10.0)
    assert done == [("f1", 1, None), ("f4", 4, None)]
    assert load_snapshot(path.read_bytes())[0].frame_count == 4
    (tmp_path / "blocker").write_text("not a directory")
    writer.submit(
        "bad", tmp_path / "blocker" / "lib.msgpack", lib.frozen_copy(), default_header(lib)
    )
    writer.close()
    assert done[-1][0] == "bad" and isinstance(done[-1][2], OSError)
    # a closed writer starts anew
    writer.submit("again", path, lib.frozen_copy(), default_header(lib))
    writer.close()
    assert done[-1] == ("again", 4, None)
