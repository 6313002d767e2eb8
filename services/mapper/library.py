"""The object library: association, per-object TSDFs, POCD consistency, pruning, snapshots.

One call per frame, :meth:`ObjectLibrary.integrate`, does in order:

1. keep the points of each segment within ``depth_range`` of the camera (along its
   optical axis) and recompute its centroid from them; drop segments with fewer than
   ``min_segment_points`` such points (reported);
2. associate segments to objects (Hungarian, :mod:`.association`);
3. for each match: measure Delta (:mod:`.delta`) against the reference layer of the
   object's TSDF (its reconstruction as first seen, see :mod:`.tsdf`); run the POCD
   update (k from class and inlier test, :mod:`.consistency`); fuse the observation
   into the TSDF's live layer (which follows the object, so the map shows where it is
   now also while its consistency falls) and, if it was an inlier, into the reference;
4. spawn a new object with the prior for each unmatched segment;
5. give the forced outlier update to each object that was not associated although enough
   of its surface is visible (in the image, in range, not occluded);
6. remove objects whose E[v] fell below ``theta_stat`` after more than
   ``min_updates_before_pruning`` updates; their next observations spawn new objects.

Pose of an object: ``position`` is the centre of the axis-aligned box of its surface
voxels (world, metres; for a box seen from one side this is the centre of the seen
faces); ``heading`` (radians, in (-pi/2, pi/2]) is the direction of the principal
horizontal axis of its surface voxels, 0 when the footprint has no dominant axis
(eigenvalue ratio below 1.5).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import msgpack
import numpy as np

from schemas.snapshot import (
    SNAPSHOT_FORMAT,
    SNAPSHOT_VERSION,
    SnapshotHeader,
    SnapshotHeaderError,
    header_of,
)

from .association import Candidate, Query, associate
from .config import MapperSettings
from .consistency import GaussBeta, UpdateResult, forced_outlier, measurement_update
from .delta import measure_delta, visible_mask
from .errors import MapperError, SnapshotError
from .observation import F32, F64, B, FrameObservation, Segment
from .tsdf import ObjectTsdf, depth_edges, euclidean_estimate, object_depth_edges

_HEADING_RATIO = 1.5


@dataclass
class MappedObject:
    """One object of the library (world frame, metres, seconds of simulation time)."""

    id: int
    class_name: str
    stationarity: int
    state: GaussBeta
    tsdf: ObjectTsdf
    created: float
    last_seen: float
    n_observations: int = 1
    """Frames in which a segment was associated to it (including the spawning one)."""
    n_updates: int = 0
    """Consistency updates received (measurement and forced)."""
    position: F64 = field(default_factory=lambda: np.zeros(3))
    heading: float = 0.0
    lower: F64 = field(default_factory=lambda: np.zeros(3))
    """Lower corner of the axis-aligned box of the surface voxels."""
    upper: F64 = field(default_factory=lambda: np.zeros(3))
    last_delta: float | None = None

    @property
    def consistency(self) -> float:
        """E[v]."""
        return self.state.expected_v

    def refresh_pose(self, fallback: F64) -> None:
        """Recompute position, heading and extent from the surface voxels."""
        surface = self.tsdf.surface_points(0.5 * self.tsdf.voxel_size)
        if surface.shape[0] == 0:
            surface = self.tsdf.surface_points()
        if surface.shape[0] == 0:
            self.position = np.asarray(fallback, dtype=np.float64).copy()
            self.lower = self.position.copy()
            self.upper = self.position.copy()
            return
        self.lower = surface.min(axis=0)
        self.upper = surface.max(axis=0)
        self.position = 0.5 * (self.lower + self.upper)
        self.heading = principal_heading(surface[:, :2])


def principal_heading(xy: F64) -> float:
    """Angle (rad, (-pi/2, pi/2]) of the major axis of 2D points, 0 if not dominant."""
    if xy.shape[0] < 3:
        return 0.0
    cov = np.cov(xy.T)
    evals, evecs = np.linalg.eigh(cov)
    if evals[1] < _HEADING_RATIO * max(evals[0], 1e-12):
        return 0.0
    vx, vy = evecs[:, 1]
    angle = math.atan2(vy, vx)
    if angle <= -math.pi / 2:
        angle += math.pi
    elif angle > math.pi / 2:
        angle -= math.pi
    return angle


@dataclass(frozen=True)
class MatchReport:
    """An associated segment and the update it caused."""

    object_id: int
    instance_id: int
    delta: float | None
    """Delta in metres; None when nothing could be compared (no update then)."""
    inlier: bool | None
    consistency: float
    """E[v] after the update."""
    fused: bool = True
    """False when the object's grid could not grow to take the observation."""


