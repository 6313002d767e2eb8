"""The snapshot writer: a thread of its own serialises and writes snapshots of the map."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from pathlib import Path

from schemas.snapshot import SnapshotHeader

from .integration import ObjectMap
from .persistence import save_atomic

log = logging.getLogger("semnav.mapper")

SnapshotDone = Callable[[str, Path, ObjectMap, SnapshotHeader, "Exception | None"], None]
"""(why, path, the map saved, its header, the error or None), after each write."""


class SnapshotWriter:
    """Writes map snapshots from a thread of its own, so the loop never waits on the disk.

    :meth:`submit` hands over a library that nothing else changes any more
    (:meth:`ObjectMap.frozen_copy`). A snapshot still waiting when a newer one comes is
    replaced by it (the newer holds everything the older does). Each write is
    :func:`.persistence.save_atomic` (temp file, fsync, rename, fsync of the directory),
    so the file on disk is always the latest complete snapshot written, whenever the
    process dies. The thread starts with the first submission.
    """

    def __init__(self, on_done: SnapshotDone) -> None:
        self._on_done = on_done
        self._cond = threading.Condition()
        self._pending: tuple[str, Path, ObjectMap, SnapshotHeader] | None = None
        self._busy = False
        self._closed = False
        """Tells the running thread to stop; close() clears it once the thread is gone."""
        self._thread: threading.Thread | None = None

    def submit(self, why: str, path: Path, library: ObjectMap, header: SnapshotHeader) -> None:
        """Hand over ``library`` (not changed by anyone any more) to be written to ``path``."""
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
                save_atomic(library, path, header)
            except Exception as exc:  # reported to the node, which counts it
                error = exc
            try:
                self._on_done(why, path, library, header, error)
            except Exception:  # a reporting bug must not stop later snapshots
                log.exception("snapshot report failed")
            with self._cond:
                self._busy = False
                self._cond.notify_all()
