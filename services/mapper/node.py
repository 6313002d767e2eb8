"""The mapper's bus shell: Observations/1 in, ObjectLibrary/1 out, snapshots, live settings.

Inputs: ``perception/observations`` (a bounded FIFO, ``observation_queue`` long, so that
in lockstep every frame is integrated, in order; in realtime a loop that falls behind
drops the oldest, counted in ``observations_dropped``) and ``settings/mapper``
(SettingsUpdate/1, a FIFO: every update is applied or rejected on its own, before the
next observation). Output: ``mapper/objects``, one library per observation, integrated
or rejected, with the observation's ``stamp`` and ``frame_seq`` (the CBF and then the
controller wait for the data of frame n, so no frame goes unanswered). The objects are
the core's :meth:`ObjectLibrary.export_objects`, ordered by id.

Rejected observation (the conversion to the core's :class:`FrameObservation` raises
:class:`ObservationError`: a ``T_world_camera`` that is not a rigid transform, duplicate
segment ids, ...): counted in ``observations_rejected``, the reason logged once and kept
in ``last_error``, the state becomes ``degraded``, the library is not changed and is
published as it is for that frame, its ``map_stamp`` still that of the newest observation
integrated (so a reader sees the map is not being updated, and the controller stops once
it is older than its ``grid_timeout``). The next integrated observation returns the state to
``running``. Segments the core ignores (too few points within ``depth_range``) are
counted in ``segments_ignored``; that is not an error.

Persistence: on start the library is restored from ``snapshot_path``
(:func:`load_library`): ``loaded`` logs how many objects came back and counts
``snapshot_restored``, then the restored library is published once (``frame_seq`` -1,
``stamp`` of the snapshot) so that readers see the map before the next frame;
``corrupt`` logs an error naming where the file was moved and counts
``snapshot_corrupt``; ``missing`` starts empty; a snapshot that cannot even be read or
moved aside (an OS error) counts ``snapshot_unreadable``. Either failure starts empty.
A snapshot is written atomically (:meth:`ObjectLibrary.save_atomic`) after publishing a
frame whose report says ``snapshot_due`` (every ``snapshot_every`` integrated frames),
and on shutdown if anything was integrated since the last write; counted in
``snapshots_written``. The loop only takes a copy of the library
(:meth:`ObjectLibrary.frozen_copy`, a memory copy of its arrays); a thread of its own
(:class:`SnapshotWriter`) serialises and writes it, so the loop never waits on the disk,
and the file always holds the latest complete snapshot written. Shutdown waits for the
writer. A failed write (read-only directory, full disk) is counted in
``snapshot_failed``, logged, kept in ``last_error`` and makes the state ``degraded``
until a write succeeds; it never stops the service.

Live settings (SettingsUpdate with ``service == "mapper"``; dotted keys as ``--set``),
all or nothing, re-validated strictly as a whole :class:`MapperSettings`. Only the keys
of :data:`LIVE_KEYS` may change at runtime: the consistency filter (``tau``,
``delta_max``, ``theta_stat``, ``min_updates_before_pruning``, ``prior.*`` (applies to
objects spawned afterwards), ``counter_cap``, ``k_semantic``, ``forced_delta``,
``forced_tau``), the forced-outlier visibility test (``visible_min_fraction``,
``visible_min_voxels``, ``occlusion_margin``) and the association (``weight_centroid``,
``weight_semantic``, ``centroid_gate``, ``cutoff_cost``). They are read afresh on every
frame and change no stored state. Everything else (TSDF geometry: voxel size,
truncation, ...; depth range and segment thresholds, whose change would make Delta
incomparable with the reconstructions already stored; snapshot and queue settings) needs
a restart; an update touching it is rejected naming the key. Counted:
``settings_applied``, ``settings_rejected``.

Other counters: ``frames_integrated``, ``libraries_published``, ``objects`` (gauge: the
library's size), ``objects_spawned``, ``objects_removed``, ``forced_outliers``,
``update_us_last`` (gauge: one ``integrate`` call, microseconds). An unexpected
exception is counted (``errors``, ``last_error``) and the loop goes on; if it happened
while handling an observation, the library is still published for that frame.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from schemas.messages import (
    GaussBetaState,
    MappedObject,
    ObjectLibrary,
    Observations,
    SettingsUpdate,
    Tsdf,
)
from services.bus import Bus, Queue
from services.mapper.config import MapperSettings
from services.mapper.errors import MapperError
from services.mapper.library import LoadResult, ObjectExport, TsdfExport, load_library
from services.mapper.library import ObjectLibrary as Library
from services.mapper.observation import CameraIntrinsics, FrameObservation, Segment
from services.runtime import SettingsError, updated_settings

log = logging.getLogger("semnav.mapper")

POLL_S = 0.1
"""s: longest wait of the loop between looks at the stop event."""
MAX_LOGGED_REASONS = 100
"""Distinct rejection reasons logged before they are only counted."""
LIVE_KEYS = frozenset(
    {
        # consistency filter
        "tau",
        "delta_max",
        "theta_stat",
        "min_updates_before_pruning",
        "prior",
        "counter_cap",
        "k_semantic",
        "forced_delta",
        "forced_tau",
        # forced-outlier visibility
        "visible_min_fraction",
        "visible_min_voxels",
        "occlusion_margin",
        # association
        "weight_centroid",
        "weight_semantic",
        "centroid_gate",
        "cutoff_cost",
    }
)
"""Top-level settings a SettingsUpdate may change at runtime (``prior`` with its sub-keys)."""


def frame_observation(msg: Observations) -> FrameObservation:
    """The core's view of an Observations/1 message; raises ObservationError if malformed.

    Arrays are shared with the message, not copied (the core does not write to them).
    """
    cam = msg.camera
    intrinsics = CameraIntrinsics(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)
    segments = tuple(
        Segment(
            instance_id=s.instance_id,
            class_name=s.class_name,
            stationarity=s.stationarity,
            points=s.points,
            centroid=np.asarray(s.centroid, dtype=np.float64),
        )
        for s in msg.segments
    )
    return FrameObservation(
        camera=intrinsics,
        T_world_camera=cam.T_world_camera,
        depth=msg.depth,
        instance=msg.instance,
        segments=segments,
    )


def wire_tsdf(t: TsdfExport) -> Tsdf:
    """The wire form of an exported TSDF (arrays shared, not copied; validated here)."""
    return Tsdf(
        origin=[float(v) for v in t.origin],
        voxel_size=float(t.voxel_size),
        distance=np.ascontiguousarray(t.distance, dtype=np.float32),
        weight=np.ascontiguousarray(t.weight, dtype=np.float32),
    )


class WireTsdfCache:
    """Wire TSDFs by object id, reused while the library exports the same TsdfExport (its
    arrays are read-only and unchanged), so an unchanged grid is not validated again."""

    def __init__(self) -> None:
        self._by_id: dict[int, tuple[TsdfExport, Tsdf]] = {}

    def get(self, object_id: int, t: TsdfExport) -> Tsdf:
        hit = self._by_id.get(object_id)
        if hit is not None and hit[0] is t:
            return hit[1]
        wire = wire_tsdf(t)
        self._by_id[object_id] = (t, wire)
        return wire

    def keep_only(self, object_ids: set[int]) -> None:
        """Forget the objects that are gone."""
        for oid in [i for i in self._by_id if i not in object_ids]:
            del self._by_id[oid]


def mapped_object(e: ObjectExport, tsdf: Tsdf | None = None) -> MappedObject:
    """The wire form of one exported object (arrays shared, not copied); ``tsdf``: its
    wire TSDF if already built (see :class:`WireTsdfCache`)."""
    return MappedObject(
        id=e.id,
        class_name=e.class_name,
        stationarity=1 if e.stationarity else 0,
        position=[float(v) for v in e.position],
        heading=float(e.heading),
        consistency=float(e.consistency),
        state=GaussBetaState(
            mu=float(e.mu), sigma=float(e.sigma), alpha=float(e.alpha), beta=float(e.beta)
        ),
        n_observations=int(e.n_observations),
        last_seen=float(e.last_seen),
        tsdf=wire_tsdf(e.tsdf) if tsdf is None else tsdf,
    )


def library_message(
    library: Library, stamp: float, frame_seq: int, cache: WireTsdfCache | None = None,
    map_stamp: float | None = None,
) -> ObjectLibrary:
    """ObjectLibrary/1 of the library's current state (header seq etc. left to the
    publisher); with ``cache``, unchanged TSDFs reuse their wire form; ``map_stamp``: sim
    time of the newest observation integrated (None: none yet)."""
    exports = library.export_objects()
    if cache is not None:
        cache.keep_only({e.id for e in exports})
    return ObjectLibrary(
        stamp=float(stamp),
        frame_seq=frame_seq,
        map_stamp=map_stamp,
        objects=[
            mapped_object(e, None if cache is None else cache.get(e.id, e.tsdf))
            for e in exports
        ],
    )


SnapshotDone = Callable[[str, Path, Library, "Exception | None"], None]
"""(why, path, the library saved, the error or None), called after each write."""


class SnapshotWriter:
    """Writes library snapshots from a thread of its own, so the loop never waits on the
    disk.

    :meth:`submit` hands over a library that nothing else changes any more
    (:meth:`ObjectLibrary.frozen_copy`). A snapshot still waiting when a newer one comes is
    replaced by it (the newer holds everything the older does). Each write is
    :meth:`ObjectLibrary.save_atomic` (temp file, fsync, rename, fsync of the directory),
    so the file on disk is always the latest complete snapshot written, whenever the
    process dies. The thread starts with the first submission.
    """

    def __init__(self, on_done: SnapshotDone) -> None:
        self._on_done = on_done
        self._cond = threading.Condition()
        self._pending: tuple[str, Path, Library] | None = None
        self._busy = False
        self._closed = False
        """Tells the running thread to stop; close() clears it once the thread is gone."""
        self._thread: threading.Thread | None = None

    def submit(self, why: str, path: Path, library: Library) -> None:
        with self._cond:
            self._pending = (why, path, library)
            if self._thread is None:
                self._thread = threading.Thread(
                    target=self._run, name="mapper-snapshot", daemon=True
                )
                self._thread.start()
            self._cond.notify_all()

    def flush(self, timeout: float | None = None) -> bool:
        """Wait until everything submitted is written (or failed); False on timeout."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._pending is None and not self._busy, timeout
            )

    def close(self) -> None:
        """Write what is pending, then stop the thread (a later submission starts another)."""
        self.flush()
        with self._cond:
            thread, self._thread = self._thread, None
            self._closed = True
            self._cond.notify_all()
        if thread is not None:
            thread.join()
        with self._cond:
            self._closed = False

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._pending is not None or self._closed)
                if self._pending is None:
                    return
                why, path, library = self._pending
                self._pending = None
                self._busy = True
            error: Exception | None = None
            try:
                library.save_atomic(path)
            except Exception as exc:  # reported to the node, which counts it
                error = exc
            try:
                self._on_done(why, path, library, error)
            except Exception:  # a reporting bug must not stop later snapshots
                log.exception("snapshot report failed")
            with self._cond:
                self._busy = False
                self._cond.notify_all()


