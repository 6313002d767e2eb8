"""The object library on synthetic frames: consistency, pruning and re-spawn, classes,
forced outliers, snapshots."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from schemas.messages import LibraryObject
from services.mapper.config import MapperSettings
from services.mapper.errors import MapperError, ObservationError, SnapshotError
from services.mapper.euclidean import euclidean_estimate
from services.mapper.export import MapExporter
from services.mapper.integration import MatchReport, ObjectMap, principal_heading
from services.mapper.observation import FrameObservation
from services.mapper.persistence import load_map, load_snapshot, save_atomic, snapshot_bytes
from tests.mapper.mapper_scene import Box, camera, drawer, look_at, orbit_pose, render


def _run(lib: ObjectMap, boxes: list[Box], frames: range) -> None:
    for i in frames:
        lib.integrate(render(boxes, orbit_pose(i), seed=i), stamp=0.1 * i)


def _only(lib: ObjectMap) -> float:
    assert len(lib) == 1
    return next(iter(lib.objects.values())).consistency


def test_static_rises_toward_one_dynamic_more_slowly() -> None:
    history: dict[int, list[float]] = {0: [], 1: []}
    for s in (0, 1):
        lib = ObjectMap()
        for i in range(12):
            lib.integrate(render([drawer(stationarity=s)], orbit_pose(i), seed=i), 0.1 * i)
            history[s].append(_only(lib))
    static, dynamic = np.array(history[1]), np.array(history[0])
    assert np.all(np.diff(static) > 0) and np.all(np.diff(dynamic) > 0)
    assert static[-1] > 0.97
    assert np.all(dynamic[1:] < static[1:] - 0.03)
    assert 0.85 < dynamic[-1] < static[-1]


def test_moved_dynamic_object_is_pruned_and_respawned_at_new_pose() -> None:
    cfg = MapperSettings()
    lib = ObjectMap(cfg)
    box = drawer(stationarity=0)
    _run(lib, [box], range(10))
    old = next(iter(lib.objects.values()))
    assert old.consistency > 0.9
    assert np.linalg.norm(old.position - np.array(box.center)) <= cfg.voxel_size
    moved = box.moved(dy=0.5)
    consistencies, removed_at, respawn = [], None, None
    for i in range(10, 20):
        rep = lib.integrate(render([moved], orbit_pose(i), seed=i), 0.1 * i)
        if removed_at is None:
            assert rep.matched[0].object_id == old.id and rep.matched[0].inlier is False
            consistencies.append(rep.matched[0].consistency)
        if old.id in rep.removed:
            removed_at = i
        if rep.spawned:
            respawn = (i, rep.spawned[0][0])
            break
    assert removed_at is not None and removed_at - 10 <= 3, consistencies
    assert consistencies[-1] < cfg.theta_stat
    assert respawn is not None and respawn[0] == removed_at + 1
    new = lib.objects[respawn[1]]
    assert new.id != old.id and new.consistency == pytest.approx(2 / 3)
    assert np.linalg.norm(new.position - np.array(moved.center)) <= cfg.voxel_size
    _run(lib, [moved], range(respawn[0] + 1, respawn[0] + 4))
    assert _only(lib) > 0.8


def test_moved_static_object_drops_more_slowly_then_is_pruned() -> None:
    curves: dict[int, list[float]] = {}
    for s in (0, 1):
        lib = ObjectMap()
        box = drawer(stationarity=s)
        _run(lib, [box], range(10))
        curve = []
        for i in range(10, 60):
            rep = lib.integrate(render([box.moved(dy=0.5)], orbit_pose(i), seed=i), 0.1 * i)
            if rep.removed:
                break
            curve.append(rep.matched[0].consistency)
        curves[s] = curve
    static, dynamic = curves[1], curves[0]
    assert len(dynamic) <= 3 < len(static) < 50  # both are pruned, the static one later
    assert all(a > b for a, b in zip(static, dynamic, strict=False))
    assert np.all(np.diff(static) < 0)


def test_side_by_side_drawers_of_different_classes_are_never_merged() -> None:
    static = drawer(1, x=2.0, y=-0.27, stationarity=1)
    wheeled = drawer(2, x=2.0, y=0.27, stationarity=0)
    lib = ObjectMap()
    for i in range(12):
        frame = render([static, wheeled], orbit_pose(i), seed=i)
        rep = lib.integrate(frame, 0.1 * i)
        classes = {seg.instance_id: seg.class_name for seg in frame.segments}
        for m in rep.matched:
            assert lib.objects[m.object_id].class_name == classes[m.instance_id]
        assert not rep.removed and not rep.forced
    assert sorted(o.class_name for o in lib.objects.values()) == [
        "drawer_static",
        "drawer_wheeled",
    ]
    for obj in lib.objects.values():
        truth = static if obj.class_name == "drawer_static" else wheeled
        assert np.linalg.norm(obj.position - np.array(truth.center)) <= 0.06
        assert obj.consistency > 0.9
    # the same geometry with the labels swapped is a different object, never a match
    swapped = [
        Box(1, "drawer_wheeled", 0, static.center, static.size),
        Box(2, "drawer_static", 1, wheeled.center, wheeled.size),
    ]
    frame = render(swapped, orbit_pose(12), seed=12)
    rep = lib.integrate(frame, 1.2)
    classes = {seg.instance_id: seg.class_name for seg in frame.segments}
    assert len(rep.matched) == 2
    for m in rep.matched:  # each went to the same-class drawer beside it, as an outlier
        assert lib.objects[m.object_id].class_name == classes[m.instance_id]
        assert m.inlier is False


def test_vanished_object_gets_forced_outliers_and_is_removed() -> None:
    lib = ObjectMap()
    _run(lib, [drawer(stationarity=1)], range(6))
    before = _only(lib)
    evs = []
    for i in range(6, 20):
        rep = lib.integrate(render([], orbit_pose(i), seed=i), 0.1 * i)
        if rep.removed:
            break
        assert rep.forced == (0,)
        evs.append(_only(lib))
    assert before > 0.95 and len(evs) <= 8 and np.all(np.diff(evs) < 0)
    assert len(lib) == 0


def test_occluded_or_distant_object_gets_no_forced_update() -> None:
    lib = ObjectMap()
    _run(lib, [drawer(stationarity=1)], range(5))
    ev = _only(lib)
    wall = Box(9, "wall", 1, (1.2, 0.0, 0.8), (0.1, 3.0, 1.6))  # between camera and drawer
    for i in range(5, 8):
        rep = lib.integrate(render([wall], orbit_pose(i), seed=i), 0.1 * i)
        assert rep.forced == ()
    far = look_at((-2.5, 0.0, 1.5), (2.0, 0.0, 0.4))  # 4.5 m away, beyond the 3 m range
    rep = lib.integrate(render([], far, seed=9), 0.9)
    assert rep.forced == ()
    assert lib.objects[0].consistency == ev


def test_segments_with_too_few_points_are_ignored() -> None:
    lib = ObjectMap(MapperSettings(min_segment_points=10_000))
    rep = lib.integrate(render([drawer()], orbit_pose(0)), 0.0)
    assert len(lib) == 0 and rep.ignored_segments[0][0] == 1
    assert "min_segment_points" in rep.ignored_segments[0][1]


def test_snapshot_round_trip_continues_identically() -> None:
    lib = ObjectMap(MapperSettings(snapshot_every=3))
    boxes = [drawer(1, y=-0.4, stationarity=1), drawer(2, y=0.4, stationarity=0)]
    _run(lib, boxes, range(4))
    _run(lib, [boxes[0], boxes[1].moved(dy=0.6)], range(4, 5))  # live and reference differ
    data = snapshot_bytes(lib)
    back = load_snapshot(data, lib.settings)[0]
    assert back.next_id == lib.next_id and back.frame_count == lib.frame_count
    assert sorted(back.objects) == sorted(lib.objects)
    for oid, obj in lib.objects.items():
        other = back.objects[oid]
        assert other.state == obj.state and other.class_name == obj.class_name
        np.testing.assert_array_equal(other.tsdf.distance, obj.tsdf.distance)
        np.testing.assert_array_equal(other.tsdf.weight, obj.tsdf.weight)
        np.testing.assert_array_equal(other.position, obj.position)
        np.testing.assert_array_equal(other.tsdf.ref_distance, obj.tsdf.ref_distance)
        np.testing.assert_array_equal(other.tsdf.ref_weight, obj.tsdf.ref_weight)
    assert any(
        not np.array_equal(o.tsdf.ref_distance, o.tsdf.distance) for o in back.objects.values()
    )
    frame = render([boxes[0], boxes[1].moved(dy=0.6)], orbit_pose(5), seed=5)
    rep_a, rep_b = lib.integrate(frame, 0.5), back.integrate(frame, 0.5)
    assert rep_a == rep_b and rep_a.snapshot_due  # frame 6, snapshot_every 3
    exp_a, exp_b = MapExporter().objects(lib), MapExporter().objects(back)
    assert [e.consistency for e in exp_a] == [e.consistency for e in exp_b]


def test_save_atomic_and_load(tmp_path) -> None:  # type: ignore[no-untyped-def]
    lib = ObjectMap()
    _run(lib, [drawer()], range(3))
    path = tmp_path / "sub" / "library.msgpack"
    assert save_atomic(lib, path) == path
    assert sorted(p.name for p in path.parent.iterdir()) == ["library.msgpack"]
    result = load_map(path, lib.settings)
    assert result.status == "loaded" and sorted(result.objects.objects) == sorted(lib.objects)
    missing = load_map(tmp_path / "nope.msgpack")
    assert missing.status == "missing" and len(missing.objects) == 0


@pytest.mark.parametrize("damage", ["flip", "truncate", "garbage", "version"])
def test_corrupt_snapshot_is_reported_and_set_aside(tmp_path, damage: str) -> None:  # type: ignore[no-untyped-def]
    lib = ObjectMap()
    _run(lib, [drawer()], range(2))
    data = bytearray(snapshot_bytes(lib))
    if damage == "flip":
        data[len(data) // 2] ^= 0xFF
    elif damage == "truncate":
        data = data[: len(data) // 3]
    elif damage == "garbage":
        data = bytearray(b"\x00not a snapshot\xff" * 10)
    else:
        data = bytearray(data.replace(b"\xa7version\x02", b"\xa7version\x07"))
    with pytest.raises(SnapshotError):
        load_snapshot(bytes(data))
    path = tmp_path / "library.msgpack"
    path.write_bytes(bytes(data))
    result = load_map(path)
    assert result.status == "corrupt" and len(result.objects) == 0
    assert result.moved_to is not None and result.moved_to.exists() and not path.exists()
    assert result.moved_to.name.startswith("library.msgpack.corrupt-")
    assert result.moved_to.read_bytes() == bytes(data)
    if damage == "version":
        assert "version 7" in result.reason


def test_malformed_observations_are_rejected_with_the_field_named() -> None:
    good = render([drawer()], orbit_pose(0))
    with pytest.raises(ObservationError, match="depth"):
        FrameObservation(good.camera, good.T_world_camera, good.depth[:-1], good.instance)
    bad_depth = good.depth.copy()
    bad_depth[0, 0] = np.nan
    with pytest.raises(ObservationError, match="depth"):
        FrameObservation(good.camera, good.T_world_camera, bad_depth, good.instance)
    with pytest.raises(ObservationError, match="T_world_camera"):
        FrameObservation(good.camera, np.eye(3), good.depth, good.instance)
    with pytest.raises(ObservationError, match="instance"):
        FrameObservation(good.camera, good.T_world_camera, good.depth, good.depth)  # type: ignore[arg-type]
    seg = good.segments[0]
    with pytest.raises(ObservationError, match="points"):
        type(seg)(1, "chair", 0, np.zeros((4, 2), np.float32), np.zeros(3))
    with pytest.raises(ObservationError, match="stationarity"):
        type(seg)(1, "chair", 2, seg.points, seg.centroid)
    with pytest.raises(ObservationError, match="duplicate"):
        FrameObservation(good.camera, good.T_world_camera, good.depth, good.instance, (seg, seg))


def test_wall_seen_a_stretch_at_a_time_stays_one_consistent_object() -> None:
    wall = Box(3, "wall", 1, (3.0, 1.5, 0.5), (8.0, 0.1, 1.0))
    lib = ObjectMap()
    shapes = []
    for i in range(15):
        T = look_at((0.3 * i, 0.0, 0.4), (0.3 * i + 2.0, 1.0, 0.4))
        rep = lib.integrate(render([wall], T, seed=i), 0.1 * i)
        assert i == 0 or (rep.spawned == () and rep.matched[0].inlier)
        shapes.append(lib.objects[0].tsdf.shape[0])
    assert len(lib) == 1 and lib.objects[0].consistency > 0.98
    assert shapes[-1] > shapes[0] + 20  # the grid grew along the wall by > 1 m


def test_settings_validate_truncation_and_forbid_unknown_fields() -> None:
    assert MapperSettings().truncation == 0.25
    with pytest.raises(ValidationError, match="theta_zero"):
        MapperSettings(truncation=0.15)
    with pytest.raises(ValidationError, match="whole number of voxels"):
        MapperSettings(truncation=0.27)
    with pytest.raises(ValidationError, match="extra"):
        MapperSettings(tua=0.1)  # type: ignore[call-arg]
    with pytest.raises(ValidationError, match="tau"):
        MapperSettings(tau=-1.0)


def test_non_finite_stamp_is_rejected() -> None:
    with pytest.raises(MapperError, match="stamp"):
        ObjectMap().integrate(render([drawer()], orbit_pose(0)), float("nan"))


def test_heading_is_the_principal_horizontal_axis() -> None:
    t = np.linspace(-1.0, 1.0, 41)
    line = np.stack([np.cos(0.5) * t, np.sin(0.5) * t], axis=1)
    assert principal_heading(line) == pytest.approx(0.5, abs=1e-9)
    assert principal_heading(-line[::-1] @ np.array([[-1.0, 0.0], [0.0, -1.0]])) == (
        pytest.approx(0.5, abs=1e-9)
    )
    square = np.array([[x, y] for x in np.linspace(0, 1, 11) for y in np.linspace(0, 1, 11)])
    assert principal_heading(square) == 0.0
    # a wall along y maps to +-pi/2 folded into (-pi/2, pi/2]
    wall = np.stack([np.zeros(21), np.linspace(0, 4, 21)], axis=1)
    assert principal_heading(wall) == pytest.approx(np.pi / 2, abs=1e-9)


def test_gradual_push_is_not_absorbed() -> None:
    """scene_change in miniature: the robot drives along x past a likely-static drawer
    that is pushed 0.5 m toward its path in five 0.1 m steps. Each step alone looks
    small; measured against the reference reconstruction the displacement adds up, so
    every frame after the push is an outlier and the consistency keeps falling. (The
    walls are beyond the 3 m depth range here: background only.)"""
    cam = camera(160, 120, 69.0)
    walls = [
        Box(2, "wall", 1, (4.5, 2.55, 0.5), (12.2, 0.1, 1.0)),
        Box(3, "wall", 1, (4.5, -2.55, 0.5), (12.2, 0.1, 1.0)),
    ]
    lib = ObjectMap()
    after: list[MatchReport] = []
    for i in range(50):
        t = 0.2 * i
        x = min(0.45 * t, 4.0)
        dy = 0.0 if t < 6 else -0.5 * min(1.0, (t - 6) / 1.0)
        drawer_box = Box(1, "drawer_static", 1, (4.5, 1.25 + dy, 0.375), (0.5, 0.5, 0.75))
        frame = render([drawer_box, *walls], look_at((x, 0, 0.4), (x + 1, 0, 0.4)), cam, seed=i)
        rep = lib.integrate(frame, t)
        if t > 7.1:
            after += [m for m in rep.matched if lib.objects[m.object_id].class_name != "wall"]
    assert len(after) >= 10
    assert all(m.inlier is False and m.delta is not None and m.delta > 0.2 for m in after)
    evs = [m.consistency for m in after]
    assert np.all(np.diff(evs) < 0) and evs[-1] < 0.6


def test_export_is_recomputed_exactly_when_the_tsdf_changes() -> None:
    """Unchanged objects export the same (read-only) arrays; a fused one is recomputed;
    every export equals euclidean_estimate of the current TSDF."""
    lib = ObjectMap()
    near, far = drawer(1, y=-0.4), drawer(2, x=2.0, y=0.4)
    _run(lib, [near, far], range(3))

    def check(exports: list[LibraryObject]) -> None:
        for e in exports:
            assert e.tsdf is not None  # a key export carries every TSDF
            t = lib.objects[e.id].tsdf
            want = euclidean_estimate(t.distance, t.weight, t.voxel_size)
            assert e.tsdf.distance.tobytes() == want.tobytes()
            np.testing.assert_array_equal(e.tsdf.weight, t.weight)
            np.testing.assert_array_equal(e.tsdf.origin, t.origin)
            assert not e.tsdf.distance.flags.writeable and not e.tsdf.weight.flags.writeable

    exporter = MapExporter()
    before = exporter.objects(lib)
    check(before)
    again = exporter.objects(lib)
    assert all(a.tsdf is b.tsdf for a, b in zip(before, again, strict=True))
    # only the first drawer is in this frame: its export changes, the other one's does not
    lib.integrate(render([near], orbit_pose(3), seed=3), 0.3)
    after = exporter.objects(lib)
    check(after)
    changed = {a.id for a, b in zip(before, after, strict=True) if a.tsdf is not b.tsdf}
    assert len(changed) == 1
    (oid,) = changed
    assert lib.objects[oid].tsdf.weight.sum() > 0
