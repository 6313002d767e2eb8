"""CBF grid build time: 10 m x 10 m at 5 cm with 1, 10 and 50 objects.

Run: ``python -m benchmarks.bench_cbf [--repeats N]``. Prints one table row per case:
median and 90th percentile of ``build_grid`` over the repeats, and the ratio of the
median to one plain ``scipy.ndimage.distance_transform_edt`` of the whole 200 x 200
grid (the lower bound of the work: every cell needs a distance). Objects are random
boxes (0.2-0.8 m footprints, 0.4-1.2 m tall, 5 cm voxels, 0.3 m truncation) placed so
within 4 m x 4 m; the margin (>= 3 m) is set per case so that the grid spans 10 m
along its longer axis. "semantic" gives every
object its own E[v] and so its own distance transform; "geometric" shares one
transform among all objects; "4 cm voxels" exercises the bilinear resampling path
(voxel centres off the cell centres).
"""

from __future__ import annotations

import argparse
import math
import time
from functools import partial

import numpy as np
from scipy import ndimage

from benchmarks.common import Column, Table, median, percentile, record, timed
from services.cbf.builder import GridBuilder
from services.cbf.compose import build_grid
from services.cbf.config import CbfSettings
from services.cbf.objects import CbfObject, grid_geometry


def box(rng: np.random.Generator, object_id: int, voxel: float, trunc: float = 0.3) -> CbfObject:
    """A random upright box TSDF (observed everywhere, truncated) near the origin."""
    half = rng.uniform(0.1, 0.4, size=2)
    height = rng.uniform(0.4, 1.2)
    pad = 0.35
    reach = 2.0 - pad - half.max()  # keep every voxel grid inside [-2, 2]^2
    center = rng.uniform(-reach, reach, size=2)
    heading = rng.uniform(-math.pi, math.pi)
    r = float(np.hypot(*half)) + pad
    lo = np.array([center[0] - r, center[1] - r, -pad])
    hi = np.array([center[0] + r, center[1] + r, height + pad])
    k_lo, k_hi = np.floor(lo / voxel), np.ceil(hi / voxel)
    origin = k_lo * voxel
    n = (k_hi - k_lo).astype(int) + 1
    axes = [origin[i] + np.arange(n[i]) * voxel for i in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    c, s = math.cos(heading), math.sin(heading)
    dx, dy = X - center[0], Y - center[1]
    q = np.stack(
        [
            np.abs(c * dx + s * dy) - half[0],
            np.abs(-s * dx + c * dy) - half[1],
            np.abs(Z - height / 2) - height / 2,
        ],
        axis=-1,
    )
    sdf = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0)
    return CbfObject(
        id=object_id,
        stationarity=int(rng.integers(0, 2)),
        consistency=float(rng.uniform(0.4, 1.0)),
        origin=origin,
        voxel_size=voxel,
        distance=np.clip(sdf, -trunc, trunc).astype(np.float32),
        weight=np.ones(sdf.shape, dtype=np.float32),
    )


