"""Mapper speed and memory: library update per frame, library bytes, TSDF integration.

Run: ``python -m benchmarks.bench_mapper [--frames N] [--repeats N]``.

Scene: a 6 m x 5 m room (4 walls) with 6 drawers (3 likely-static, 3 likely-dynamic),
10 objects in all, rendered at 320x240 (70 deg horizontal field of view, depth noise
0.01 m per metre) from a camera 0.6 m high that walks a loop around the room looking
inward. The frames are rendered once, then fed through ``ObjectMap.integrate``
twice: the first pass builds the library, the second (timed) pass is the steady state
(every object mapped; association, Delta, POCD update, TSDF fusion, forced-outlier
visibility checks), then ``MapExporter.message`` as the node publishes it every frame (the
Euclidean distances and wire TSDFs of the objects whose TSDF changed). Target: median
under 30 ms per
frame.

TSDF integration peer: Open3D's TSDF volume needs heavy extra dependencies (its wheel is
about 300 MB unpacked and imports dash, plotly and libusb), so the peer is a plain
reference integrator: the textbook per-voxel projection over an explicit (N, 3) array of
voxel centres (meshgrid, matrix product, projection, gather, weighted update), vectorised
with numpy but without the separable-coordinate and frustum-culling shortcuts of
``TsdfVolume.integrate``. Both run the same update rule (including the depth-edge rule)
on the same grids and frames, with the frame's edge mask computed once beforehand; the
table gives the largest difference of their results, as a correctness check.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import numpy.typing as npt

from benchmarks.common import Column, Table, median, percentile
from services.foundation.camera import PinholeCamera
from services.mapper.config import MapperSettings
from services.mapper.edges import depth_edges, object_depth_edges
from services.mapper.euclidean import euclidean_estimate, euclidean_estimate_scipy
from services.mapper.export import MapExporter
from services.mapper.fusion import TsdfVolume
from services.mapper.integration import ObjectMap
from services.mapper.observation import FrameObservation
from services.mapper.persistence import snapshot_bytes
from tests.mapper.mapper_scene import Box, camera, drawer, look_at, render


def room() -> list[Box]:
    """4 walls and 6 drawers: 10 objects."""
    walls = [
        Box(1, "wall", 1, (0.0, 2.55, 0.5), (6.2, 0.1, 1.0)),
        Box(2, "wall", 1, (0.0, -2.55, 0.5), (6.2, 0.1, 1.0)),
        Box(3, "wall", 1, (3.05, 0.0, 0.5), (0.1, 5.0, 1.0)),
        Box(4, "wall", 1, (-3.05, 0.0, 0.5), (0.1, 5.0, 1.0)),
    ]
    spots = [(-1.5, 1.2), (0.0, 1.4), (1.5, 1.2), (-1.5, -1.2), (0.0, -1.4), (1.5, -1.2)]
    drawers = [
        drawer(10 + i, x, y, stationarity=i % 2, size=(0.5, 0.5, 0.75))
        for i, (x, y) in enumerate(spots)
    ]
    return walls + drawers


CAMERA = camera(320, 240, 70.0)
"""the camera of the mapper benches' walk round the room: 320x240, 70 degrees wide"""


