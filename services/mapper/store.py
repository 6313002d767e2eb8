"""The mapper node's persistence: where a run's map starts, the journal, snapshots.

See :mod:`.node` (Persistence) for the rules. :class:`MapStore` is the part of
:class:`~.node.MapperNode` that reads and writes files; the node integrates and
publishes. The loop only takes a copy of the map (:meth:`ObjectMap.frozen_copy`) or hands
over a message it has already decoded; the :class:`~.snapshots.SnapshotWriter` and the
:class:`~.journal.JournalWriter` threads write, so the loop never waits on the disk.
"""

from __future__ import annotations

import abc
import dataclasses
import logging
import os
import threading
from pathlib import Path
from typing import Any

from schemas.codec import decode
from schemas.errors import WireError
from schemas.messages import Observations
from schemas.snapshot import SnapshotHeader, SnapshotHeaderError, check_resume, read_header
from services.bus import Bus, LogOnce
from services.runtime import SettingsError, updated_settings

from .config import LIVE_KEYS, MapperSettings
from .errors import ResumeError, SnapshotError
from .integration import ObjectMap, UpdateReport
from .journal import Entry, JournalWriter, journal_path, read_journal
from .persistence import LoadResult, load_map, load_snapshot, save_atomic
from .snapshots import SnapshotWriter

log = logging.getLogger("semnav.mapper")

MAX_LOGGED_REASONS = 100
"""Distinct failure reasons logged before they are only counted."""


def stack_run_id(settings: MapperSettings) -> str:
    """This run's id: ``run_id``, else the supervisor's SEMNAV_STACK_ID, else ''."""
    return settings.run_id or os.environ.get("SEMNAV_STACK_ID", "")


class MapStore(abc.ABC):
    """Restore, journal and snapshots of a node's map (the node provides the integration)."""

    bus: Bus
    library: ObjectMap
    settings: MapperSettings

    def __init__(self, run_id: str) -> None:
        self.run_id = run_id
        self.configured = self.settings
        """the settings the service was started with (a resume returns to them)"""
        self.frame_seq = -1
        """frame_seq of the last observation handled"""
        self.journal_seq = 0
        """inputs journalled in this run (the snapshot header says how many it holds)"""
        self._saved_frames = 0
        """``library.frame_count`` at start or at the last snapshot written."""
        self._saved_seq = 0
        """``journal_seq`` held by the snapshot on disk."""
        self._rejected_last = False
        self.map_stamp: float | None = None
        """Sim time of the newest observation integrated (or of the restored snapshot):
        what the published library's ``map_stamp`` says (not advanced by a rejection)."""
        self._save_failed = False
        self._log_once = LogOnce(log, MAX_LOGGED_REASONS)
        self._state_lock = threading.Lock()
        self._writer = SnapshotWriter(self._snapshot_done)
        self._journal: JournalWriter | None = None
        self.restored_own = False
        """restore() brought back this run's own map (a restart after a crash)"""

    @abc.abstractmethod
    def _integrate(self, msg: Observations) -> UpdateReport | None:
        """The map's part of one observation (what a journal replay does)."""

    @property
    def journal_file(self) -> Path:
        """The journal next to the snapshot."""
        return journal_path(self.settings.snapshot_path)

    def header(self, library: ObjectMap | None = None) -> SnapshotHeader:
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
            self.library = ObjectMap(self.settings)
            result = None
            self._open_journal(())
        self._saved_frames = self.library.frame_count
        self._saved_seq = -1  # what a restore started from is saved again on stop
        self.bus.status.set("objects", len(self.library))
        return result

    def _restore_own(self, path: Path, own_snap: bool) -> LoadResult:
        result = LoadResult(
            ObjectMap(self.settings), "missing", f"no snapshot of this run at {path}"
        )
        if own_snap:
            result = self._load(path)
        elif path.exists():  # a crash before this run's first snapshot: not ours
            dest = path.with_name(path.name + ".previous")
            os.replace(path, dest)
            log.info("%s is of an earlier run: kept as %s, not loaded", path, dest)
        if result.header is not None:
            self.frame_seq, self.journal_seq = result.header.frame_seq, result.header.journal_seq
            self._apply_saved_settings(result.saved_settings)
        self.library = result.objects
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
            result = dataclasses.replace(result, status="loaded", objects=self.library)
            self.restored_own = True
        return result

    def _start_new(self, path: Path) -> LoadResult:
        resume = self.settings.resume_from
        result = LoadResult(ObjectMap(self.settings), "missing", "a new run starts empty")
        kept: tuple[Entry, ...] = ()
        if resume is not None:
            try:
                check_resume(read_header(resume), self.settings.scenario, resume)
            except SnapshotHeaderError as exc:
                raise ResumeError(str(exc)) from exc
            journal = journal_path(resume)
            try:
                lib, head, saved = load_snapshot(resume.read_bytes(), self.settings)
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
            save_atomic(self.library, path, self.header())
        else:
            self._set_aside(path)
            self.library = ObjectMap(self.settings)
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
        result = load_map(path, self.settings)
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
        """Replay the journal at ``path`` from seq ``after + 1`` on.

        Only a journal of ``run_id`` (default this run's) is replayed; returns the entries
        replayed. Stops at a gap or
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
        """Start this run's journal (with the entries kept from before).

        A journal that cannot be written is counted and the mapper goes on with snapshots only.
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
        """Hand a copy of the map to the snapshot writer.

        Returns without waiting for the disk. The outcome is counted and logged when the write is
        done; a failure is
        never raised.
        """
        self._writer.submit(
            why, self.settings.snapshot_path, self.library.frozen_copy(), self.header()
        )

    def _snapshot_done(
        self,
        why: str,
        path: Path,
        saved: ObjectMap,
        header: SnapshotHeader,
        error: Exception | None,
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

    def _update_state(self) -> None:
        with self._state_lock:  # the loop and the snapshot writer both call this
            self.bus.status.state = (
                "degraded" if self._rejected_last or self._save_failed else "running"
            )

    def shutdown(self) -> None:
        """The snapshot on stop, then the writers closed.

        After the writer has finished what it was given, a snapshot is written (and waited for) if
        frames were integrated since the last snapshot written.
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