def area_margin(objects: list[CbfObject], side: float) -> float:
    """The margin that makes the grid span ``side`` metres along the longer axis."""
    lo = np.min([o.origin[:2] for o in objects], axis=0)
    hi = np.max(
        [o.origin[:2] + (np.array(o.distance.shape[:2]) - 1) * o.voxel_size for o in objects],
        axis=0,
    )
    return float((side - (hi - lo).max()) / 2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument(
        "--figure-only", action="store_true", help="only issue 16's figure 4 (3 x repeats)"
    )
    args = parser.parse_args()
    if args.figure_only:
        figure4(args.repeats * 3)
        return

    mask = np.ones((200, 200), dtype=bool)
    mask[95:105, 95:105] = False
    edt_ms = median(
        timed(
            lambda: ndimage.distance_transform_edt(mask, sampling=0.05), args.repeats * 2, warmup=1
        ).ms()
    )
    print(f"plain distance_transform_edt, 200 x 200 grid: {edt_ms:.3f} ms (median)\n")
    table = Table(
        [
            Column("case", 28, align="<"),
            Column("objects", 7),
            Column("grid (ny x nx)", 15),
            Column("median ms", 10, ".2f"),
            Column("p90 ms", 8, ".2f"),
            Column("x EDT", 7, ".1f"),
        ]
    )
    cases = [
        ("semantic", CbfSettings(), 0.05),
        ("geometric", CbfSettings(mode="geometric"), 0.05),
        ("semantic, 4 cm voxels", CbfSettings(), 0.04),
    ]
    for name, cfg, voxel in cases:
        for n in (1, 10, 50):
            rng = np.random.default_rng(n)
            objects = [box(rng, i, voxel) for i in range(n)]
            cfg = cfg.model_copy(update={"margin": area_margin(objects, 10.0)})
            result = build_grid(objects, cfg)
            times = timed(partial(build_grid, objects, cfg), args.repeats, warmup=1).ms()
            med = median(times)
            ny, nx = result.h.shape
            table.row(name, n, f"{ny} x {nx}", med, percentile(times, 90), med / edt_ms)
    figure4(args.repeats * 3)


def figure4(repeats: int) -> None:
    """Issue 16's figure 4, side by side: per repetition one plain EDT of the grid, one
    full build, the same build by the plain reference (tests/cbf/reference_grid.py, the
    code before its fast paths), and GridBuilder frames where one object changed: its
    E[v] (x 0.9 and x 0.95 in turn); then its TSDF, far from its surface so that its
    zero-level set stays, with E[v] back as it was (so the frame changes both); and, each
    on a builder of its own that sees only that change, its E[v] alone, its TSDF alone
    and its zero-level set (a voxel column in the band becomes surface, two such states
    in turn). All see the same load; medians, p90 and p99 in ms."""
    import dataclasses

    from tests.cbf.reference_grid import reference_build_grid

    rng = np.random.default_rng(10)
    objects = [box(rng, i, 0.05) for i in range(10)]
    cfg = CbfSettings().model_copy(update={"margin": area_margin(objects, 10.0)})
    _, nx, ny = grid_geometry(objects, cfg)
    mask = np.ones((ny, nx), dtype=bool)
    mask[ny // 2 - 5 : ny // 2 + 5, nx // 2 - 5 : nx // 2 + 5] = False
    builder = GridBuilder()
    builder.build(objects, cfg)
    k = 4
    # one builder per kind of change that sees only that change, frame after frame
    only = {c: GridBuilder() for c in ("ev_only", "tsdf_only", "surface")}
    for b in only.values():
        b.build(objects, cfg)
    variants = []
    for j in range(2):  # the changed object alternates between two states
        o = objects[k]
        far = o.distance.copy()
        far[far.shape[0] // 2, 0, :] += 0.01 * (j + 1)
        near = o.distance.copy()
        near[1 + j, near.shape[1] // 2, :] = 0.0
        variants.append(
            (
                dataclasses.replace(o, consistency=o.consistency * (0.9 + 0.05 * j)),
                dataclasses.replace(o, distance=far),
                dataclasses.replace(o, distance=near),
            )
        )
    cols = ("edt", "full", "reference", "ev", "tsdf", "ev_only", "tsdf_only", "surface")
    times: dict[str, list[float]] = {c: [] for c in cols}
    for r in range(repeats):
        t0 = time.perf_counter()
        ndimage.distance_transform_edt(mask, sampling=cfg.resolution)
        t1 = time.perf_counter()
        build_grid(objects, cfg)
        t2 = time.perf_counter()
        reference_build_grid(objects, cfg)
        t3 = time.perf_counter()
        ev, tsdf, surface = variants[r % 2]
        lib = objects.copy()
        lib[k] = ev
        t4 = time.perf_counter()
        builder.build(lib, cfg)
        t5 = time.perf_counter()
        lib[k] = tsdf
        t6 = time.perf_counter()
        builder.build(lib, cfg)
        t7 = time.perf_counter()
        times["edt"].append(t1 - t0)
        times["full"].append(t2 - t1)
        times["reference"].append(t3 - t2)
        times["ev"].append(t5 - t4)
        times["tsdf"].append(t7 - t6)
        for c, variant in (("ev_only", ev), ("tsdf_only", tsdf), ("surface", surface)):
            lib = objects.copy()
            lib[k] = variant
            t0 = time.perf_counter()
            only[c].build(lib, cfg)
            times[c].append(time.perf_counter() - t0)
    e = median(times["edt"])
    table = Table(
        [
            Column("case", 60, align="<"),
            Column("median ms", 10, ".3f"),
            Column("p90 ms", 8, ".3f"),
            Column("p99 ms", 8, ".3f"),
            Column("x EDT", 7, ".2f"),
        ],
        title=f"\nissue 16 figure 4: 10 objects, {ny} x {nx} grid, {repeats} "
        "repetitions side by side",
    )
    names = {
        "edt": "plain distance_transform_edt of the grid (peer)",
        "full": "full build (build_grid)",
        "reference": "full build, plain reference (the code before its fast paths)",
        "ev": "GridBuilder, one object's E[v] changed",
        "tsdf": "GridBuilder, one object's TSDF changed, E[v] back",
        "ev_only": "  ... its E[v] alone (a builder that sees only this change)",
        "tsdf_only": "  ... its TSDF alone, zero-level set kept (likewise)",
        "surface": "  ... its zero-level set (likewise)",
    }
    for c in cols:
        ms = [x * 1e3 for x in times[c]]
        table.row(
            names[c], median(ms), percentile(ms, 90), percentile(ms, 99), median(times[c]) / e
        )
    t_full, t_ev, t_tsdf = median(times["full"]), median(times["ev"]), median(times["tsdf"])
    record("4", t_full / e, f"full build {t_full * 1e3:.2f} ms, EDT {e * 1e3:.2f} ms")
    record(
        "4b",
        max(t_ev, t_tsdf) / e,
        f"E[v] {t_ev / e:.2f}x, TSDF {t_tsdf / e:.2f}x; alone: E[v] "
        f"{median(times['ev_only']) / e:.2f}x, TSDF {median(times['tsdf_only']) / e:.2f}x, "
        f"zero-level set {median(times['surface']) / e:.2f}x",
    )


if __name__ == "__main__":
    main()
