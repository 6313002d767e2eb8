"""The recorder's cores and its bus shell on a FakeBus: file layout, raw bytes, viewer
channels against foxglove-sdk's own MCAP writer, key filters, the schema check, pacing."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import foxglove
import msgpack
import numpy as np
import pytest
from foxglove.messages import RawImage
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message as ProtoMessage
from mcap.reader import make_reader

from schemas.codec import decode, encode
from schemas.keys import LIBRARY_REQUEST, OBJECTS, TOPICS, Topic
from schemas.library import key_library
from schemas.messages import CbfGrid, Frame, Goal, ObjectLibrary, ObjectLibraryDelta
from services.bus import FakeBus, FakeHub
from services.recorder.config import ReplaySettings
from services.recorder.mcapio import json_schema
from services.recorder.node import Recorder
from services.recorder.pacing import RatePacer, lockstep_steps
from services.recorder.reader import info, read_raw
from services.recorder.replayer import Replayer
from services.recorder.schema_check import check_schemas, schema_differences
from services.recorder.topics import KeyFilter, check_pattern, key_matches
from services.recorder.viewer_basics import consistency_rgb, quaternion_xyzw
from services.recorder.viewer_map import object_box
from tests.schemas.samples import SAMPLES


def test_a_recorder_joining_mid_stream_asks_for_a_key_library(tmp_path: Path) -> None:
    """Its first library is a delta it cannot draw: it records it as sent, draws nothing
    for it and asks the mapper for a key library (once: requests are rate-limited)."""
    hub = FakeHub()
    mapper, rec_bus = FakeBus("mapper", hub), FakeBus("recorder", hub)
    requests = mapper.queue(LIBRARY_REQUEST)
    rec = Recorder(rec_bus, tmp_path / "mid.mcap").start()
    pub = mapper.publisher(OBJECTS)
    for i in (1, 2):
        pub.put(library_stream(i))
    pub.put(library_stream(0))  # the key library the mapper sends on the request
    counts = rec.stop()
    assert counts["viewer_library_gaps"] == 2 and counts["viewer"] == 1
    (req,) = requests.drain()
    assert req.source == "recorder" and "before any key library" in req.reason
    assert info(tmp_path / "mid.mcap").channels["semnav/mapper/objects"].messages == 3


def library_stream(i: int) -> ObjectLibraryDelta:
    """The mapper's i-th library: a key library, then deltas with the TSDF unchanged."""
    key = key_library(SAMPLES[ObjectLibrary](), "unit-mapper")  # type: ignore[arg-type]
    if i == 0:
        return key
    same = [o.model_copy(update={"tsdf": None}) for o in key.objects]
    return key.model_copy(update={"key": False, "objects": same})


def publish_all(bus: FakeBus, n: int = 3) -> dict[str, list[bytes]]:
    """Publish every contract topic's sample n times; returns the payloads sent per key."""
    pubs = {suffix: bus.publisher(Topic(suffix, model)) for suffix, model in TOPICS.items()}
    sent: dict[str, list[bytes]] = {}
    for i in range(n):
        for suffix, model in TOPICS.items():
            msg = library_stream(i) if model is ObjectLibraryDelta else SAMPLES[model]()
            msg = msg.model_copy(update={"stamp": 0.2 * i, "frame_seq": i})
            pubs[suffix].put(msg)
            sent.setdefault(suffix, []).append(bus.hub.sent[-1][1])
    return sent


@pytest.fixture
def recorded(tmp_path: Path) -> tuple[Path, dict[str, list[bytes]]]:
    hub = FakeHub()
    pub = FakeBus("publisher", hub)
    rec_bus = FakeBus("recorder", hub)
    path = tmp_path / "out.mcap"
    rec = Recorder(rec_bus, path, metadata={"semnav.run": {"scenario": "unit"}}, clock="lockstep")
    rec.start()
    sent = publish_all(pub)
    hub.put("semnav/diag/delay/cbf", encode(SAMPLES[Goal]()))  # excluded by default
    counts = rec.stop()
    assert counts["dropped"] == 0 and counts["excluded"] == 1
    assert counts["viewer_library_gaps"] == 0 and counts["viewer_errors"] == 0
    return path, sent