def room_parser(doc: str, passes: str) -> argparse.ArgumentParser:
    """The mapper benches' command line: ``--frames`` of the walk round the room and
    ``--<passes>``, how many timed passes over them."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument(f"--{passes}", type=int, default=3, help="timed passes over the frames")
    return parser


def frames(n: int, cam: PinholeCamera = CAMERA) -> list[FrameObservation]:
    """A walk around an ellipse inside the room, looking at the centre-ish."""
    boxes = room()
    out = []
    for i in range(n):
        a = 2 * np.pi * i / n
        eye = (2.0 * np.cos(a), 0.3 * np.sin(a), 0.6)
        target = (-2.0 * np.cos(a + 0.6), 1.5 * np.sin(a + 1.2), 0.4)
        out.append(render(boxes, look_at(eye, target), cam, seed=i))
    return out


def naive_integrate(
    tsdf: TsdfVolume,
    frame: FrameObservation,
    instance_id: int,
    depth_range: float,
    edges: npt.NDArray[np.bool_],
) -> None:
    """Reference projective integration over every voxel centre (same update rule and
    arguments as ``TsdfVolume.integrate``)."""
    cam = frame.camera
    nx, ny, nz = tsdf.shape
    ii, jj, kk = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    centres = tsdf.origin + tsdf.voxel_size * np.stack([ii, jj, kk], -1).reshape(-1, 3)
    R, t = frame.T_world_camera[:3, :3], frame.T_world_camera[:3, 3]
    p_c = (centres - t) @ R
    z = p_c[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        col = np.rint(cam.fx * p_c[:, 0] / z + cam.cx)
        row = np.rint(cam.fy * p_c[:, 1] / z + cam.cy)
    ok = (z > 1e-3) & (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
    ci = np.where(ok, col, 0).astype(np.int64)
    ri = np.where(ok, row, 0).astype(np.int64)
    d = frame.depth[ri, ci].astype(np.float64)
    own = frame.instance[ri, ci] == instance_id
    sdf = np.minimum(d, depth_range) - z
    trunc = tsdf.truncation
    behind = np.where(edges[ri, ci], 0.0, -tsdf.truncation_behind)
    surface = (d <= depth_range) & own & (sdf >= behind)
    upd = ok & (d > 0) & (surface | (sdf > trunc))
    dist = tsdf.distance.reshape(-1)
    wgt = tsdf.weight.reshape(-1)
    w_old = wgt[upd].astype(np.float64)
    val = np.clip(sdf[upd], -trunc, trunc)
    dist[upd] = ((dist[upd] * w_old + val) / (w_old + 1.0)).astype(np.float32)
    wgt[upd] = np.minimum(w_old + 1.0, tsdf.max_weight).astype(np.float32)


def versus(peer: str, agreement: Column) -> Table:
    """A markdown table of one row per object grid: our median time and ``peer``'s (ms),
    their ratio measured in the same run, and how far the two results agree."""
    times = [Column(name, fmt=".2f") for name in ("ours ms", f"{peer} ms", f"{peer} / ours")]
    return Table([Column("object"), Column("grid"), *times, agreement], style="markdown")


def main() -> None:
    args = room_parser(__doc__, "repeats").parse_args()
    cam = CAMERA
    settings = MapperSettings()
    seq = frames(args.frames, cam)
    lib = ObjectMap(settings)
    exporter = MapExporter()
    for i, frame in enumerate(seq):
        lib.integrate(frame, 0.1 * i)
    n_objects = len(lib)
    times: list[float] = []
    exports: list[float] = []
    segs: list[int] = []
    for rep in range(args.repeats):
        for i, frame in enumerate(seq):
            t0 = time.perf_counter()
            lib.integrate(frame, 0.1 * (i + (rep + 1) * len(seq)))
            t1 = time.perf_counter()
            exporter.message(lib, 0.0, i)  # what the node publishes every frame
            times.append((t1 - t0) * 1e3)
            exports.append((time.perf_counter() - t1) * 1e3)
            segs.append(len(frame.segments))
    voxels = sum(int(np.prod(o.tsdf.shape)) for o in lib.objects.values())

    print("## mapper update (320x240, 10-object room)")
    print()
    one = ".1f"
    table = Table(
        [
            Column("objects mapped"),
            Column("segments/frame", fmt=one),
            Column("median ms", fmt=one),
            Column("p90 ms", fmt=one),
            Column("max ms", fmt=one),
            Column("target"),
        ],
        style="markdown",
    )
    total = [a + b for a, b in zip(times, exports, strict=True)]
    for label, segments, xs, target in (
        (f"{n_objects} (now {len(lib)})", statistics.mean(segs), times, "< 30 ms"),
        ("export (ObjectLibrary/2, wire TSDFs kept per unchanged object)", None, exports, ""),
        ("integrate + export (one frame of the node)", None, total, "< 30 ms"),
    ):
        table.row(label, segments, median(xs), percentile(xs, 90), max(xs), target)
    print()
    print("## library memory")
    print()
    snap = len(snapshot_bytes(lib))
    Table(
        [
            Column("voxels", fmt=","),
            Column("TSDF bytes (live + reference layers)", fmt=","),
            Column("snapshot bytes", fmt=","),
        ],
        style="markdown",
    ).row(voxels, lib.nbytes, snap)
    print()

    # TSDF integration vs the reference integrator: every (object, frame) pair of the room
    print("## TSDF integration vs plain reference integrator (same grids, same frames)")
    print()
    table = versus("reference", Column("max |diff| m", fmt=".1e"))
    boxes = {b.instance_id: b for b in room()}
    edge_ms: list[float] = []
    object_edge_ms: list[float] = []
    edges_of = {}
    for frame in seq:
        t0 = time.perf_counter()
        edges_of[id(frame)] = depth_edges(frame.depth, frame.instance)
        t1 = time.perf_counter()
        object_depth_edges(frame.depth, frame.instance)
        edge_ms.append((t1 - t0) * 1e3)
        object_edge_ms.append((time.perf_counter() - t1) * 1e3)
    for obj in sorted(lib.objects.values(), key=lambda o: int(np.prod(o.tsdf.shape))):
        if obj.class_name != "wall" and obj.id % 2:
            continue  # half of the drawers are enough
        inst = min(
            boxes.values(), key=lambda b: float(np.linalg.norm(np.array(b.center) - obj.position))
        ).instance_id
        ours_t: list[float] = []
        ref_t: list[float] = []
        worst = 0.0
        for frame in seq[:: max(1, len(seq) // 10)]:
            a = obj.tsdf.copy()
            b = a.copy()
            edges = edges_of[id(frame)]
            t0 = time.perf_counter()
            a.integrate(frame, inst, 3.0, edges)
            t1 = time.perf_counter()
            naive_integrate(b, frame, inst, 3.0, edges)
            t2 = time.perf_counter()
            ours_t.append((t1 - t0) * 1e3)
            ref_t.append((t2 - t1) * 1e3)
            worst = max(worst, float(np.max(np.abs(a.distance - b.distance))))
        mo, mr = median(ours_t), median(ref_t)
        nx, ny, nz = obj.tsdf.shape
        table.row(f"{obj.class_name} #{obj.id}", f"{nx}x{ny}x{nz}", mo, mr, mr / mo, worst)
    print()
    print(
        f"Depth-edge mask (once per frame, shared by all objects, not in the rows above): "
        f"median {median(edge_ms):.2f} ms on the whole image, "
        f"{median(object_edge_ms):.2f} ms on the objects' bounding box (what the "
        f"library computes)."
    )
    print()

    # the exported Euclidean distances: bounded EDT vs scipy's EDT over the whole grid
    print("## Euclidean export: bounded EDT vs scipy's whole-grid EDT (same grids)")
    print()
    table = versus("scipy", Column("identical"))
    for obj in sorted(lib.objects.values(), key=lambda o: int(np.prod(o.tsdf.shape))):
        t = obj.tsdf
        ours_t, ref_t = [], []
        for _ in range(5):
            t0 = time.perf_counter()
            ours = euclidean_estimate(t.distance, t.weight, t.voxel_size)
            t1 = time.perf_counter()
            ref = euclidean_estimate_scipy(t.distance, t.weight, t.voxel_size)
            ours_t.append((t1 - t0) * 1e3)
            ref_t.append((time.perf_counter() - t1) * 1e3)
        mo, mr = median(ours_t), median(ref_t)
        nx, ny, nz = t.shape
        table.row(
            f"{obj.class_name} #{obj.id}",
            f"{nx}x{ny}x{nz}",
            mo,
            mr,
            mr / mo,
            ours.tobytes() == ref.tobytes(),
        )


if __name__ == "__main__":
    main()