@dataclass(frozen=True)
class UpdateReport:
    """What one :meth:`ObjectLibrary.integrate` call did."""

    frame_index: int
    matched: tuple[MatchReport, ...]
    spawned: tuple[tuple[int, int], ...]
    """(object_id, instance_id) of new objects."""
    forced: tuple[int, ...]
    """Objects that received the forced outlier update."""
    removed: tuple[int, ...]
    ignored_segments: tuple[tuple[int, str], ...]
    """(instance_id, reason) of segments that were not used."""
    snapshot_due: bool
    """True every ``snapshot_every`` frames: the shell should call ``save_atomic``."""


@dataclass(frozen=True)
class TsdfExport:
    """An object's TSDF in the wire layout (see :mod:`.tsdf`); the arrays are read-only
    and shared by every export while the object's TSDF is unchanged.
    """

    origin: F64
    voxel_size: float
    distance: F32
    weight: F32


@dataclass(frozen=True)
class ObjectExport:
    """One entry of ObjectLibrary/1 ``objects``."""

    id: int
    class_name: str
    stationarity: int
    position: F64
    heading: float
    consistency: float
    mu: float
    sigma: float
    alpha: float
    beta: float
    n_observations: int
    last_seen: float
    tsdf: TsdfExport


@dataclass(frozen=True)
class LoadResult:
    """Outcome of :func:`load_library`."""

    library: ObjectLibrary
    status: Literal["loaded", "missing", "corrupt"]
    reason: str = ""
    moved_to: Path | None = None
    header: SnapshotHeader | None = None
    """The loaded snapshot's header (schemas.snapshot)."""
    saved_settings: dict[str, Any] | None = None
    """The settings of the library that was saved (``MapperSettings`` as JSON data)."""