def test_raw_channels_hold_the_wire_bytes_with_schema_and_times(
    recorded: tuple[Path, dict[str, list[bytes]]],
) -> None:
    path, sent = recorded
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes  # chunked and indexed
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        got: dict[str, list[bytes]] = {}
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding != "msgpack":
                continue
            suffix = channel.metadata["key"]
            assert channel.topic == f"semnav/{suffix}"
            assert schema is not None and schema.encoding == "jsonschema"
            model = TOPICS[suffix]
            assert schema.name == model.SCHEMA
            assert json.loads(schema.data) == model.model_json_schema(by_alias=True)
            wire = msgpack.unpackb(message.data, raw=False)  # plain msgpack decodes it
            assert wire["schema"] == model.SCHEMA
            assert message.publish_time == round(wire["wall_time"] * 1e9)
            assert message.log_time >= message.publish_time - 1_000_000  # received after
            assert message.sequence == wire["seq"]
            got.setdefault(suffix, []).append(bytes(message.data))
    assert got == sent  # every key, every payload, byte for byte, in order
    assert not any(k.startswith("diag/") for k in got)


def test_info_counts_channels_and_keeps_metadata(
    recorded: tuple[Path, dict[str, list[bytes]]],
) -> None:
    path, sent = recorded
    fi = info(path)
    assert fi.complete and fi.truncated_at is None
    for suffix, payloads in sent.items():
        assert fi.channels[f"semnav/{suffix}"].messages == len(payloads)
    assert fi.metadata["semnav.run"] == {"scenario": "unit"}
    t = fi.metadata["semnav.time"]
    assert t["clock"] == "lockstep"
    assert json.loads(t["frame_stamps"]) == [[0, 0.0], [1, 0.2], [2, 0.4]]  # seq, stamp
    assert fi.metadata["semnav.recorder"]["recorded"] == str(sum(map(len, sent.values())))
    assert fi.channels["semnav/viewer/camera/rgb"].schema_name == "foxglove.RawImage"


