"""Recorder benchmark: how fast the MCAP writer takes a run's messages, and how big the
file gets, per compression and with or without the viewer channels.

    python -m benchmarks.bench_recorder [--file RUN.mcap] [--messages N] [--repeats R]

The messages are the raw channels of a recorded run (``--file``, e.g. a ``semnav run
--record`` file; its first N messages) or, without it, N frame-sized synthetic loop
steps (a Frame/1 at 320x240 with a smooth image and noisy depth, an Observations/1, an
ObjectLibrary/2 key library with two 40x40x20 TSDFs, a CbfGrid/2 of 200x120, a PoseEstimate/1, a
GroundTruth/1). They go through the recorder on an in-memory bus (the same path as from
Zenoh: hand-over queue, writer thread, viewer conversion, chunking and compression)
into a file in a temporary directory. Rows: the default (zstd, viewer) and its peers,
with the time ratio to the default measured in the same run.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np

from benchmarks.common import Column, Table, median
from schemas import encode
from schemas.library import key_library
from schemas.messages import (
    CameraInfo,
    CbfGrid,
    CbfParams,
    Frame,
    GroundTruth,
    InstanceInfo,
    ObjectLibrary,
    ObjectLibraryDelta,
    Pose,
    PoseEstimate,
)
from services.bus import FakeBus, FakeHub
from services.cbf.compose import grid_params
from services.cbf.config import CbfSettings
from services.recorder.config import RecorderSettings
from services.recorder.node import Recorder
from services.recorder.reader import read_raw
from tests.schemas.samples import centred_camera, one_segment_observations

H, W = 240, 320
Compression = Literal["zstd", "lz4", "none"]
CONFIGS: list[tuple[Compression, bool]] = [
    ("zstd", True),
    ("zstd", False),
    ("lz4", True),
    ("none", True),
]


def synthetic(n_steps: int) -> list[tuple[str, bytes]]:
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:H, 0:W]
    cam = centred_camera(W, H, 250.0)
    out: list[tuple[str, bytes]] = []
    tsdf = rng.normal(0.0, 0.1, (40, 40, 20)).astype(np.float32)
    for i in range(n_steps):
        rgb = np.stack([(xx + i) % 256, yy % 256, np.full_like(xx, 90)], -1).astype(np.uint8)
        depth = (2.0 + 0.002 * yy + rng.normal(0, 0.01, (H, W))).astype(np.float32)
        inst = np.where(xx > 200, 3, -1).astype(np.int32)
        t = 0.2 * i
        pose = Pose(x=0.1 * i, y=0.0, theta=0.0)  # odometry, truth and estimate alike
        msgs = [
            (
                "sim/frame",
                Frame(
                    seq=i,
                    stamp=t,
                    rgb=rgb,
                    depth=depth,
                    instance=inst,
                    instances=[InstanceInfo(instance_id=3, class_name="drawer_static")],
                    camera=CameraInfo.model_validate(cam),
                    odometry=pose,
                ),
            ),
            (
                "sim/truth",
                GroundTruth(
                    stamp=t, robot=pose, objects=[], collisions=0, in_collision=False, clearance=1.0
                ),
            ),
            (
                "perception/pose",
                PoseEstimate(stamp=t, frame_seq=i, x=pose.x, y=pose.y, theta=pose.theta),
            ),
            (
                "perception/observations",
                one_segment_observations(
                    rng.normal(size=(3000, 3)).astype(np.float32),
                    instance_id=3,
                    class_name="drawer_static",
                    centroid=(3.0, 1.0, 0.4),
                    stamp=t,
                    frame_seq=i,
                    pose=pose,
                    camera={**cam, "T_world_camera": np.eye(4)},
                    depth=depth,
                    instance=inst,
                ),
            ),
            (
                "mapper/objects",
                library_message(
                    i,
                    stamp=t,
                    frame_seq=i,
                    objects=[
                        {
                            "id": k,
                            "class_name": "drawer_static",
                            "stationarity": 1,
                            "position": [3.0, k, 0.4],
                            "heading": 0.0,
                            "consistency": 0.9,
                            "state": {"mu": 0.0, "sigma": 0.1, "alpha": 5.0, "beta": 1.0},
                            "n_observations": i,
                            "last_seen": t,
                            "tsdf": {
                                "origin": [2.0, k - 1.0, 0.0],
                                "voxel_size": 0.05,
                                "distance": tsdf,
                                "weight": np.abs(tsdf),
                            },
                        }
                        for k in range(2)
                    ],
                ),
            ),
            (
                "cbf/grid",
                CbfGrid(
                    stamp=t,
                    frame_seq=i,
                    origin=[-1.0, -3.0],
                    resolution=0.05,
                    h=rng.uniform(-1, 2, (120, 200)).astype(np.float32),
                    object_id=np.full((120, 200), -1, np.int32),
                    mode="semantic",
                    params=CbfParams(**grid_params(CbfSettings())),
                    library_seq=i,
                    library_stamp=t,
                    library_frame_seq=i,
                ),
            ),
        ]
        out += [(k, encode(m)) for k, m in msgs]
    return out


def library_message(i: int, **fields: Any) -> ObjectLibraryDelta:
    """The mapper's library of frame ``i`` as sent: a key library (every TSDF) with seq i."""
    return key_library(ObjectLibrary(**fields), "bench").model_copy(update={"seq": i})


