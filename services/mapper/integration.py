"""The object map's integration: association, per-object TSDFs, POCD consistency, pruning.

One call per frame, :meth:`ObjectMap.integrate`, does in order:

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
from dataclasses import dataclass, field

import numpy as np

from services.foundation.arrays import BoolArray, FloatArray

from .association import Candidate, Query, associate
from .config import MapperSettings
from .consistency import GaussBeta, UpdateResult, forced_outlier, measurement_update
from .delta import measure_delta, visible_mask
from .edges import depth_edges, object_depth_edges
from .errors import MapperError
from .fusion import TsdfVolume
from .observation import FrameObservation, Segment

_HEADING_RATIO = 1.5


@dataclass
class TrackedObject:
    """One object of the library (world frame, metres, seconds of simulation time)."""

    id: int
    class_name: str
    stationarity: int
    state: GaussBeta
    tsdf: TsdfVolume
    created: float
    last_seen: float
    n_observations: int = 1
    """Frames in which a segment was associated to it (including the spawning one)."""
    n_updates: int = 0
    """Consistency updates received (measurement and forced)."""
    position: FloatArray = field(default_factory=lambda: np.zeros(3))
    heading: float = 0.0
    lower: FloatArray = field(default_factory=lambda: np.zeros(3))
    """Lower corner of the axis-aligned box of the surface voxels."""
    upper: FloatArray = field(default_factory=lambda: np.zeros(3))
    last_delta: float | None = None

    @property
    def consistency(self) -> float:
        """E[v]."""
        return self.state.expected_v

    def refresh_pose(self, fallback: FloatArray) -> None:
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


def principal_heading(xy: FloatArray) -> float:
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
    """What one :meth:`ObjectMap.integrate` call did."""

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
    """True every ``snapshot_every`` frames: the shell should write a snapshot."""


class ObjectMap:
    """The object-level map. Not thread-safe: call from the service's own loop."""

    def __init__(self, settings: MapperSettings | None = None) -> None:
        self.settings = settings or MapperSettings()
        self.objects: dict[int, TrackedObject] = {}
        self.next_id = 0
        self.frame_count = 0
        self.stamp = 0.0
        self._edges: tuple[FrameObservation, BoolArray] | None = None

    # ----------------------------------------------------------------- queries
    def __len__(self) -> int:
        return len(self.objects)

    @property
    def nbytes(self) -> int:
        """Bytes held by all TSDF arrays."""
        return sum(obj.tsdf.nbytes for obj in self.objects.values())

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
            result = forced_outlier(obj.state, cfg)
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
        tsdf: TsdfVolume,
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
            frame, seg.instance_id, self.settings.depth_range, self._edges[1], update_reference
        )

    def _update_matched(
        self, obj: TrackedObject, seg: Segment, frame: FrameObservation, stamp: float
    ) -> MatchReport:
        cfg = self.settings
        meas = measure_delta(obj.tsdf, seg.points.astype(np.float64), frame, cfg)
        obj.n_observations += 1
        obj.last_seen = float(stamp)
        obj.last_delta = meas.delta
        result: UpdateResult | None = None
        if meas.delta is not None:
            result = measurement_update(obj.state, meas.delta, obj.stationarity, cfg)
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
    ) -> TrackedObject | None:
        cfg = self.settings
        tsdf = TsdfVolume(cfg.tsdf)
        try:
            self._fuse(tsdf, seg, frame)
        except MapperError as exc:
            ignored.append((seg.instance_id, str(exc)))
            return None
        if tsdf.surface_index().shape[0] == 0:
            ignored.append((seg.instance_id, "no surface voxel after integration"))
            return None
        prior = cfg.prior
        obj = TrackedObject(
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

    def visible_surface(self, obj: TrackedObject, frame: FrameObservation) -> tuple[int, int]:
        """(visible, total) surface voxels of ``obj`` in ``frame``."""
        surface = obj.tsdf.surface_points()
        if surface.shape[0] == 0:
            return 0, 0
        vis = visible_mask(
            surface, frame, self.settings.depth_range, self.settings.occlusion_margin
        )
        return int(np.count_nonzero(vis)), int(surface.shape[0])

    def _should_have_been_seen(self, obj: TrackedObject, frame: FrameObservation) -> bool:
        n_visible, n_total = self.visible_surface(obj, frame)
        return (
            n_total > 0
            and n_visible >= self.settings.visible_min_voxels
            and n_visible >= self.settings.visible_min_fraction * n_total
        )

    # -------------------------------------------------------------- copies
    def frozen_copy(self) -> ObjectMap:
        """An independent copy of the map (every array copied).

        Another thread may serialise or save while this library goes on integrating.
        """
        other = ObjectMap(self.settings)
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
