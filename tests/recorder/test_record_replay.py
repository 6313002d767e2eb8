"""``semnav run scene_change --record`` and the lockstep replay of its frames.

The run's run.mcap opens with the mcap reader; its msgpack channels decode with plain
msgpack into the messages of docs/wire.md (validated by the installed models), its
Foxglove channels with their protobuf schemas. Replaying only ``sim/frame`` and ``goal``
in lockstep into fresh perception, mapper, cbf and controller services (started by the
replay with the run's settings) reproduces the recorded observations, poses, libraries
and grids byte for byte except the header's ``wall_time`` (time of publication), and
the commands (each frame's answer, its first command) and plans except ``wall_time``,
``solve_ms`` (measured time), the
command's ``seq`` (the controller's count includes its stale-input stops while waiting
for the first pose, which depend on start-up timing): every array and number of a
command and a plan is the recorded one bit for bit (the controller's default QP backend,
proxqp.sparse, gives a result that depends only on the QP; proxqp.dense's last bits
depend on where its work memory lies in the process).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message as ProtoMessage
from mcap.reader import make_reader

from schemas.codec import validate
from schemas.keys import schema_for
from services.recorder.commands import replay_file
from services.recorder.config import ReplaySettings
from services.recorder.reader import info, read_raw
from services.runner.config import RunSettings
from services.runner.run import Run

EXACT = ("perception/observations", "perception/pose", "mapper/objects", "cbf/grid")
COMMANDS = ("controller/cmd_vel", "controller/plan")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    out = tmp_path_factory.mktemp("scene_change")
    summary = Run(
        RunSettings(scenario="scene_change", max_time=5.0, out=out, record=True), progress=False
    ).execute()
    assert summary["recorder_dropped"] == 0
    yield out


def by_frame(path: Path, key: str) -> dict[int, list[dict[str, Any]]]:
    out: dict[int, list[dict[str, Any]]] = {}
    for m in read_raw(path, topics={f"semnav/{key}"}):
        d = msgpack.unpackb(m.data, raw=False)
        if d["frame_seq"] >= 0:
            out.setdefault(d["frame_seq"], []).append(d)
    return out


@pytest.mark.timeout(900)  # the module's run is started by the first test
def test_run_mcap_opens_and_every_channel_decodes(run_dir: Path) -> None:
    path = run_dir / "run.mcap"
    raw: dict[str, int] = {}
    viewer: dict[str, int] = {}
    classes: dict[str, type[ProtoMessage]] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for schema, channel, message in reader.iter_messages():
            assert schema is not None
            if channel.message_encoding == "msgpack":
                key = channel.metadata["key"]
                wire = msgpack.unpackb(message.data, raw=False)  # plain msgpack
                msg = validate(wire, schema_for(key))  # the message of docs/wire.md
                assert schema.name == msg.SCHEMA and channel.topic == f"semnav/{key}"
                raw[key] = raw.get(key, 0) + 1
            else:
                assert channel.message_encoding == "protobuf"
                if schema.name not in classes:
                    pool = descriptor_pool.DescriptorPool()
                    for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                        pool.Add(fd)
                    classes[schema.name] = message_factory.GetMessageClass(
                        pool.FindMessageTypeByName(schema.name)
                    )
                classes[schema.name].FromString(message.data)
                viewer[channel.topic] = viewer.get(channel.topic, 0) + 1
    frames = raw["sim/frame"]
    assert frames >= 20  # 5 s of simulation at 0.2 s
    for key in (
        "sim/truth",
        "perception/observations",
        "perception/pose",
        "mapper/objects",
        "cbf/grid",
    ):
        assert raw[key] == frames, key
    assert raw["controller/cmd_vel"] >= frames and raw["goal"] >= 1
    assert not any(k.startswith("diag/") for k in raw)
    for topic in (
        "camera/rgb",
        "camera/depth",
        "camera/calibration",
        "objects",
        "cbf/grid",
        "poses/true",
        "poses/estimated",
    ):
        assert viewer[f"semnav/viewer/{topic}"] == frames, topic
    fi = info(path)
    assert fi.complete
    run = fi.metadata["semnav.run"]
    assert run["scenario"] == "scene_change"
    assert json.loads(run["settings"])["max_time"] == 5.0
    assert json.loads(run["service_settings"])["cbf"] == {"mode": "semantic"}
    assert fi.metadata["semnav.time"]["clock"] == "lockstep"


@pytest.mark.timeout(900)
def test_lockstep_replay_of_the_frames_reproduces_the_run(run_dir: Path) -> None:
    src, dst = run_dir / "run.mcap", run_dir / "replay.mcap"
    counts = replay_file(
        src,
        ReplaySettings(keys=["sim/frame", "goal"], lockstep=True),
        record_to=dst,
        workdir=run_dir / "replay",
    )
    frames = info(src).channels["semnav/sim/frame"].messages
    assert counts["frames"] == frames and counts["late_steps"] == 0
    for key in EXACT:
        a, b = by_frame(src, key), by_frame(dst, key)
        assert sorted(a) == sorted(b) == list(range(frames)), key
        for seq in a:
            for x, y in zip(a[seq], b[seq], strict=True):
                x.pop("wall_time"), y.pop("wall_time")
                # a mapper draws a new ObjectLibrary/2 stream token whenever it starts
                x.pop("stream", None), y.pop("stream", None)
                assert x == y, (key, seq)  # every other byte of the payload
    # the run stopped recording right after its last frame's command: its plan may be cut
    for key in COMMANDS:
        a, b = by_frame(src, key), by_frame(dst, key)
        common = sorted(set(a) & set(b))
        assert len(common) >= frames - 1, key
        for seq in common:
            # the answer to the frame's pose comes first; a loaded machine may add
            # stale-input stops on the pose timer after it (same frame_seq)
            x, y = a[seq][0], b[seq][0]
            for d in (x, y):
                for f in ("wall_time", "solve_ms", "seq"):
                    d.pop(f, None)
            assert x == y, (key, seq)  # arrays as bytes, floats bit for bit
