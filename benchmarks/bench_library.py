"""ObjectLibrary/2 deltas against ObjectLibrary/1 on the wire (issue 16's figure 2).

    python -m benchmarks.bench_library [--repeats N] [--scenario narrow_gap] [--max-time S]
                                       [--mcap FILE | --no-run]

Figure 2, at 10 objects with 1 of the 10 TSDFs changed per frame (the rest unchanged):
what a subscriber receives and spends per frame, ObjectLibrary/2 over ObjectLibrary/1,
both measured here in the same run, interleaved:

* bytes: the payload; decode: ``decode`` of the payload, for ObjectLibrary/2 plus the
  :class:`~schemas.library.LibraryAssembler` that rebuilds the full library (what every
  subscriber does), for ObjectLibrary/1 the decode alone;
* per frame averaged over one key cycle (``--key-every``, the mapper's default 20: one
  key library, every TSDF, then 19 deltas), and for a delta and a key library alone.

The figure is the larger of the two cycle ratios (bytes, decode + assemble).

Figure 2b: a real lockstep run (``semnav run SCENARIO --record``, ``narrow_gap`` by
default, or a recording given with ``--mcap``): the mean bytes per frame of the
ObjectLibrary/2 messages the mapper sent over the bytes ObjectLibrary/1 would have sent
for the same frames (each rebuilt library encoded as ObjectLibrary/1), and the median
decode + assemble time per frame beside decoding those ObjectLibrary/1 payloads.

Objects are the random boxes of bench_cbf (5 cm voxels, 0.3 m truncation); the mapper's
real TSDFs are of the same kind.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from benchmarks.bench_cbf import box
from benchmarks.common import interleaved, median, record
from schemas import messages as m
from schemas.codec import decode, encode
from schemas.keys import OBJECTS
from schemas.library import LibraryAssembler, key_library


def library(n: int) -> m.ObjectLibrary:
    """A full library of ``n`` random boxes (ObjectLibrary/1)."""
    rng = np.random.default_rng(n)
    objs = []
    for i in range(n):
        b = box(rng, i, 0.05)
        objs.append(
            m.MappedObject(
                id=i,
                class_name="drawer_static",
                stationarity=1,
                position=[float(b.origin[0]), float(b.origin[1]), 0.4],
                heading=0.0,
                consistency=b.consistency,
                state=m.GaussBetaState(mu=0.0, sigma=0.01, alpha=5.0, beta=1.0),
                n_observations=10,
                last_seen=1.0,
                tsdf=m.Tsdf(
                    origin=[float(c) for c in b.origin],
                    voxel_size=0.05,
                    distance=b.distance,
                    weight=b.weight,
                ),
            )
        )
    return m.ObjectLibrary(objects=objs)


def stream(lib: m.ObjectLibrary, frames: int, changed: int) -> list[bytes]:
    """ObjectLibrary/2 payloads: a key library (seq 0), then ``frames`` deltas in which
    the first ``changed`` objects' TSDFs changed (a new version, carried) and the rest
    did not (referred to by version)."""
    key = key_library(lib, "bench", {o.id: 1 for o in lib.objects})
    out = [encode(key)]
    for f in range(1, frames + 1):
        objs: list[m.LibraryObject] = [
            o.model_copy(update={"tsdf_version": 1 + f})
            if i < changed
            else o.model_copy(update={"tsdf": None})
            for i, o in enumerate(key.objects)
        ]
        out.append(encode(key.model_copy(update={"seq": f, "key": False, "objects": objs})))
    return out


def synthetic(repeats: int, key_every: int) -> tuple[float, float]:
    """Figure 2 (bytes and decode ratios over a key cycle), printed."""
    lib = library(10)
    v1 = encode(lib)
    payloads = stream(lib, repeats + 2, changed=1)
    key, deltas = payloads[0], payloads[1:]
    assembler = LibraryAssembler()
    assembler.feed(decode(key, m.ObjectLibraryDelta))
    feed_next = iter(deltas)

    def v2_delta() -> object:
        return assembler.feed(decode(next(feed_next), m.ObjectLibraryDelta))

    def v2_key() -> object:
        return LibraryAssembler().feed(decode(key, m.ObjectLibraryDelta))

    cases: dict[str, Callable[[], object]] = {
        "ObjectLibrary/1 decode": lambda: decode(v1, m.ObjectLibrary),
        "ObjectLibrary/2 delta decode + assemble": v2_delta,
        "ObjectLibrary/2 key decode + assemble": v2_key,
    }
    t = {k: median(v) for k, v in interleaved(cases, repeats).items()}
    t1, td, tk = (
        t["ObjectLibrary/1 decode"],
        t["ObjectLibrary/2 delta decode + assemble"],
        t["ObjectLibrary/2 key decode + assemble"],
    )
    b1, bd, bk = len(v1), len(deltas[0]), len(key)
    cycle_bytes = (bk + (key_every - 1) * bd) / key_every
    cycle_t = (tk + (key_every - 1) * td) / key_every
    print(f"10 objects, 1 of 10 TSDFs changed per frame, a key library every {key_every}:")
    print(f"  {'':<36} {'bytes':>10} {'decode ms':>10}")
    print(f"  {'ObjectLibrary/1 (every frame)':<36} {b1:>10d} {1e3 * t1:>10.3f}")
    print(f"  {'ObjectLibrary/2 delta':<36} {bd:>10d} {1e3 * td:>10.3f}")
    print(f"  {'ObjectLibrary/2 key library':<36} {bk:>10d} {1e3 * tk:>10.3f}")
    print(f"  {'ObjectLibrary/2 per frame, cycle':<36} {cycle_bytes:>10.0f} {1e3 * cycle_t:>10.3f}")
    rb, rt = cycle_bytes / b1, cycle_t / t1
    print(f"  ratio /2 / /1 per frame: bytes {rb:.3f}, decode + assemble {rt:.3f}")
    print(f"  a delta alone: bytes {bd / b1:.3f}, decode + assemble {td / t1:.3f}")
    return rb, rt


def recorded_run(mcap: Path, passes: int = 5) -> tuple[float, float, float, int, int]:
    """(bytes ratio, mean /2 bytes, mean /1 bytes, frames, key libraries) of the
    ``mapper/objects`` messages of a recording, and the decode times, printed.

    Decode times: ``passes`` passes over the run, each with a fresh assembler fed in
    order; per message the /2 decode + assemble and the /1 decode alternate which goes
    first; the median per message over the passes, then the median over the messages.
    """
    from services.recorder.reader import read_raw

    v2 = [m.data for m in read_raw(mcap) if m.key == OBJECTS.suffix]
    if not v2:
        raise SystemExit(f"{mcap}: no mapper/objects messages")
    assembler = LibraryAssembler()
    v1 = [encode(assembler.feed(decode(p, m.ObjectLibraryDelta))) for p in v2]
    keys = sum(decode(p, m.ObjectLibraryDelta).key for p in v2)
    t2 = np.zeros((passes, len(v2)))
    t1 = np.zeros((passes, len(v2)))
    for k in range(passes):
        a = LibraryAssembler()
        for i, (p2, p1) in enumerate(zip(v2, v1, strict=True)):
            for first in (0, 1) if (k + i) % 2 else (1, 0):
                t0 = time.perf_counter()
                if first == 0:
                    a.feed(decode(p2, m.ObjectLibraryDelta))
                    t2[k, i] = time.perf_counter() - t0
                else:
                    decode(p1, m.ObjectLibrary)
                    t1[k, i] = time.perf_counter() - t0
    m2, m1 = float(np.mean([len(p) for p in v2])), float(np.mean([len(p) for p in v1]))
    d2, d1 = float(np.median(np.median(t2, 0))), float(np.median(np.median(t1, 0)))
    print(
        f"recorded run ({mcap.name}): {len(v2)} libraries, {keys} key libraries; "
        f"mean bytes per frame ObjectLibrary/2 {m2 / 1e3:.1f} kB, ObjectLibrary/1 would "
        f"have sent {m1 / 1e3:.1f} kB -> {m2 / m1:.3f}"
    )
    print(
        f"  decode per frame, median: /2 decode + assemble {1e3 * d2:.3f} ms, "
        f"/1 decode {1e3 * d1:.3f} ms -> {d2 / d1:.3f}"
    )
    return m2 / m1, m2, m1, len(v2), keys


def run_and_record(scenario: str, max_time: float, out: Path) -> Path:
    """A lockstep ``semnav run SCENARIO --record`` into ``out``; the recording's path."""
    from services.runner.config import RunSettings
    from services.runner.run import Run

    settings = RunSettings(
        scenario=scenario, out=out, record=True, max_time=max_time, figures="top_down"
    )
    Run(settings, progress=False).execute()
    return out / "run.mcap"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--key-every", type=int, default=20, help="the mapper's key_every")
    ap.add_argument("--scenario", default="narrow_gap", help="figure 2b: the run recorded")
    ap.add_argument("--max-time", type=float, default=60.0, help="figure 2b: its time limit")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--mcap", type=Path, help="figure 2b from this recording (no run)")
    src.add_argument("--no-run", action="store_true", help="figure 2 only")
    args = ap.parse_args()
    rb, rt = synthetic(args.repeats, args.key_every)
    record(
        "2",
        max(rb, rt),
        f"1 of 10 TSDFs changed, key every {args.key_every}: bytes {rb:.3f}, "
        f"decode+assemble {rt:.3f}",
    )
    if args.no_run:
        return
    with tempfile.TemporaryDirectory() as tmp:
        mcap = args.mcap or run_and_record(args.scenario, args.max_time, Path(tmp) / "run")
        ratio, m2, m1, frames, keys = recorded_run(mcap)
    where = args.mcap.name if args.mcap else f"lockstep {args.scenario}"
    record(
        "2b",
        ratio,
        f"{where}: {m2 / 1e3:.0f} kB/frame vs {m1 / 1e3:.0f} kB as /1 "
        f"({frames} frames, {keys} key)",
    )


if __name__ == "__main__":
    main()