class ObjectLibrary:
    """The object-level map. Not thread-safe: call from the service's own loop."""

    def __init__(self, settings: MapperSettings | None = None) -> None:
        self.settings = settings or MapperSettings()
        self.objects: dict[int, MappedObject] = {}
        self.next_id = 0
        self.frame_count = 0
        self.stamp = 0.0
        self._edges: tuple[FrameObservation, B] | None = None
        self._export_cache: dict[int, tuple[tuple[ObjectTsdf, int, F32, F32], TsdfExport]] = {}

    # ----------------------------------------------------------------- queries
    def __len__(self) -> int:
        return len(self.objects)

    @property
    def nbytes(self) -> int:
        """Bytes held by all TSDF arrays."""
        return sum(obj.tsdf.nbytes for obj in self.objects.values())

    def export_objects(self) -> list[ObjectExport]:
        """The library in the ObjectLibrary/1 layout, ordered by id."""
        out = []
        for obj in sorted(self.objects.values(), key=lambda o: o.id):
            st = obj.state
            out.append(
                ObjectExport(
                    id=obj.id,
                    class_name=obj.class_name,
                    stationarity=obj.stationarity,
                    position=obj.position.copy(),
                    heading=obj.heading,
                    consistency=st.expected_v,
                    mu=st.mu,
                    sigma=st.sigma,
                    alpha=st.alpha,
                    beta=st.beta,
                    n_observations=obj.n_observations,
                    last_seen=obj.last_seen,
                    tsdf=self._tsdf_export(obj),
                )
            )
        return out

    def _tsdf_export(self, obj: MappedObject) -> TsdfExport:
        """The exported TSDF of ``obj`` (distances: ``euclidean_estimate``), recomputed only
        when its TSDF changed (objects out of view keep theirs, the same arrays).
        """
        t = obj.tsdf
        hit = self._export_cache.get(obj.id)
        if hit is not None:
            (tsdf, version, distance, weight), cached = hit
            if tsdf is t and version == t.version and distance is t.distance and weight is t.weight:
                return cached
        export = TsdfExport(
            t.origin,
            t.voxel_size,
            euclidean_estimate(t.distance, t.weight, t.voxel_size),
            t.weight.copy(),
        )
        for array in (export.origin, export.distance, export.weight):
            array.setflags(write=False)
        self._export_cache = {i: v for i, v in self._export_cache.items() if i in self.objects}
        self._export_cache[obj.id] = ((t, t.version, t.distance, t.weight), export)
        return export

    # ----------------------------------------------------------------- update
    def integrate(self, frame: FrameObservation, stamp: float) -> UpdateReport:
        """Fold one frame into the library (see the module docstring for the steps)."""
        if not math.isfinite(stamp):
            raise MapperError(f"stamp must be finite, got {stamp}")
        cfg = self.settings
        self.frame_count += 1
        self.stamp = float(stamp)

        segments: list[Segment] = []
        ignored: list[tuple[int, str]] = []
        for seg in frame.segments:
            kept = self._in_range(seg, frame)
            if kept.points.shape[0] < cfg.min_segment_points:
                ignored.append(
                    (
                        seg.instance_id,
                        f"{kept.points.shape[0]} points within depth_range "
                        f"< min_segment_points ({cfg.min_segment_points})",
                    )
                )
            else:
                segments.append(kept)

        objects = list(self.objects.values())
        matches = associate(
            [Query(s.class_name, s.centroid) for s in segments],
            [Candidate(o.class_name, o.position, o.lower, o.upper) for o in objects],
            cfg.weight_centroid,
            cfg.weight_semantic,
            cfg.centroid_gate,
            cfg.cutoff_cost,
        )

        matched: list[MatchReport] = []
        seen_ids: set[int] = set()
        used_segments: set[int] = set()
        for si, oi in matches:
            seg, obj = segments[si], objects[oi]
            used_segments.add(si)
            seen_ids.add(obj.id)
            matched.append(self._update_matched(obj, seg, frame, stamp))

        spawned: list[tuple[int, int]] = []
        for si, seg in enumerate(segments):
            if si in used_segments:
                continue
            obj_new = self._spawn(seg, frame, stamp, ignored)
            if obj_new is not None:
                seen_ids.add(obj_new.id)
                spawned.append((obj_new.id, seg.instance_id))

        forced: list[int] = []
        for obj in objects:
            if obj.id in seen_ids or not self._should_have_been_seen(obj, frame):
                continue
            result = forced_outlier(
                obj.state,
                cfg.delta_max,
                cfg.counter_cap,
                cfg.k_semantic,
                cfg.forced_delta,
                cfg.forced_tau,
            )
            obj.state = result.state
            obj.n_updates += 1
            forced.append(obj.id)

        removed = [
            obj.id
            for obj in objects
            if obj.n_updates > cfg.min_updates_before_pruning and obj.consistency < cfg.theta_stat
        ]
        for oid in removed:
            del self.objects[oid]

        return UpdateReport(
            frame_index=self.frame_count,
            matched=tuple(matched),
            spawned=tuple(spawned),
            forced=tuple(forced),
            removed=tuple(removed),
            ignored_segments=tuple(ignored),
            snapshot_due=self.frame_count % cfg.snapshot_every == 0,
        )

    def _in_range(self, seg: Segment, frame: FrameObservation) -> Segment:
        R = frame.T_world_camera[:3, :3]
        t = frame.T_world_camera[:3, 3]
        z = (seg.points.astype(np.float64) - t) @ R[:, 2]
        keep = (z > 0) & (z <= self.settings.depth_range)
        if keep.all():
            return seg
        pts = seg.points[keep]
        centroid = pts.mean(axis=0).astype(np.float64) if pts.shape[0] else seg.centroid
        return Segment(seg.instance_id, seg.class_name, seg.stationarity, pts, centroid)

    def _fuse(
        self,
        tsdf: ObjectTsdf,
        seg: Segment,
        frame: FrameObservation,
        update_reference: bool = True,
    ) -> None:
        if self._edges is None or self._edges[0] is not frame:
            if all(s.instance_id >= 0 for s in frame.segments):
                edges = object_depth_edges(frame.depth, frame.instance)
            else:
                edges = depth_edges(frame.depth, frame.instance)
            self._edges = (frame, edges)
        pad = self.settings.grid_padding
        pts = seg.points.astype(np.float64)
        tsdf.ensure_contains(pts.min(axis=0) - pad, pts.max(axis=0) + pad)
        tsdf.integrate(
            frame.depth,
            frame.instance,
            seg.instance_id,
            frame.camera,
            frame.T_world_camera,
            self.settings.depth_range,
            self._edges[1],
            update_reference,
        )

    def _update_matched(
        self, obj: MappedObject, seg: Segment, frame: FrameObservation, stamp: float
    ) -> MatchReport:
        cfg = self.settings
        meas = measure_delta(
            obj.tsdf,
            seg.points.astype(np.float64),
            frame,
            cfg.delta_max,
            cfg.depth_range,
            cfg.occlusion_margin,
            cfg.max_delta_points,
            cfg.min_delta_points,
            cfg.min_delta_voxels,
        )
        obj.n_observations += 1
        obj.last_seen = float(stamp)
        obj.last_delta = meas.delta
        result: UpdateResult | None = None
        if meas.delta is not None:
            result = measurement_update(
                obj.state,
                meas.delta,
                obj.stationarity,
                cfg.tau,
                cfg.delta_max,
                cfg.counter_cap,
                cfg.k_semantic,
            )
            obj.state = result.state
            obj.n_updates += 1
        fused = True
        try:
            self._fuse(obj.tsdf, seg, frame, result is None or result.inlier)
        except MapperError:
            fused = False  # grid at its size limit: keep the reconstruction as it is
        obj.refresh_pose(seg.centroid)
        return MatchReport(
            object_id=obj.id,
            instance_id=seg.instance_id,
            delta=meas.delta,
            inlier=None if result is None else result.inlier,
            consistency=obj.consistency,
            fused=fused,
        )

    def _spawn(
        self,
        seg: Segment,
        frame: FrameObservation,
        stamp: float,
        ignored: list[tuple[int, str]],
    ) -> MappedObject | None:
        cfg = self.settings
        tsdf = ObjectTsdf(
            cfg.voxel_size,
            cfg.truncation,
            cfg.max_weight,
            cfg.max_voxels_per_object,
            cfg.truncation_behind,
            cfg.freeze_weight,
        )
        try:
            self._fuse(tsdf, seg, frame)
        except MapperError as exc:
            ignored.append((seg.instance_id, str(exc)))
            return None
        if tsdf.surface_index().shape[0] == 0:
            ignored.append((seg.instance_id, "no surface voxel after integration"))
            return None
        prior = cfg.prior
        obj = MappedObject(
            id=self.next_id,
            class_name=seg.class_name,
            stationarity=seg.stationarity,
            state=GaussBeta(prior.mu, prior.sigma**2, prior.alpha, prior.beta),
            tsdf=tsdf,
            created=float(stamp),
            last_seen=float(stamp),
        )
        obj.refresh_pose(seg.centroid)
        self.objects[obj.id] = obj
        self.next_id += 1
        return obj

    def visible_surface(self, obj: MappedObject, frame: FrameObservation) -> tuple[int, int]:
        """(visible, total) surface voxels of ``obj`` in ``frame``."""
        surface = obj.tsdf.surface_points()
        if surface.shape[0] == 0:
            return 0, 0
        vis = visible_mask(
            surface, frame, self.settings.depth_range, self.settings.occlusion_margin
        )
        return int(np.count_nonzero(vis)), int(surface.shape[0])

    def _should_have_been_seen(self, obj: MappedObject, frame: FrameObservation) -> bool:
        n_visible, n_total = self.visible_surface(obj, frame)
        return (
            n_total > 0
            and n_visible >= self.settings.visible_min_voxels
            and n_visible >= self.settings.visible_min_fraction * n_total
        )

    # -------------------------------------------------------------- snapshots
    def frozen_copy(self) -> ObjectLibrary:
        """An independent copy of the library's state (every array copied), which another
        thread may serialise or save while this library goes on integrating.
        """
        other = ObjectLibrary(self.settings)
        other.next_id = self.next_id
        other.frame_count = self.frame_count
        other.stamp = self.stamp
        for oid, obj in self.objects.items():
            other.objects[oid] = dataclasses.replace(
                obj,
                tsdf=obj.tsdf.copy(),
                position=obj.position.copy(),
                lower=obj.lower.copy(),
                upper=obj.upper.copy(),
            )
        return other

    def default_header(self) -> SnapshotHeader:
        """A header saying only what the library knows (no scenario, run or frame_seq)."""
        return SnapshotHeader(
            scenario="",
            run_id="",
            frame_seq=-1,
            stamp=self.stamp,
            frame_count=self.frame_count,
            journal_seq=0,
            objects=len(self.objects),
        )

    def to_snapshot_bytes(self, header: SnapshotHeader | None = None) -> bytes:
        """The whole library as msgpack (format and version tagged, CRC-32 checked), with
        ``header`` (schemas.snapshot: scenario, run, frame; default
        :meth:`default_header`) readable on its own, and the library's settings.
        """
        header = self.default_header() if header is None else header
        payload = {
            "next_id": self.next_id,
            "frame_count": self.frame_count,
            "stamp": self.stamp,
            "settings": self.settings.model_dump(mode="json"),
            "objects": [_object_to_dict(o) for o in self.objects.values()],
        }
        body = msgpack.packb(payload, use_bin_type=True)
        outer = {
            "format": SNAPSHOT_FORMAT,
            "version": SNAPSHOT_VERSION,
            "header": header.model_dump(),
            "crc32": zlib.crc32(body),
            "payload": body,
        }
        data: bytes = msgpack.packb(outer, use_bin_type=True)
        return data

    @classmethod
    def from_snapshot_bytes(
        cls, data: bytes, settings: MapperSettings | None = None
    ) -> ObjectLibrary:
        """Rebuild a library; raises :class:`SnapshotError` naming what is wrong."""
        return cls.load_snapshot(data, settings)[0]

    @classmethod
    def load_snapshot(
        cls, data: bytes, settings: MapperSettings | None = None
    ) -> tuple[ObjectLibrary, SnapshotHeader, dict[str, Any]]:
        """(library, header, saved settings as JSON data) of snapshot bytes; raises
        :class:`SnapshotError` naming what is wrong.
        """
        try:
            header = header_of(data)
        except SnapshotHeaderError as exc:
            raise SnapshotError(str(exc)) from exc
        outer = msgpack.unpackb(data, raw=False)  # valid: header_of parsed it
        body = outer.get("payload")
        if not isinstance(body, bytes) or zlib.crc32(body) != outer.get("crc32"):
            raise SnapshotError("snapshot payload fails its crc32 check")
        try:
            payload = msgpack.unpackb(body, raw=False)
            lib = cls(settings)
            lib.next_id = int(payload["next_id"])
            lib.frame_count = int(payload["frame_count"])
            lib.stamp = float(payload["stamp"])
            saved = payload["settings"]
            if not isinstance(saved, dict):
                raise TypeError("settings is not a map")
            for raw in payload["objects"]:
                obj = _object_from_dict(raw, lib.settings)
                lib.objects[obj.id] = obj
        except SnapshotError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise SnapshotError(f"snapshot payload malformed: {exc!r}") from exc
        if lib.objects and lib.next_id <= max(lib.objects):
            raise SnapshotError("snapshot next_id is not above every object id")
        if lib.frame_count != header.frame_count or len(lib.objects) != header.objects:
            raise SnapshotError("snapshot header does not match its payload")
        return lib, header, saved

    def save_atomic(self, path: Path | str, header: SnapshotHeader | None = None) -> Path:
        """Write the snapshot to ``path`` atomically (temp file in the same dir, fsync,
        rename, fsync of the directory). Returns the path.
        """
        return write_atomic(path, self.to_snapshot_bytes(header))