def _decode(schema_name: str, data: bytes, payload: bytes) -> Any:
    """``payload`` as a message of the class ``schema_name`` that the FileDescriptorSet
    ``data`` describes. Any: that class and its fields are made at run time from the
    descriptor, the type checker knows only their base ``google.protobuf`` Message."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    cls: type[ProtoMessage] = message_factory.GetMessageClass(
        pool.FindMessageTypeByName(schema_name)
    )
    return cls.FromString(payload)


def test_viewer_channels_decode_with_their_schemas(
    recorded: tuple[Path, dict[str, list[bytes]]],
) -> None:
    path, sent = recorded
    frames = [decode(p, Frame) for p in sent["sim/frame"]]
    grids = [decode(p, CbfGrid) for p in sent["cbf/grid"]]
    seen: dict[str, int] = {}
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding != "protobuf":
                continue
            assert schema is not None and schema.encoding == "protobuf"
            msg = _decode(schema.name, schema.data, message.data)
            topic = channel.topic.removeprefix("semnav/viewer/")
            i = seen.get(topic, 0)
            seen[topic] = i + 1
            frame = frames[min(i, len(frames) - 1)]
            if topic == "camera/rgb":
                assert (msg.width, msg.height, msg.encoding) == (
                    frame.camera.width,
                    frame.camera.height,
                    "rgb8",
                )
                assert len(msg.data) == frame.rgb.nbytes
            if topic == "camera/depth":
                depth = np.frombuffer(msg.data, "<f4").reshape(frame.depth.shape)
                assert np.array_equal(depth, frame.depth)
            if topic == "cbf/grid":
                g = grids[i]
                cells = np.frombuffer(msg.data, dtype=[("h", "<f4"), ("object", "<i4")])
                assert msg.column_count == g.h.shape[1]
                assert np.array_equal(cells["h"].reshape(g.h.shape), g.h)
                assert msg.pose.position.x == pytest.approx(g.origin[0] - g.resolution / 2)
            if topic == "objects":
                (ent,) = msg.entities
                assert "E[v]=0.67" in ent.texts[0].text
                c = ent.cubes[0].color
                assert (c.r, c.g, c.b) == pytest.approx(consistency_rgb(0.67))
                assert (c.r, c.g) == pytest.approx((1.0, 0.9))  # E[v] 0.67: orange-yellow
            if topic == "camera/calibration":
                k = list(msg.K)
                assert (k[0], k[2], k[4], k[5]) == (
                    frame.camera.fx,
                    frame.camera.cx,
                    frame.camera.fy,
                    frame.camera.cy,
                )
    for topic in (
        "camera/rgb",
        "camera/depth",
        "camera/calibration",
        "tf",
        "poses/true",
        "poses/estimated",
        "truth/objects",
        "objects",
        "cbf/grid",
        "plan",
    ):
        assert seen.get(topic, 0) >= 3, topic


def test_viewer_schemas_are_those_of_foxgloves_own_mcap_writer(tmp_path: Path) -> None:
    """What foxglove-sdk's MCAPWriter writes for a RawImage (encoding, schema name and
    descriptor, message bytes) is what the recorder writes."""
    img = RawImage(
        width=2, height=1, encoding="rgb8", step=6, data=bytes(range(6)), frame_id="camera"
    )
    ref = tmp_path / "ref.mcap"
    ctx = foxglove.Context()
    with foxglove.open_mcap(ref, context=ctx):
        foxglove.Channel(
            "img", schema=RawImage.get_schema(), message_encoding="protobuf", context=ctx
        ).log(img.encode())
    with ref.open("rb") as f:
        ((schema, channel, message),) = list(make_reader(f).iter_messages())
    assert channel.message_encoding == "protobuf"
    ours = RawImage.get_schema()
    assert schema is not None
    assert (schema.name, schema.encoding, schema.data) == (
        ours.name,
        ours.encoding,
        bytes(ours.data),
    )
    assert message.data == img.encode()


def test_key_patterns() -> None:
    assert key_matches("sim/*", "sim/frame") and not key_matches("sim/*", "sim/a/b")
    assert key_matches("**", "status/cbf") and key_matches("status/**", "status/cbf")
    assert key_matches("a/**/c", "a/c") and key_matches("a/**/c", "a/b/x/c")
    assert not key_matches("goal", "goals")
    f = KeyFilter()
    assert f("sim/frame") and f("settings/cbf") and not f("diag/delay/cbf")
    with pytest.raises(ValueError, match="keys: 'sim/fr\\*'"):
        check_pattern("sim/fr*")
    with pytest.raises(ValueError, match="empty chunk"):
        check_pattern("sim//frame")


def test_schema_check_names_message_and_field() -> None:
    installed = json.loads(json_schema(Frame))
    assert check_schemas({"Frame/1": json_schema(Frame)}) == []
    changed = json.loads(json_schema(Frame))
    changed["$defs"]["CameraInfo"]["properties"]["fx"]["type"] = "integer"
    changed["properties"]["exposure"] = {"type": "number"}
    diffs = schema_differences(changed, installed)
    assert "field camera.fx: type is 'integer' in the file, 'number' installed" in diffs
    assert "field exposure: in the file, not installed" in diffs
    # documentation is no mismatch
    doc = json.loads(json_schema(Frame))
    doc["properties"]["rgb"]["description"] = "another text"
    assert schema_differences(doc, installed) == []
    problems = check_schemas({"Frame/1": json.dumps(changed).encode(), "Frame/9": b"{}"})
    assert "Frame/1: field camera.fx: type is 'integer' in the file, 'number' installed" in problems
    assert "Frame/9: not a message of the installed contract" in problems


def test_object_box_in_the_objects_frame() -> None:
    lib = SAMPLES[ObjectLibrary]()
    assert isinstance(lib, ObjectLibrary)
    o = lib.objects[0]
    box = object_box(o)
    assert box is not None
    centre, size = box
    t = o.tsdf
    near = (np.abs(t.distance) <= t.voxel_size) & (t.weight > 0)
    pts = np.asarray(t.origin) + np.argwhere(near) * t.voxel_size
    c, s = np.cos(o.heading), np.sin(o.heading)
    rel = pts - centre
    local = np.stack(
        [c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=1
    )
    # every near-surface voxel centre lies inside the box, half a voxel from its faces
    assert np.all(np.abs(local) <= size / 2 - t.voxel_size / 2 + 1e-9)
    q = quaternion_xyzw(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
    assert q == pytest.approx((0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)))  # yaw +90 deg
    # the simulator's optical frame: camera z forward along base x, camera x along -y
    optical = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    assert quaternion_xyzw(optical) == pytest.approx((-0.5, 0.5, -0.5, 0.5))


def test_pacing_and_lockstep_steps(recorded: tuple[Path, dict[str, list[bytes]]]) -> None:
    path, _ = recorded
    p = RatePacer(2.0, first_log_ns=1_000_000_000)
    assert p.due(3_000_000_000) == 1.0 and p.due(0) == 0.0
    with pytest.raises(ValueError, match="rate"):
        RatePacer(0.0, 0)
    msgs = [m for m in read_raw(path) if m.key in ("sim/frame", "goal")]
    steps = list(lockstep_steps(msgs))
    # each round published the frame first and the goal after it: the last goal makes
    # a step of its own after the last frame
    assert [s.frame is not None for s in steps] == [True, True, True, False]
    assert [s.frame_seq for s in steps] == [0, 1, 2, -1]
    assert [len(s.before) for s in steps] == [0, 1, 1, 1]
    assert all(m.key == "goal" for s in steps for m in s.before)


def test_semnav_info_prints_channels_counts_and_scenario(
    recorded: tuple[Path, dict[str, list[bytes]]], capsys: pytest.CaptureFixture[str]
) -> None:
    from services.cli import main

    path, sent = recorded
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "schemas:   as installed" in out
    assert (
        "scenario:  unit" in out and "sim time:  0.00 .. 0.40 s (3 frames, clock lockstep)" in out
    )
    for suffix, payloads in sent.items():
        model = TOPICS[suffix]
        row = next(line for line in out.splitlines() if line.startswith(f"semnav/{suffix} "))
        assert row.split()[1:] == [str(len(payloads)), "msgpack", model.SCHEMA]
    assert main(["info", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["complete"] and doc["messages"] == info(path).messages


def test_replay_stack_runs_the_recorded_settings_with_a_fresh_map(tmp_path: Path) -> None:
    import tomllib

    from services.recorder.errors import RecordingError
    from services.recorder.stack import replay_settings, stack_toml

    recorded: dict[str, dict[str, object]] = {
        "simulator": {"clock": "lockstep"},
        "cbf": {"mode": "geometric"},
        "controller": {"gamma_bar": 0.03, "clock": "realtime"},
        "mapper": {"snapshot_path": "/old/run/mapper_snapshot.msgpack"},
    }
    sets = replay_settings(
        recorded, lockstep=True, snapshot_dir=tmp_path, extra={"mapper": {"centroid_gate": 0.5}}
    )
    doc = tomllib.loads(stack_toml(sets, "semnav", 17447, 17450))
    assert doc["router"]["listen"] == ["tcp/127.0.0.1:17447"] and doc["api"]["port"] == 17450
    svc = {s["name"]: s for s in doc["services"]}
    assert list(svc) == ["perception", "mapper", "cbf", "controller"]  # no simulator
    assert svc["cbf"]["set"] == {"mode": "geometric"}
    assert svc["controller"]["set"] == {"gamma_bar": 0.03, "clock": "lockstep"}
    assert svc["mapper"]["set"] == {
        "snapshot_path": str(tmp_path / "mapper.snapshot"),
        "centroid_gate": 0.5,
    }  # never the run's own snapshot
    assert svc["controller"]["depends_on"] == ["cbf"]
    with pytest.raises(RecordingError, match="runs only perception"):
        replay_settings(recorded, True, tmp_path, {"simulator": {"seed": 1}})


def test_a_path_message_becomes_a_line() -> None:
    from typing import ClassVar

    from pydantic import Field

    from schemas.messages import Message, States
    from services.recorder.viewer import ViewerState
    from services.recorder.viewer_map import path_points

    class Path1(Message):  # the shape of a global path message (planner/path)
        SCHEMA: ClassVar[str] = "Path/1"
        poses: States = Field(description="float64 (N,3)")

    msg = Path1(stamp=1.5, poses=np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.1], [2.0, 1.0, 0.2]]))
    assert path_points(msg) is not None
    ((topic, update),) = ViewerState().views("planner/path", msg)
    assert topic == "path"
    decoded = _decode("foxglove.SceneUpdate", type(update).get_schema().data, update.encode())
    (line,) = decoded.entities[0].lines
    assert [(p.x, p.y) for p in line.points] == [(0.0, 0.0), (1.0, 0.5), (2.0, 1.0)]
    ts = decoded.entities[0].timestamp  # simulation time
    assert (ts.seconds, ts.nanos) == (1, 500_000_000)


def test_a_file_that_is_not_mcap_is_named(tmp_path: Path) -> None:
    from services.recorder.errors import RecordingError

    bad = tmp_path / "notes.mcap"
    bad.write_bytes(b"these are not the bytes you are looking for")
    with pytest.raises(RecordingError, match=r"notes\.mcap: not an MCAP file"):
        info(bad)
    with pytest.raises(RecordingError, match="not an MCAP file"):
        list(read_raw(bad))


def test_every_message_has_a_json_schema_that_describes_its_arrays() -> None:
    from schemas.messages import MESSAGES

    for model in MESSAGES:
        schema = json.loads(json_schema(model))
        assert schema["additionalProperties"] is False and "schema" in schema["properties"]
    frame = json.loads(json_schema(Frame))
    depth = frame["properties"]["depth"]
    assert depth["properties"]["dtype"] == {"const": "<f4"}
    assert depth["properties"]["shape"]["minItems"] == 2 == depth["properties"]["shape"]["maxItems"]
    assert depth["x-finite"] is True and depth["x-min-value"] == 0.0
    rgb = frame["properties"]["rgb"]["properties"]["shape"]
    assert rgb["prefixItems"][2] == {"const": 3}  # (H, W, 3)


def test_a_replay_of_a_file_recorded_mid_stream_starts_at_its_first_key_library(
    tmp_path: Path,
) -> None:
    """The deltas before the file's first key library refer to TSDFs it does not hold: the
    replay leaves them out (counted), and publishes the rest as recorded."""
    hub = FakeHub()
    mapper, rec_bus = FakeBus("mapper", hub), FakeBus("recorder", hub)
    path = tmp_path / "mid.mcap"
    rec = Recorder(rec_bus, path, viewer=False).start()
    pub = mapper.publisher(OBJECTS)
    for i in (1, 2, 0, 1, 2):  # two deltas, the key library, two deltas on it
        pub.put(library_stream(i))
    rec.stop()
    replayer = Replayer(FakeBus("replay", FakeHub()), ReplaySettings(keys=["mapper/**"]))
    todo = replayer.wanted(read_raw(path))
    assert replayer.counts["skipped_before_key"] == 2
    frames = [msgpack.unpackb(m.data) for m in todo]
    assert [(f["seq"], f["key"]) for f in frames] == [(2, True), (3, False), (4, False)]
