"""The recorder and the replayer as processes on a real Zenoh router: a recorder killed
with SIGKILL leaves a file readable up to its last finished chunk; a replay at a rate
puts the recorded bytes back on the wire; a changed schema is refused."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import EndOfFile
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from schemas.codec import encode
from schemas.keys import SIM_FRAME, status_topic
from schemas.messages import CameraInfo, Frame, Pose
from services.bus import Bus
from services.recorder.commands import replay_file
from services.recorder.config import ReplaySettings
from services.recorder.errors import SchemaMismatchError
from services.recorder.mcapio import json_schema
from services.recorder.reader import info, read_raw
from tests.conftest import Procs
from tests.schemas.samples import centred_camera
from tests.util import ping_stack, stack_ready, wait_for

RNG = np.random.default_rng(3)
H, W = 240, 320


def big_frame(i: int) -> Frame:
    """A 320x240 frame of noise (incompressible: chunks fill at the wire's rate)."""
    return Frame(
        stamp=0.2 * i,
        rgb=RNG.integers(0, 255, (H, W, 3), dtype=np.uint8),
        depth=RNG.uniform(0.0, 5.0, (H, W)).astype(np.float32),
        instance=np.full((H, W), -1, np.int32),
        instances=[],
        camera=CameraInfo.model_validate(centred_camera(W, H, 250.0)),
        odometry=Pose(x=0.0, y=0.0, theta=0.0),
    )


def test_sigkilled_recorder_leaves_every_finished_chunk_readable(
    router: str, test_bus: Bus, procs: Procs, tmp_path: Path
) -> None:
    out = tmp_path / "killed.mcap"
    status = test_bus.latest(status_topic("recorder"))
    p = procs.start(
        "-m", "services.cli", "record", str(out), "--connect", router, "--keys", "sim/frame"
    )
    wait_for(lambda: status.peek() is not None, 60.0, "the recorder's status")
    pub = test_bus.publisher(SIM_FRAME)
    sent: list[bytes] = []

    def three_chunks_on_disk() -> bool:
        sent.append(encode(pub.put(big_frame(len(sent)))))
        return info(out).chunks >= 3

    wait_for(three_chunks_on_disk, 120.0, "three chunks in the file", 0.05)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    assert p.returncode == -signal.SIGKILL

    fi = info(out)
    assert not fi.complete and fi.chunks >= 3  # no footer: the writer never finished
    got = [m.data for m in read_raw(out)]
    assert len(got) >= 3 and fi.channels["semnav/sim/frame"].messages == len(got)
    first = sent.index(got[0])  # routes come up asynchronously: the first may be missed
    assert got == sent[first : first + len(got)]  # byte for byte, none lost in between
    # the mcap package's own reader reads the same records, then hits the cut
    n = 0
    with out.open("rb") as f, pytest.raises(EndOfFile):
        for rec in StreamReader(f).records:
            n += isinstance(rec, McapMessage)
    assert n == fi.messages  # raw frames and their viewer messages
    assert fi.channels["semnav/viewer/camera/rgb"].messages == len(got)


def test_replay_at_a_rate_puts_the_recorded_bytes_back(
    router: str, test_bus: Bus, tmp_path: Path
) -> None:
    from services.bus import FakeBus, FakeHub
    from services.recorder.node import Recorder

    hub = FakeHub()
    src = tmp_path / "src.mcap"
    rec = Recorder(FakeBus("recorder", hub), src, keys=["sim/frame"], viewer=False)
    pub = FakeBus("simulator", hub).publisher(SIM_FRAME)
    rec.start()
    for i in range(5):
        pub.put(big_frame(i))
    rec.stop()
    recorded = [m.data for m in read_raw(src)]

    frames = test_bus.queue(SIM_FRAME, maxlen=100)
    got: list[Frame] = []

    def all_received() -> bool:
        got.extend(frames.drain())
        return len(got) >= 5

    counts = replay_file(src, ReplaySettings(keys=["sim/frame"], rate=20.0), connect=router)
    assert counts["published"] == 5 and counts["frames"] == 5
    wait_for(all_received, 30.0, "the replayed frames")
    # the recorded headers, seq and stamps included, as the subscriber decodes them
    assert [encode(f) for f in got] == recorded


def test_replay_refuses_a_file_with_another_schema(tmp_path: Path) -> None:
    path = tmp_path / "old.mcap"
    changed = json_schema(Frame).replace(
        b'"fx": {"description": "focal length x, px", "exclusiveMinimum": 0.0',
        b'"fx": {"description": "focal length x, px", "exclusiveMinimum": 1.0',
    )
    assert changed != json_schema(Frame)
    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("Frame/1", "jsonschema", changed)
        cid = w.register_channel("semnav/sim/frame", "msgpack", sid, {"key": "sim/frame"})
        w.add_message(cid, 1, encode(big_frame(0)), 1)
        w.finish()  # type: ignore[no-untyped-call]
    with pytest.raises(
        SchemaMismatchError,
        match=r"Frame/1: field camera\.fx: exclusiveMinimum is 1\.0 in the "
        r"file, 0\.0 installed",
    ):
        replay_file(path, ReplaySettings(lockstep=True))


def test_a_writer_that_falls_behind_drops_and_counts_beyond_its_byte_bound(
    tmp_path: Path,
) -> None:
    from services.bus import FakeBus, FakeHub
    from services.recorder.config import RecorderSettings
    from services.recorder.node import Recorder

    hub = FakeHub()
    # not started: nothing drains the hand-over queue, as with a writer far behind
    rec = Recorder(
        FakeBus("recorder", hub),
        tmp_path / "b.mcap",
        keys=["sim/frame"],
        settings=RecorderSettings(queue_bytes=1 << 20),
    )
    pub = FakeBus("simulator", hub).publisher(SIM_FRAME)
    sent = [encode(pub.put(big_frame(i))) for i in range(3)]
    assert len(sent[0]) > (1 << 20) // 2  # one 320x240 frame fits, a second does not
    counts = rec.stop()
    assert (counts["recorded"], counts["dropped"]) == (1, 2)
    assert [m.data for m in read_raw(tmp_path / "b.mcap")] == sent[:1]
    assert info(tmp_path / "b.mcap").metadata["semnav.recorder"]["dropped"] == "2"


def test_record_finds_the_router_through_the_supervisor_and_stops_after_its_duration(
    procs: Procs, tmp_path: Path
) -> None:
    import subprocess
    import sys

    stack = tmp_path / "stack.toml"
    api = ping_stack(stack, "rec", namespace="recns")
    procs.supervisor(stack)
    wait_for(lambda: stack_ready(api), 60.0, "the stack")
    out = tmp_path / "status.mcap"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.cli",
            "record",
            str(out),
            "--api",
            api,
            "--keys",
            "status/*",
            "--duration",
            "3",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    fi = info(out)
    assert fi.complete
    assert fi.metadata["semnav.recording"]["namespace"] == "recns"  # the stack's namespace
    # the 1 Hz heartbeats of the supervisor and of ping, for about 3 s
    for svc in ("supervisor", "ping"):
        assert 2 <= fi.channels[f"recns/status/{svc}"].messages <= 5
    assert f"{out}: " in done.stdout and "dropped 0" in done.stdout