def from_file(path: Path, n: int) -> list[tuple[str, bytes]]:
    out = []
    for m in read_raw(path):
        if m.key is not None and not m.key.startswith("status/"):
            out.append((m.key, m.data))
            if len(out) >= n:
                break
    return out


def record_once(
    msgs: list[tuple[str, bytes]], out: Path, compression: Compression, viewer: bool
) -> float:
    hub = FakeHub()
    rec = Recorder(
        FakeBus("recorder", hub),
        out,
        viewer=viewer,
        settings=RecorderSettings(
            compression=compression,
            overwrite=True,
            queue_size=len(msgs) + 16,
        ),
    )
    start = time.perf_counter()
    rec.start()
    for key, payload in msgs:
        hub.put(f"semnav/{key}", payload)
    counts = rec.stop()
    elapsed = time.perf_counter() - start
    assert counts["dropped"] == 0 and counts["recorded"] == len(msgs), counts
    return elapsed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--file", type=Path, default=None)
    ap.add_argument("--messages", type=int, default=240)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    msgs = (
        from_file(args.file, args.messages) if args.file else synthetic(max(args.messages // 6, 1))
    )
    frames = sum(k == "sim/frame" for k, _ in msgs)
    mb_in = sum(len(p) for _, p in msgs) / 1e6
    source = str(args.file) if args.file else "synthetic loop steps"
    print(
        f"recorder: {len(msgs)} messages ({frames} frames, {mb_in:.1f} MB) from {source}, "
        f"best of {args.repeats}\n"
    )
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for comp, viewer in CONFIGS:
            out = Path(tmp) / f"{comp}-{viewer}.mcap"
            best = min(record_once(msgs, out, comp, viewer) for _ in range(args.repeats))
            rows.append((comp, viewer, best, out.stat().st_size / 1e6))
    ref = rows[0][2]
    table = Table(
        [
            Column("compression"),
            Column("viewer"),
            Column("ms per frame", fmt=".1f"),
            Column("frames/s", fmt=".0f"),
            Column("input MB/s", fmt=".0f"),
            Column("file MB", fmt=".1f"),
            Column("MB per frame", fmt=".2f"),
            Column("time / default", fmt=".2f"),
        ],
        style="markdown",
    )
    for comp, viewer, t, size in rows:
        table.row(
            comp,
            "yes" if viewer else "no",
            1e3 * t / max(frames, 1),
            frames / t,
            mb_in / t,
            size,
            size / max(frames, 1),
            t / ref,
        )
    print(f"\n(median of the configs: {median(r[2] for r in rows):.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
