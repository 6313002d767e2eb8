"""What keeping the map costs the mapper's loop: journal vs whole snapshots per frame.

Run: ``python -m benchmarks.bench_mapper_persistence [--frames N] [--passes N]``.

The mapper node (``MapperNode.handle_observation``: integrate, export, publish, hand the
input to persistence) on a fake bus, fed the 10-object room of ``bench_mapper`` at
320x240 as Observations/1 messages, back to back within a mode (no idle time between
frames, so a background writer competes with the loop as much as it can). Modes, on
fresh nodes in the same run, take turns in blocks of a few frames (each first in turn,
so that other load on the machine hits them alike; a mode's writers finish before the
next mode's block, so their work is charged to that mode only): nothing kept
(``journal`` off, a snapshot only every 10^6 frames); the default (journal of every
input, a snapshot every 50 frames); the default with its writers idle when each frame
comes (lockstep: the next observation comes at least one CBF, controller, simulator and
perception step later); and a whole snapshot after every frame (the alternative the
journal replaces; the writer coalesces, so it writes as often as it keeps up). The table
gives the loop's time per frame, its ratio to the bare loop and what reaches the disk;
then the persistence work of one frame measured on its own, and what a restart costs
(snapshot load and journal replay).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from benchmarks.bench_mapper import frames, room_parser
from benchmarks.common import Column, Table, median, percentile
from schemas.codec import encode
from schemas.messages import Observations
from services.bus import FakeBus, FakeHub
from services.mapper.config import MapperSettings
from services.mapper.journal import journal_path
from services.mapper.node import MapperNode
from services.mapper.persistence import snapshot_bytes
from tests.mapper.test_mapper_node import observation_message

MODES: dict[str, dict[str, object]] = {
    "nothing kept": {"journal": False, "snapshot_every": 1_000_000},
    "journal + snapshot every 50 (default)": {},
    "default, writers idle when the frame comes (lockstep)": {},
    "whole snapshot every frame": {"journal": False, "snapshot_every": 1},
}

LOCKSTEP = 2
"""index of the mode whose writers are given the time lockstep gives them"""
BLOCK = 6
"""frames fed to one mode before the next mode's turn"""


def flush(node: MapperNode) -> None:
    """Wait for the node's snapshot and journal writers."""
    node._writer.flush()
    if node._journal is not None:
        node._journal.flush()


def node_for(directory: Path, values: dict[str, object]) -> tuple[MapperNode, FakeBus]:
    settings = MapperSettings.model_validate(
        {"snapshot_path": directory / "lib.msgpack", "run_id": "bench", **values}
    )
    bus = FakeBus("mapper", FakeHub())
    node = MapperNode(bus, settings, "bench")
    node.restore()
    return node, bus


