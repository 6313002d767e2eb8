"""The mapper's bus shell: Observations/1 in, ObjectLibrary/2 out, snapshots, live settings.

Inputs: ``perception/observations`` (a bounded FIFO, ``observation_queue`` long, so that
in lockstep every frame is integrated, in order; in realtime a loop that falls behind
drops the oldest, counted in ``observations_dropped``) and ``settings/mapper``
(SettingsUpdate/1, a FIFO: every update is applied or rejected on its own, before the
next observation). Output: ``mapper/objects``, one library per observation, integrated
or rejected, with the observation's ``stamp`` and ``frame_seq`` (the CBF and then the
controller wait for the data of frame n, so no frame goes unanswered). The objects are
the map's export (:class:`.export.MapExporter`), ordered by id, as ObjectLibrary/2: an
object's TSDF only when it changed since the previous library, every TSDF in a key
library. A key library goes out every ``key_every`` libraries, as the first library of
a node (a start, a restart, a restored or resumed map, a reset: each draws a new
``stream``), and as the next library after a LibraryRequest/1 on
``mapper/library_request`` (a subscriber that cannot rebuild the library; requests
until then are answered by that one key library). Counted: ``key_libraries_published``,
``library_requests``, ``library_bytes`` (payload bytes of every library sent) and the
gauge ``library_bytes_last``.

Rejected observation (the conversion to the core's :class:`FrameObservation` raises
:class:`ObservationError`: a ``T_world_camera`` that is not a rigid transform, duplicate
segment ids, ...): counted in ``observations_rejected``, the reason logged once and kept
in ``last_error`` (its ``frame_seq`` in the gauge ``observation_rejected_seq``), the state
becomes ``degraded``, the library is not changed and is
published as it is for that frame, its ``map_stamp`` still that of the newest observation
integrated (so a reader sees the map is not being updated, and the controller stops once
it is older than its ``grid_timeout``). The next integrated observation returns the state to
``running``. Segments the core ignores (too few points within ``depth_range``) are
counted in ``segments_ignored``; that is not an error.

Persistence. A run starts from an empty map unless it resumes (``resume_from``); only a
mapper restarted inside its own run (the same ``run_id``: the supervisor gives one per
stack start) restores what that run had mapped (:meth:`.store.MapStore.restore`). What is
kept: a whole snapshot (:func:`.persistence.save_atomic`, header: scenario, run id,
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
library (:meth:`ObjectMap.frozen_copy`, a memory copy of its arrays) or hands over
the message it has already decoded; threads of their own (:class:`~.snapshots.SnapshotWriter`,
:class:`~.journal.JournalWriter`) serialise and write, so the loop never waits on the disk,
and the files always hold the latest complete snapshot and journal records written.
Shutdown waits for both. A failed write (read-only directory, full disk) is counted in
``snapshot_failed`` / ``journal_failed``, logged, kept in ``last_error`` and makes the
state ``degraded`` until a snapshot succeeds; it never stops the service.

Live settings (SettingsUpdate with ``service == "mapper"``; dotted keys as ``--set``),
all or nothing, re-validated strictly as a whole :class:`MapperSettings`. Only the keys
of :data:`.config.LIVE_KEYS` may change at runtime: the consistency filter (``tau``,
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

import numpy as np

from schemas.keys import LIBRARY_REQUEST, OBJECTS, OBSERVATIONS
from schemas.messages import LibraryRequest, ObjectLibraryDelta, Observations, SettingsUpdate
from services.bus import Bus, Queue
from services.foundation.camera import PinholeCamera
from services.foundation.errors import CameraError
from services.runtime import ReactiveNode, start_node

from .config import LIVE_KEYS, MapperSettings
from .errors import MapperError, ResumeError
from .export import MapExporter
from .integration import ObjectMap, UpdateReport
from .observation import FrameObservation, Segment
from .store import MapStore, stack_run_id

log = logging.getLogger("semnav.mapper")


def frame_observation(msg: Observations) -> FrameObservation:
    """The core's view of an Observations/1 message; raises ObservationError if malformed.

    Arrays are shared with the message, not copied (the core does not write to them).
    """
    cam = msg.camera
    camera = PinholeCamera.of(cam)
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
        camera=camera,
        T_world_camera=cam.T_world_camera,
        depth=msg.depth,
        instance=msg.instance,
        segments=segments,
    )


class MapperNode(MapStore, ReactiveNode[MapperSettings]):
    """Owns the subscriptions, the map and its persistence; ``run`` is the loop."""

    def __init__(self, bus: Bus, settings: MapperSettings, run_id: str = "") -> None:
        ReactiveNode.__init__(self, bus, settings, LIVE_KEYS)
        self.observations: Queue[Observations] = bus.queue(
            OBSERVATIONS, maxlen=settings.observation_queue
        )
        self.pub = bus.publisher(OBJECTS)
        self.requests: Queue[LibraryRequest] = bus.queue(LIBRARY_REQUEST, maxlen=64)
        self.library = ObjectMap(settings)
        self._export = MapExporter()
        self._since_key = 0
        self._dropped_seen = 0
        MapStore.__init__(self, run_id)

    @property
    def settings(self) -> MapperSettings:
        """The settings in force (the live ones)."""
        return self.live.current

    @settings.setter
    def settings(self, value: MapperSettings) -> None:
        self.live.current = value

    # -- inputs -------------------------------------------------------------------------
    def handle_observation(self, msg: Observations) -> None:
        """Integrate one observation (or reject it) and publish the map for its frame.

        Then the observation is journalled (and a snapshot handed over when one is due).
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
        """The map's part of one observation (also what a journal replay does)."""
        report = None
        try:
            frame = frame_observation(msg)
            t0 = time.perf_counter_ns()
            report = self.library.integrate(frame, msg.stamp)
            self.bus.status.set("update_us_last", (time.perf_counter_ns() - t0) // 1000)
        except (MapperError, CameraError) as exc:
            self.bus.status.refuse("observations", str(exc))
            self.bus.status.set("observation_rejected_seq", msg.frame_seq)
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

    def publish(self, stamp: float, frame_seq: int) -> ObjectLibraryDelta:
        """Publish ObjectLibrary/2 of the map for frame ``frame_seq`` (sim time ``stamp``).

        A key library when one is due (``key_every``), asked for, or the first.
        """
        requests = self.requests.drain()
        for r in requests:
            self.bus.status.count("library_requests")
            log.info("key library requested by %s: %s", r.source or "?", r.reason)
        self._since_key += 1
        key = bool(requests) or self._since_key >= self.settings.key_every
        msg = self._export.message(self.library, stamp, frame_seq, self.map_stamp, key)
        sent = self.pub.put(msg)
        if sent.key:
            self._since_key = 0
            self.bus.status.count("key_libraries_published")
        self.bus.status.count("libraries_published")
        self.bus.status.set("library_bytes_last", self.pub.last_bytes)
        self.bus.status.count("library_bytes", self.pub.last_bytes)
        self.bus.status.tick()
        return sent

    def apply_settings(self, update: SettingsUpdate) -> bool:
        """Apply one update all or nothing (journalled when applied); True if applied."""
        new = self.live.apply(update)
        if new is None:
            return False
        self.library.settings = new
        self._journal_input("settings", dict(update.values))
        return True

    # -- loop ---------------------------------------------------------------------------
    def step(self) -> None:
        """Handle everything that arrived: before each observation, the settings updates."""
        while True:
            for update in self.live.updates.drain():
                self.apply_settings(update)
            dropped = self.observations.dropped
            if dropped != self._dropped_seen:
                self.bus.status.count("observations_dropped", dropped - self._dropped_seen)
                self._dropped_seen = dropped
            msg = self.observations.take()
            if msg is None:
                return
            self.handle_observation(msg)

    def describe(self) -> str:
        """The start-up line: voxel, tau and where the snapshots go (the start settings)."""
        s = self.configured
        return (
            f"voxel {s.voxel_size:.3f} m, tau {s.tau:.3f} m, snapshot every "
            f"{s.snapshot_every} frames to {s.snapshot_path}"
        )

    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set, then write the snapshot if anything is new.

        A map restored from this run's own snapshot is published first, so readers see
        it again before the next frame (a resumed map waits for the new run's first
        frame: its stamps are the old run's).
        """
        if self.restored_own and len(self.library):
            self.publish(self.library.stamp, -1)
        super().run(stop)
        self.shutdown()


def run(bus: Bus, settings: MapperSettings, stop: threading.Event) -> None:
    """The mapper service: restore the map, start the bus, serve until ``stop``."""
    node = MapperNode(bus, settings, stack_run_id(settings))
    try:
        node.restore()
    except (ResumeError, OSError) as exc:
        log.error("%s", exc)
        raise SystemExit(f"mapper: {exc}") from None
    start_node(bus, node, stop)
