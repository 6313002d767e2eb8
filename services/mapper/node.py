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

Persistence. A run starts from an empty map unless it resumes (``resume_from``); only a
mapper restarted inside its own run (the same ``run_id``: the supervisor gives one per
stack start) restores what that run had mapped (:meth:`MapperNode.restore`). What is
kept: a whole snapshot (:meth:`ObjectLibrary.save_atomic`, header: scenario, run id,
frame) every ``snapshot_every`` integrated frames and on shutdown, and between snapshots
the journal (:mod:`.journal`): every observation handled and every live settings update
applied, appended right after the library of that frame is published. A restart replays
the journal onto the snapshot, so a killed mapper loses at most the frame it was
integrating; the restored library is published once (``frame_seq`` -1, ``stamp`` of the
last frame restored) so that readers see the map before the next frame (a resumed map is
first published with the new run's first frame). Counted:
``snapshot_restored`` (own run), ``snapshot_resumed``, ``journal_replayed`` (inputs),
``journal_torn_tail``; ``snapshot_corrupt`` (a corrupt file is moved aside, never loaded);
``snapshot_unreadable`` (an OS error; either failure starts empty). A resume from a
snapshot of another scenario, or from a file that is not a snapshot, is refused before
the service starts (it exits with the reason). An earlier run's snapshot and journal at
``snapshot_path`` are kept as ``<name>.previous``. The loop only takes a copy of the
library (:meth:`ObjectLibrary.frozen_copy`, a memory copy of its arrays) or hands over
the message it has already decoded; threads of their own (:class:`SnapshotWriter`,
:class:`~.journal.JournalWriter`) serialise and write, so the loop never waits on the disk,
and the files always hold the latest complete snapshot and journal records written.
Shutdown waits for both. A failed write (read-only directory, full disk) is counted in
``snapshot_failed`` / ``journal_failed``, logged, kept in ``last_error`` and makes the
state ``degraded`` until a snapshot succeeds; it never stops the service.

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

import dataclasses
import logging
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from schemas.codec import decode
from schemas.errors import WireError
from schemas.keys import OBJECTS, OBSERVATIONS, settings_topic
from schemas.messages import (
    GaussBetaState,
    MappedObject,
    ObjectLibrary,
    Observations,
    SettingsUpdate,
    Tsdf,
)
from schemas.snapshot import SnapshotHeader, SnapshotHeaderError, check_resume, read_header
from services.bus import Bus, Queue
from services.mapper.config import MapperSettings
from services.mapper.errors import MapperError, SnapshotError
from services.mapper.journal import Entry, JournalWriter, journal_path, read_journal
from services.mapper.library import (
    LoadResult,
    ObjectExport,
    TsdfExport,
    UpdateReport,
    load_library,
)
from services.mapper.library import ObjectLibrary as Library
from services.mapper.observation import CameraIntrinsics, FrameObservation, Segment
from services.runtime import SettingsError, serve, updated_settings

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
    arrays are read-only and unchanged), so an unchanged grid is not validated again.
    """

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
    wire TSDF if already built (see :class:`WireTsdfCache`).
    """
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
    library: Library,
    stamp: float,
    frame_seq: int,
    cache: WireTsdfCache | None = None,
    map_stamp: float | None = None,
) -> ObjectLibrary:
    """ObjectLibrary/1 of the library's current state (header seq etc. left to the
    publisher); with ``cache``, unchanged TSDFs reuse their wire form; ``map_stamp``: sim
    time of the newest observation integrated (None: none yet).
    """
    exports = library.export_objects()
    if cache is not None:
        cache.keep_only({e.id for e in exports})
    return ObjectLibrary(
        stamp=float(stamp),
        frame_seq=frame_seq,
        map_stamp=map_stamp,
        objects=[
            mapped_object(e, None if cache is None else cache.get(e.id, e.tsdf)) for e in exports
        ],
    )