def main() -> None:
    args = room_parser(__doc__, "passes").parse_args()
    msgs: list[Observations] = [
        observation_message(f, 0.0, i) for i, f in enumerate(frames(args.frames))
    ]
    rows = []
    restart: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        nodes = [node_for(Path(tmp) / str(i), values) for i, values in enumerate(MODES.values())]
        times: list[list[float]] = [[] for _ in nodes]
        seq = 0
        # interleaved in blocks of BLOCK frames, each mode first in turn, so that other
        # load on the machine hits every mode alike; a mode's writers finish (untimed)
        # before the next mode's block, so that its background work is charged to it only
        stream = [
            m.model_copy(update={"stamp": 0.2 * k, "frame_seq": k})
            for k, m in enumerate(msgs * (args.passes + 1))
        ]
        for b in range(0, len(stream), BLOCK):
            for j in range(len(nodes)):
                i = (b // BLOCK + j) % len(nodes)
                node = nodes[i][0]
                for k, msg in enumerate(stream[b : b + BLOCK], start=b):
                    if i == LOCKSTEP:  # the next frame comes >= 20 ms after the library
                        flush(node)
                    t0 = time.perf_counter()
                    node.handle_observation(msg)
                    if k >= len(msgs):  # the first pass builds the library
                        times[i].append((time.perf_counter() - t0) * 1e3)
                flush(node)
        seq = len(stream)
        for label, (node, bus), ts in zip(MODES, nodes, times, strict=True):
            node._writer.flush()
            if node._journal is not None:
                node._journal.flush()
            path = journal_path(node.settings.snapshot_path)
            journal_mb = path.stat().st_size / 1e6 if path.exists() else 0.0
            rows.append(
                (
                    label,
                    median(ts),
                    percentile(ts, 90, "weibull"),
                    bus.status.get("snapshots_written"),
                    seq,
                    journal_mb,
                )
            )
            if label.endswith("(default)"):  # restart: the snapshot + the journal since
                n_journal = node.journal_seq - node._saved_seq
                t0 = time.perf_counter()
                again, _ = node_for(node.settings.snapshot_path.parent, {})
                restart = {
                    "seconds": time.perf_counter() - t0,
                    "journal": n_journal,
                    "objects": len(again.library),
                }
                again.shutdown()
            node.shutdown()
    base = rows[0][1]
    print("## mapper loop per frame (320x240, 10-object room, frames back to back)")
    print()
    table = Table(
        [
            Column("mode"),
            Column("median ms", fmt=".1f"),
            Column("p90 ms", fmt=".1f"),
            Column("vs nothing kept"),
            Column("snapshots written / frames"),
            Column("journal on disk at the end"),
        ],
        style="markdown",
    )
    for label, med, p90, snaps, n, mb in rows:
        table.row(label, med, p90, f"{med / base:.2f}x", f"{snaps} / {n}", f"{mb:.1f} MB")
    print()
    # the persistence work of one frame, on its own (same process, same messages)
    enc: list[float] = []
    wr: list[float] = []
    cp: list[float] = []
    with tempfile.TemporaryFile() as fh:
        for m in msgs:
            t0 = time.perf_counter()
            data = encode(m)
            t1 = time.perf_counter()
            fh.write(data)
            fh.flush()
            t2 = time.perf_counter()
            enc.append((t1 - t0) * 1e3)
            wr.append((t2 - t1) * 1e3)
    for _ in range(5):
        t0 = time.perf_counter()
        copy = nodes[0][0].library.frozen_copy()
        t1 = time.perf_counter()
        snapshot_bytes(copy)
        cp.append((time.perf_counter() - t1) * 1e3)
        cp.append((t1 - t0) * 1e3)
    # what the loop itself adds per frame in the default mode: handing the message over
    hand: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        node, _ = node_for(Path(tmp), {})
        for m in msgs:
            t0 = time.perf_counter()
            node._journal_input("observation", m)
            hand.append((time.perf_counter() - t0) * 1e6)
            flush(node)
        node.shutdown()
    loop = rows[0][1]
    print(
        f"in the loop, handing one frame to the journal: {median(hand):.0f} us "
        f"median ({median(hand) / 1e3 / loop:.3%} of the loop's frame)"
    )
    journal_ms = median(enc) + median(wr)
    print(
        f"journal record per frame (its own thread): encode {median(enc):.2f} ms "
        f"+ write {median(wr):.2f} ms = {journal_ms / loop:.1%} of the loop's "
        f"frame; record {len(data) / 1e6:.2f} MB"
    )
    print(
        f"whole snapshot (its own thread): copy {median(cp[1::2]):.1f} ms in the "
        f"loop + serialise {median(cp[0::2]):.1f} ms = "
        f"{(median(cp[0::2]) + median(cp[1::2])) / loop:.1%} of the "
        f"loop's frame"
    )
    print(
        f"restart (default mode): snapshot + {restart['journal']} journalled frames "
        f"replayed in {restart['seconds']:.2f} s, {restart['objects']} objects back"
    )


if __name__ == "__main__":
    main()