class MapperNode:
    """Owns the subscriptions, the library and its persistence; ``run`` is the loop."""

    def __init__(self, bus: Bus, settings: MapperSettings) -> None:
        self.bus = bus
        self.settings = settings
        self.observations: Queue[Observations] = bus.queue(
            "perception/observations", Observations, maxlen=settings.observation_queue
        )
        self.updates: Queue[SettingsUpdate] = bus.queue(
            f"settings/{bus.service}", SettingsUpdate, maxlen=64
        )
        self.pub = bus.publisher("mapper/objects", ObjectLibrary)
        self.library = Library(settings)
        self._saved_frames = 0
        """``library.frame_count`` at start or at the last snapshot written."""
        self._dropped_seen = 0
        self._rejected_last = False
        self.map_stamp: float | None = None
        """Sim time of the newest observation integrated (or of the restored snapshot):
        what the published library's ``map_stamp`` says (not advanced by a rejection)."""
        self._save_failed = False
        self._logged: set[str] = set()
        self._state_lock = threading.Lock()
        self._wire = WireTsdfCache()
        self._writer = SnapshotWriter(self._snapshot_done)

    # -- persistence --------------------------------------------------------------------
    def restore(self) -> LoadResult | None:
        """Load the snapshot at ``snapshot_path``; never raises. None on an OS error."""
        path = self.settings.snapshot_path
        try:
            result = load_library(path, self.settings)
        except OSError as exc:
            self.bus.status.count("snapshot_unreadable")
            self.bus.status.last_error = f"snapshot {path} unreadable: {exc}"[:500]
            log.error("snapshot %s cannot be read or set aside (%s); starting empty", path, exc)
            return None
        self.library = result.library
        self._saved_frames = self.library.frame_count
        if result.status == "loaded":
            self.map_stamp = self.library.stamp
            self.bus.status.count("snapshot_restored")
            log.info(
                "restored %d objects from %s (frame %d, stamp %.2f s)",
                len(self.library), path, self.library.frame_count, self.library.stamp,
            )
        elif result.status == "corrupt":
            self.bus.status.count("snapshot_corrupt")
            self.bus.status.last_error = (
                f"snapshot {path} corrupt ({result.reason}); moved to {result.moved_to}"
            )[:500]
            log.error(
                "snapshot %s is corrupt (%s); moved it to %s and starting empty",
                path, result.reason, result.moved_to,
            )
        else:
            log.info("no snapshot at %s; starting empty", path)
        self.bus.status.set("objects", len(self.library))
        return result

    def save(self, why: str) -> None:
        """Hand a copy of the library to the snapshot writer; returns without waiting for
        the disk. The outcome is counted and logged when the write is done; a failure is
        never raised."""
        self._writer.submit(why, self.settings.snapshot_path, self.library.frozen_copy())

    def _snapshot_done(self, why: str, path: Path, saved: Library, error: Exception | None) -> None:
        """Called by the writer thread after each write."""
        if error is not None:  # OSError mostly; whatever it is, the map keeps running
            self.bus.status.count("snapshot_failed")
            text = f"snapshot ({why}) to {path} failed: {type(error).__name__}: {error}"
            self.bus.status.last_error = text[:500]
            self._log_once(logging.ERROR, text)
            self._save_failed = True
        else:
            self._saved_frames = saved.frame_count
            self._save_failed = False
            self.bus.status.count("snapshots_written")
            log.debug("snapshot (%s) written to %s: %d objects", why, path, len(saved))
        self._update_state()

    # -- inputs -------------------------------------------------------------------------
    def handle_observation(self, msg: Observations) -> None:
        """Integrate one observation (or reject it), then publish the library for its frame."""
        report = None
        try:
            frame = frame_observation(msg)
            t0 = time.perf_counter_ns()
            report = self.library.integrate(frame, msg.stamp)
            self.bus.status.set("update_us_last", (time.perf_counter_ns() - t0) // 1000)
        except MapperError as exc:
            self.bus.status.count("observations_rejected")
            text = f"observation frame_seq {msg.frame_seq} rejected: {exc}"
            self.bus.status.last_error = text[:500]
            self._log_once(logging.WARNING, f"observation rejected: {exc}")
            self._rejected_last = True
        except Exception as exc:  # a core bug must not stall the lockstep loop
            self.bus.status.error("integrate", exc)
            self._rejected_last = True
        else:
            self._rejected_last = False
            self.map_stamp = float(msg.stamp)
            s = self.bus.status
            s.count("frames_integrated")
            s.count("objects_spawned", len(report.spawned))
            s.count("objects_removed", len(report.removed))
            s.count("forced_outliers", len(report.forced))
            s.count("segments_ignored", len(report.ignored_segments))
            for oid in report.removed:
                log.info("object %d removed (E[v] below theta_stat)", oid)
        self._update_state()
        self.bus.status.set("objects", len(self.library))
        self.publish(msg.stamp, msg.frame_seq)
        if report is not None and report.snapshot_due:
            self.save("periodic")

    def publish(self, stamp: float, frame_seq: int) -> ObjectLibrary:
        sent = self.pub.put(library_message(self.library, stamp, frame_seq, self._wire,
                                            self.map_stamp))
        self.bus.status.count("libraries_published")
        self.bus.status.tick()
        return sent

    def apply_settings(self, update: SettingsUpdate) -> bool:
        """Apply one update all or nothing; True if applied."""
        try:
            if update.service != self.bus.service:
                raise SettingsError(
                    f"service: update is for {update.service!r}, this is {self.bus.service!r}"
                )
            new = updated_settings(self.settings, dict(update.values), LIVE_KEYS)
        except SettingsError as exc:
            self.bus.status.count("settings_rejected")
            reason = str(exc)
            self.bus.status.last_error = f"settings {dict(update.values)} rejected: {reason}"[:500]
            log.warning("settings %s rejected: %s", dict(update.values), reason)
            return False
        old = self.settings.model_dump()
        changed = {k: v for k, v in new.model_dump().items() if old[k] != v}
        self.settings = new
        self.library.settings = new
        self.bus.status.count("settings_applied")
        log.info("settings applied: %s", changed or "no change")
        return True

    def _update_state(self) -> None:
        with self._state_lock:  # the loop and the snapshot writer both call this
            self.bus.status.state = (
                "degraded" if self._rejected_last or self._save_failed else "running"
            )

    def _log_once(self, level: int, text: str) -> None:
        with self._state_lock:
            if text in self._logged or len(self._logged) >= MAX_LOGGED_REASONS:
                return
            self._logged.add(text)
        log.log(level, "%s (further occurrences are only counted)", text)

    # -- loop ---------------------------------------------------------------------------
    def step(self) -> None:
        """Handle everything that arrived: before each observation, the settings updates."""
        while True:
            for update in self.updates.drain():
                self.apply_settings(update)
            dropped = self.observations.dropped
            if dropped != self._dropped_seen:
                self.bus.status.count("observations_dropped", dropped - self._dropped_seen)
                self._dropped_seen = dropped
            msg = self.observations.take()
            if msg is None:
                return
            self.handle_observation(msg)

    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set, then write the snapshot if anything is new."""
        while not stop.is_set():
            self.bus.wait(POLL_S)
            if stop.is_set():
                break
            try:
                self.step()
            except Exception as exc:  # keep the service up; the error is counted
                self.bus.status.error("step", exc)
        self.shutdown()

    def shutdown(self) -> None:
        """The snapshot on stop: after the writer has finished what it was given, written
        (and waited for) if frames were integrated since the last snapshot written."""
        self._writer.flush()
        if self._saved_frames != self.library.frame_count:
            self.save("shutdown")
        self._writer.close()


def run(bus: Bus, settings: MapperSettings, stop: threading.Event) -> None:
    node = MapperNode(bus, settings)
    result = node.restore()
    bus.start()
    log.info(
        "voxel %.3f m, tau %.3f m, snapshot every %d frames to %s",
        settings.voxel_size, settings.tau, settings.snapshot_every, settings.snapshot_path,
    )
    if result is not None and result.status == "loaded" and len(node.library):
        node.publish(node.library.stamp, -1)
    node.run(stop)