def write_atomic(path: Path | str, data: bytes) -> Path:
    """``data`` into ``path`` atomically (temp file in the same dir, fsync, rename, fsync
    of the directory): whenever the process dies, ``path`` holds the old or the new bytes.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return path


def load_library(path: Path | str, settings: MapperSettings | None = None) -> LoadResult:
    """Restore a library from ``path``.

    Missing file: an empty library, status "missing". Corrupt file: it is moved aside to
    ``<path>.corrupt-<unix time>`` and an empty library returned with status "corrupt"
    and the reason; it is never loaded.
    """
    path = Path(path)
    if not path.exists():
        return LoadResult(ObjectLibrary(settings), "missing", f"{path} does not exist")
    try:
        library, header, saved = ObjectLibrary.load_snapshot(path.read_bytes(), settings)
    except SnapshotError as exc:
        moved = path.with_name(f"{path.name}.corrupt-{int(time.time())}")
        os.replace(path, moved)
        return LoadResult(ObjectLibrary(settings), "corrupt", str(exc), moved)
    return LoadResult(library, "loaded", header=header, saved_settings=saved)


# ----------------------------------------------------------------- encoding
def encode_array(a: np.ndarray) -> dict[str, Any]:
    """Numpy array as the wire map {dtype, shape, data} (C order)."""
    a = np.ascontiguousarray(a)
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": a.tobytes()}


def decode_array(m: Any, name: str) -> np.ndarray:
    """Inverse of :func:`encode_array`; raises SnapshotError naming ``name``."""
    try:
        dtype = np.dtype(m["dtype"])
        shape = tuple(int(n) for n in m["shape"])
        data = m["data"]
        if not isinstance(data, bytes):
            raise TypeError("data is not bytes")
        arr = np.frombuffer(data, dtype=dtype)
        return arr.reshape(shape).copy()
    except (KeyError, TypeError, ValueError) as exc:
        raise SnapshotError(f"snapshot array {name!r} malformed: {exc}") from exc


def _object_to_dict(obj: MappedObject) -> dict[str, Any]:
    t = obj.tsdf
    return {
        "id": obj.id,
        "class_name": obj.class_name,
        "stationarity": obj.stationarity,
        "state": {
            "mu": obj.state.mu,
            "sigma2": obj.state.sigma2,
            "alpha": obj.state.alpha,
            "beta": obj.state.beta,
        },
        "created": obj.created,
        "last_seen": obj.last_seen,
        "n_observations": obj.n_observations,
        "n_updates": obj.n_updates,
        "heading": obj.heading,
        "position": encode_array(obj.position),
        "lower": encode_array(obj.lower),
        "upper": encode_array(obj.upper),
        "last_delta": obj.last_delta,
        "tsdf": _tsdf_to_dict(t),
    }


def _tsdf_to_dict(t: ObjectTsdf) -> dict[str, Any]:
    return {
        "voxel_size": t.voxel_size,
        "truncation": t.truncation,
        "max_weight": t.max_weight,
        "truncation_behind": t.truncation_behind,
        "freeze_weight": t.freeze_weight,
        "origin_index": encode_array(t.origin_index),
        "distance": encode_array(t.distance),
        "weight": encode_array(t.weight),
        "ref_distance": encode_array(t.ref_distance),
        "ref_weight": encode_array(t.ref_weight),
    }


def _tsdf_from_dict(t: Any, name: str, settings: MapperSettings) -> ObjectTsdf:
    return ObjectTsdf.from_arrays(
        decode_array(t["origin_index"], f"{name}.origin_index"),
        decode_array(t["distance"], f"{name}.distance"),
        decode_array(t["weight"], f"{name}.weight"),
        float(t["voxel_size"]),
        float(t["truncation"]),
        float(t["max_weight"]),
        settings.max_voxels_per_object,
        float(t["truncation_behind"]),
        float(t["freeze_weight"]),
        decode_array(t["ref_distance"], f"{name}.ref_distance"),
        decode_array(t["ref_weight"], f"{name}.ref_weight"),
    )


def _object_from_dict(raw: Any, settings: MapperSettings) -> MappedObject:
    oid = raw["id"]
    tsdf = _tsdf_from_dict(raw["tsdf"], f"objects[{oid}].tsdf", settings)
    st = raw["state"]
    state = GaussBeta(float(st["mu"]), float(st["sigma2"]), float(st["alpha"]), float(st["beta"]))
    if not (state.sigma2 > 0 and state.alpha > 0 and state.beta > 0):
        raise SnapshotError(f"snapshot objects[{oid}].state is not a valid Gauss-Beta state")
    stationarity = int(raw["stationarity"])
    if stationarity not in (0, 1):
        raise SnapshotError(f"snapshot objects[{oid}].stationarity is {stationarity}")
    last_delta = raw["last_delta"]
    return MappedObject(
        id=int(oid),
        class_name=str(raw["class_name"]),
        stationarity=stationarity,
        state=state,
        tsdf=tsdf,
        created=float(raw["created"]),
        last_seen=float(raw["last_seen"]),
        n_observations=int(raw["n_observations"]),
        n_updates=int(raw["n_updates"]),
        position=decode_array(raw["position"], f"objects[{oid}].position").astype(np.float64),
        heading=float(raw["heading"]),
        lower=decode_array(raw["lower"], f"objects[{oid}].lower").astype(np.float64),
        upper=decode_array(raw["upper"], f"objects[{oid}].upper").astype(np.float64),
        last_delta=None if last_delta is None else float(last_delta),
    )
