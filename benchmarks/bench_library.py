"""ObjectLibrary/1 on the wire at 10 objects: bytes per frame and decode time (issue 16's
figure 2, which ObjectLibrary/2 deltas would cut; not implemented yet, so the figure is
today's / today's = 1.0 and this bench measures what a delta would leave).

    python -m benchmarks.bench_library [--repeats N]

Objects are the random boxes of bench_cbf (5 cm voxels, 0.3 m truncation); the
mapper's real TSDFs are of the same kind. 'headers only' is the library with every TSDF
replaced by an empty one: a bound on what a frame with no TSDF changed would carry.
"""

from __future__ import annotations

import argparse

import numpy as np

from benchmarks.bench_cbf import box
from benchmarks.common import median, record, timed
from schemas.codec import decode, decode_plain, encode
from schemas.messages import ObjectLibrary


def library(n: int, with_tsdf: bool = True) -> ObjectLibrary:
    rng = np.random.default_rng(n)
    objs = []
    for i in range(n):
        b = box(rng, i, 0.05)
        shape = b.distance.shape if with_tsdf else (1, 1, 1)
        objs.append(
            {
                "id": i,
                "class_name": "drawer_static",
                "stationarity": 1,
                "position": [float(b.origin[0]), float(b.origin[1]), 0.4],
                "heading": 0.0,
                "consistency": b.consistency,
                "state": {"mu": 0.0, "sigma": 0.01, "alpha": 5.0, "beta": 1.0},
                "n_observations": 10,
                "last_seen": 1.0,
                "tsdf": {
                    "origin": [float(c) for c in b.origin],
                    "voxel_size": 0.05,
                    "distance": b.distance if with_tsdf else np.zeros(shape, np.float32),
                    "weight": b.weight if with_tsdf else np.zeros(shape, np.float32),
                },
            }
        )
    return ObjectLibrary(objects=objs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200)
    args = ap.parse_args()
    full, bare = encode(library(10)), encode(library(10, with_tsdf=False))
    rows = {}
    for name, fn, payload in (
        ("full, fast decoder", decode, full),
        ("full, plain msgpack decoder", decode_plain, full),
        ("headers only, fast decoder", decode, bare),
    ):
        rows[name] = median(
            timed(lambda fn=fn, payload=payload: fn(payload, ObjectLibrary), args.repeats).warm
        )
    print(
        f"ObjectLibrary/1, 10 objects: {len(full) / 1e3:.1f} kB per frame; without TSDFs "
        f"{len(bare) / 1e3:.1f} kB ({len(bare) / len(full):.3f} of it)"
    )
    for name, t in rows.items():
        print(f"  decode, {name:<30} {1e3 * t:7.3f} ms")
    record(
        "2",
        1.0,
        f"not implemented; {len(full) / 1e3:.0f} kB/frame, a no-TSDF frame "
        f"{len(bare) / len(full):.3f} of it",
    )


if __name__ == "__main__":
    main()