SnapshotDone = Callable[[str, Path, Library, SnapshotHeader, "Exception | None"], None]
"""(why, path, the library saved, its header, the error or None), after each write."""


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
        self._pending: tuple[str, Path, Library, SnapshotHeader] | None = None
        self._busy = False
        self._closed = False
        """Tells the running thread to stop; close() clears it once the thread is gone."""
        self._thread: threading.Thread | None = None

    def submit(self, why: str, path: Path, library: Library, header: SnapshotHeader) -> None:
        with self._cond:
            self._pending = (why, path, library, header)
            if self._thread is None:
                self._thread = threading.Thread(
                    target=self._run, name="mapper-snapshot", daemon=True
                )
                self._thread.start()
            self._cond.notify_all()

    def flush(self, timeout: float | None = None) -> bool:
        """Wait until everything submitted is written (or failed); False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self._pending is None and not self._busy, timeout)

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
                why, path, library, header = self._pending
                self._pending = None
                self._busy = True
            error: Exception | None = None
            try:
                library.save_atomic(path, header)
            except Exception as exc:  # reported to the node, which counts it
                error = exc
            try:
                self._on_done(why, path, library, header, error)
            except Exception:  # a reporting bug must not stop later snapshots
                log.exception("snapshot report failed")
            with self._cond:
                self._busy = False
                self._cond.notify_all()


class ResumeError(RuntimeError):
    """The snapshot to resume from cannot be used (another scenario, unreadable)."""


def stack_run_id(settings: MapperSettings) -> str:
    """This run's id: ``run_id``, else the supervisor's SEMNAV_STACK_ID, else ''."""
    return settings.run_id or os.environ.get("SEMNAV_STACK_ID", "")


class MapperNode:
    """Owns the subscriptions, the library and its persistence; ``run`` is the loop."""

    def __init__(self, bus: Bus, settings: MapperSettings, run_id: str = "") -> None:
        self.bus = bus
        self.settings = settings
        self.configured = settings
        """the settings the service was started with (a resume returns to them)"""
        self.run_id = run_id
        self.observations: Queue[Observations] = bus.queue(
            OBSERVATIONS, maxlen=settings.observation_queue
        )
        self.updates: Queue[SettingsUpdate] = bus.queue(settings_topic(bus.service), maxlen=64)
        self.pub = bus.publisher(OBJECTS)
        self.library = Library(settings)
        self.frame_seq = -1
        """frame_seq of the last observation handled"""
        self.journal_seq = 0
        """inputs journalled in this run (the snapshot header says how many it holds)"""
        self._saved_frames = 0
        """``library.frame_count`` at start or at the last snapshot written."""
        self._saved_seq = 0
        """``journal_seq`` held by the snapshot on disk."""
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
        self._journal: JournalWriter | None = None
        self.restored_own = False
        """restore() brought back this run's own map (a restart after a crash)"""

    # -- persistence --------------------------------------------------------------------
    @property
    def journal_file(self) -> Path:
        return journal_path(self.settings.snapshot_path)

    def header(self, library: Library | None = None) -> SnapshotHeader:
        """The snapshot header of ``library`` (default: the live one) as it stands now."""
        lib = self.library if library is None else library
        return SnapshotHeader(
            scenario=self.settings.scenario,
            run_id=self.run_id,
            frame_seq=self.frame_seq,
            stamp=lib.stamp,
            frame_count=lib.frame_count,
            journal_seq=self.journal_seq,
            objects=len(lib),
        )

    def restore(self) -> LoadResult | None:
        """Where the map of this run starts; never raises but :class:`ResumeError`.

        1. This run's own snapshot and journal (same ``run_id``: a restart after a crash):
           the snapshot, then the journal's later inputs replayed, live settings as they
           were.
        2. Else ``resume_from``: that snapshot and its journal, checked to be of this
           scenario (refused otherwise), replayed under its own settings; then the
           configured settings again, and a snapshot of this run written at once.
        3. Else an empty library. A snapshot or journal of an earlier run at
           ``snapshot_path`` is moved aside to ``<name>.previous`` (kept, not loaded;
           a resume from that very file continues it there instead).

        Returns the load result of the snapshot read (None on an OS error: empty).
        """
        path = self.settings.snapshot_path
        own = bool(self.run_id)
        head = None
        if path.exists():
            try:
                head = read_header(path)
            except SnapshotHeaderError:
                self._load(path)  # not even a header: set aside as corrupt, reported
        journal = read_journal(self.journal_file) if self.settings.journal else None
        own_snap = own and head is not None and head.run_id == self.run_id
        own_journal = own and journal is not None and journal.run_id == self.run_id
        try:
            if own_snap or own_journal:
                result = self._restore_own(path, own_snap)
            else:
                result = self._start_new(path)
        except OSError as exc:
            self.bus.status.count("snapshot_unreadable")
            self.bus.status.last_error = f"snapshot {path} unreadable: {exc}"[:500]
            log.error("snapshot %s cannot be read or set aside (%s); starting empty", path, exc)
            self.library = Library(self.settings)
            result = None
            self._open_journal(())
        self._saved_frames = self.library.frame_count
        self._saved_seq = -1  # what a restore started from is saved again on stop
        self.bus.status.set("objects", len(self.library))
        return result

    def _restore_own(self, path: Path, own_snap: bool) -> LoadResult:
        result = LoadResult(Library(self.settings), "missing", f"no snapshot of this run at {path}")
        if own_snap:
            result = self._load(path)
        elif path.exists():  # a crash before this run's first snapshot: not ours
            dest = path.with_name(path.name + ".previous")
            os.replace(path, dest)
            log.info("%s is of an earlier run: kept as %s, not loaded", path, dest)
        if result.header is not None:
            self.frame_seq, self.journal_seq = result.header.frame_seq, result.header.journal_seq
            self._apply_saved_settings(result.saved_settings)
        self.library = result.library
        if result.status == "loaded":
            self.map_stamp = self.library.stamp
        kept = self._replay(self.journal_file, self.journal_seq)
        self._open_journal(kept)
        if result.status == "loaded" or kept:
            self.bus.status.count("snapshot_restored")
            log.info(
                "restored %d objects of this run from %s (+ %d journalled inputs; frame_seq "
                "%d, stamp %.2f s)",
                len(self.library),
                path,
                len(kept),
                self.frame_seq,
                self.library.stamp,
            )
            result = dataclasses.replace(result, status="loaded", library=self.library)
            self.restored_own = True
        return result

    def _start_new(self, path: Path) -> LoadResult:
        resume = self.settings.resume_from
        result = LoadResult(Library(self.settings), "missing", "a new run starts empty")
        kept: tuple[Entry, ...] = ()
        if resume is not None:
            try:
                check_resume(read_header(resume), self.settings.scenario, resume)
            except SnapshotHeaderError as exc:
                raise ResumeError(str(exc)) from exc
            journal = journal_path(resume)
            try:
                lib, head, saved = Library.load_snapshot(resume.read_bytes(), self.settings)
            except SnapshotError as exc:
                raise ResumeError(f"cannot resume from {resume}: {exc}") from exc
            result = LoadResult(lib, "loaded", header=head, saved_settings=saved)
            self.library = lib
            self.map_stamp = lib.stamp
            self.frame_seq, self.journal_seq = head.frame_seq, head.journal_seq
            self._apply_saved_settings(saved)
            replayed = self._replay(journal, head.journal_seq, head.run_id)
            self.settings = self.library.settings = self.configured
            log.info(
                "resumed %d objects from %s (scenario %s, frame_seq %d, stamp %.2f s, "
                "+ %d journalled inputs)",
                len(lib),
                resume,
                head.scenario or "unknown",
                self.frame_seq,
                lib.stamp,
                len(replayed),
            )
            self.bus.status.count("snapshot_resumed")
            self.journal_seq = 0
            if path.resolve() != resume.resolve():
                self._set_aside(path)
            # this run's base before its journal starts: killed in between, the next start
            # resumes again (the old files are untouched) or finds this run's snapshot
            self.library.save_atomic(path, self.header())
        else:
            self._set_aside(path)
            self.library = Library(self.settings)
        self._open_journal(kept)
        return result

    def _set_aside(self, path: Path) -> dict[Path, Path]:
        """Move an earlier run's snapshot and journal at ``path`` to ``<name>.previous``."""
        moved: dict[Path, Path] = {}
        for p in (path, journal_path(path)):
            if p.exists():
                dest = p.with_name(p.name + ".previous")
                os.replace(p, dest)
                moved[p] = dest
                log.info(
                    "%s is of an earlier run: kept as %s, not loaded (resume_from loads it)",
                    p,
                    dest,
                )
        return moved

    def _load(self, path: Path) -> LoadResult:
        result = load_library(path, self.settings)
        if result.status == "corrupt":
            self.bus.status.count("snapshot_corrupt")
            self.bus.status.last_error = (
                f"snapshot {path} corrupt ({result.reason}); moved to {result.moved_to}"
            )[:500]
            log.error(
                "snapshot %s is corrupt (%s); moved it to %s and starting empty",
                path,
                result.reason,
                result.moved_to,
            )
        return result

    def _apply_saved_settings(self, saved: dict[str, Any] | None) -> None:
        """The live settings a snapshot was taken under (its other settings stay ours)."""
        if not saved:
            return
        values = {k: v for k, v in saved.items() if k in LIVE_KEYS}
        try:
            new = updated_settings(self.settings, values, LIVE_KEYS)
        except SettingsError as exc:
            log.warning("the snapshot's live settings are refused (%s); keeping ours", exc)
            return
        self.settings = self.library.settings = new

    def _replay(self, path: Path, after: int, run_id: str | None = None) -> tuple[Entry, ...]:
        """Replay the journal at ``path`` from seq ``after + 1`` on (only a journal of
        ``run_id``, default this run's); returns the entries replayed. Stops at a gap or
        a torn record; a replayed observation is handled as it was (never published).
        """
        journal = read_journal(path) if self.settings.journal or run_id else None
        if journal is None or journal.run_id != (self.run_id if run_id is None else run_id):
            return ()
        done: list[Entry] = []
        for e in journal.entries:
            if e.seq <= after:
                continue
            if e.seq != after + len(done) + 1:
                log.warning(
                    "journal %s has a gap after seq %d; replay stops there", path, after + len(done)
                )
                break
            if e.kind == "settings":
                try:
                    self.settings = updated_settings(self.settings, dict(e.data), LIVE_KEYS)
                    self.library.settings = self.settings
                except SettingsError as exc:
                    log.warning("journalled settings %s refused on replay: %s", e.data, exc)
            else:
                try:
                    msg = decode(e.data, Observations)
                except WireError as exc:
                    log.warning(
                        "journal %s seq %d undecodable (%s); replay stops", path, e.seq, exc
                    )
                    break
                self._integrate(msg)
                self.frame_seq = msg.frame_seq
                self.bus.status.count("journal_replayed")
            done.append(e)
        if journal.torn:
            self.bus.status.count("journal_torn_tail")
        self.journal_seq = after + len(done)
        return tuple(done)

    def _open_journal(self, kept: tuple[Entry, ...]) -> None:
        """Start this run's journal (with the entries kept from before); a journal that
        cannot be written is counted and the mapper goes on with snapshots only.
        """
        if not self.settings.journal:
            return
        journal = JournalWriter(
            self.journal_file, self.run_id, self.settings.scenario, self._journal_failed
        )
        try:
            journal.open(kept)
        except OSError as exc:
            self._journal_failed(exc)
            return
        self._journal = journal

    def _journal_failed(self, exc: Exception) -> None:
        self.bus.status.count("journal_failed")
        text = f"journal {self.journal_file} failed: {type(exc).__name__}: {exc}"
        self.bus.status.last_error = text[:500]
        self._log_once(logging.ERROR, text)
        self._save_failed = True
        self._update_state()

    def _journal_input(self, kind: str, data: Observations | dict[str, Any]) -> None:
        if self._journal is None:
            return
        self.journal_seq += 1
        self._journal.append(
            self.journal_seq, "observation" if kind == "observation" else "settings", data
        )

    def save(self, why: str) -> None:
        """Hand a copy of the library to the snapshot writer; returns without waiting for
        the disk. The outcome is counted and logged when the write is done; a failure is
        never raised.
        """
        self._writer.submit(
            why, self.settings.snapshot_path, self.library.frozen_copy(), self.header()
        )

    def _snapshot_done(
        self, why: str, path: Path, saved: Library, header: SnapshotHeader, error: Exception | None
    ) -> None:
        """Called by the writer thread after each write."""
        if error is not None:  # OSError mostly; whatever it is, the map keeps running
            self.bus.status.count("snapshot_failed")
            text = f"snapshot ({why}) to {path} failed: {type(error).__name__}: {error}"
            self.bus.status.last_error = text[:500]
            self._log_once(logging.ERROR, text)
            self._save_failed = True
        else:
            self._saved_frames = saved.frame_count
            self._saved_seq = header.journal_seq
            self._save_failed = False
            self.bus.status.count("snapshots_written")
            if self._journal is not None:
                self._journal.compact(header.journal_seq)
            log.debug("snapshot (%s) written to %s: %d objects", why, path, len(saved))
        self._update_state()

    # -- inputs -------------------------------------------------------------------------
    def handle_observation(self, msg: Observations) -> None:
        """Integrate one observation (or reject it), publish the library for its frame,
        then journal the observation (and hand over a snapshot when one is due).
        """
        report = self._integrate(msg)
        self.frame_seq = msg.frame_seq
        self._update_state()
        self.bus.status.set("objects", len(self.library))
        self.publish(msg.stamp, msg.frame_seq)
        self._journal_input("observation", msg)
        if report is not None and report.snapshot_due:
            self.save("periodic")

    def _integrate(self, msg: Observations) -> UpdateReport | None:
        """The library's part of one observation (also what a journal replay does)."""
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
        return report

    def publish(self, stamp: float, frame_seq: int) -> ObjectLibrary:
        sent = self.pub.put(
            library_message(self.library, stamp, frame_seq, self._wire, self.map_stamp)
        )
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
        self._journal_input("settings", dict(update.values))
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
        serve(self.bus, self.step, stop, POLL_S)
        self.shutdown()

    def shutdown(self) -> None:
        """The snapshot on stop: after the writer has finished what it was given, written
        (and waited for) if frames were integrated since the last snapshot written.
        """
        self._writer.flush()
        if self._saved_frames != self.library.frame_count or (
            self._journal is not None and self._saved_seq != self.journal_seq
        ):
            self.save("shutdown")
        self._writer.close()
        if self._journal is not None:
            self._journal.close()
            self._journal = None


def run(bus: Bus, settings: MapperSettings, stop: threading.Event) -> None:
    node = MapperNode(bus, settings, stack_run_id(settings))
    try:
        node.restore()
    except (ResumeError, OSError) as exc:
        log.error("%s", exc)
        raise SystemExit(f"mapper: {exc}") from None
    bus.start()
    log.info(
        "voxel %.3f m, tau %.3f m, snapshot every %d frames to %s",
        settings.voxel_size,
        settings.tau,
        settings.snapshot_every,
        settings.snapshot_path,
    )
    if node.restored_own and len(node.library):
        # a restart inside the run: readers see the map again before the next frame (a
        # resumed map waits for the new run's first frame: its stamps are the old run's)
        node.publish(node.library.stamp, -1)
    node.run(stop)
