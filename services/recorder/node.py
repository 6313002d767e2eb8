"""The recorder's bus shell: the wire into an MCAP file.

:class:`Recorder` subscribes to raw payloads; the bus callback only stamps the receive
time and hands the bytes to a bounded queue; a writer thread writes them (and the viewer
channels derived from them) into the MCAP file. Replaying a file is
:class:`services.recorder.replayer.Replayer`'s (the other bus shell here).

``mapper/objects`` is recorded as sent (ObjectLibrary/2, deltas and key libraries); its
viewer channel is drawn from the full libraries rebuilt from them, and a recorder whose
first library is a delta (it joined mid-stream) asks the mapper for a key library
(LibraryRequest/1, counted in ``viewer_library_gaps``).
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from schemas.codec import unpack, validate
from schemas.errors import WireError
from schemas.keys import LIBRARY_REQUEST
from schemas.library import LibraryGapError
from schemas.messages import LibraryRequest
from services.bus import Bus
from services.recorder.config import RecorderSettings
from services.recorder.mcapio import McapSink, model_of
from services.recorder.pacing import FRAME_KEY
from services.recorder.topics import KeyFilter
from services.recorder.viewer import VIEWED_SUFFIXES, ViewerState

log = logging.getLogger("semnav.recorder")
FRAME_CHAIN = (
    "sim/truth",
    "perception/pose",
    "perception/observations",
    "mapper/objects",
    "cbf/grid",
    "planner/path",
    "controller/cmd_vel",
)
"""The keys whose messages derive from a frame, each with that frame's ``frame_seq``."""
_STOP = object()


class Recorder:
    """Records a live bus into one MCAP file.

    ``Recorder(bus, path, keys=None, viewer=True, metadata=None, settings=None)``;
    ``start()`` begins writing (messages are buffered from construction on), ``stop()``
    finishes the file and returns the counts. ``keys`` are patterns after the namespace
    (default everything but ``diag/**``); ``metadata`` maps record names to string maps
    (e.g. ``{"semnav.run": {"scenario": ..., "settings": json}}``), written first.
    """

    def __init__(
        self,
        bus: Bus,
        path: Path | str,
        keys: Iterable[str] | None = None,
        viewer: bool = True,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        settings: RecorderSettings | None = None,
        clock: str = "",
    ) -> None:
        s = settings or RecorderSettings()
        if keys is not None:
            s = s.model_copy(update={"keys": list(keys)})
        s = RecorderSettings.model_validate({**s.model_dump(), "viewer": viewer})
        self.settings = s
        self.bus = bus
        self.path = Path(path)
        self.clock = clock
        self.filter = KeyFilter(s.keys, s.exclude)
        self.sink = McapSink(
            self.path,
            namespace=bus.keys.namespace,
            chunk_size=s.chunk_size,
            compression=s.compression,
            flush_seconds=s.flush_seconds,
            overwrite=s.overwrite,
        )
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=s.queue_size)
        self._pending_bytes = 0
        self._pending_lock = threading.Lock()
        self.counts: dict[str, int] = {
            "received": 0,
            "recorded": 0,
            "dropped": 0,
            "excluded": 0,
            "undecodable": 0,
            "viewer": 0,
            "viewer_errors": 0,
            "viewer_library_gaps": 0,
        }
        self._frame_stamps: list[tuple[int, float]] = []
        self.newest_frame: dict[str, int] = {}
        """Key suffix -> the largest header ``frame_seq`` written so far (writer thread)."""
        self._viewer = ViewerState()
        self._schemas: dict[type, tuple[str, bytes]] = {}
        self._thread: threading.Thread | None = None
        self._started_wall = time.time()
        self.sink.metadata(
            "semnav.recording",
            {
                "namespace": bus.keys.namespace,
                "keys": json.dumps(s.keys),
                "exclude": json.dumps(s.exclude),
                "viewer": json.dumps(s.viewer),
                "started_wall": repr(self._started_wall),
            },
        )
        for name, data in (metadata or {}).items():
            self.sink.metadata(name, dict(data))
        self._key_requests = bus.publisher(LIBRARY_REQUEST) if s.viewer else None
        self._key_requested = -float("inf")
        for pattern in s.keys:
            bus.subscribe_raw(pattern, self._on_payload)

    def _request_key(self, reason: str) -> None:
        """Ask the mapper for a key library (writer thread; one per second at most)."""
        now = time.monotonic()
        if self._key_requests is None or now - self._key_requested < 1.0:
            return
        self._key_requested = now
        self._key_requests.put(LibraryRequest(reason=f"recorder viewer: {reason}"[:256]))

    # bus thread: stamp and hand over, nothing else
    def _on_payload(self, suffix: str, payload: bytes) -> None:
        now = time.time_ns()
        if not self.filter(suffix):
            self.counts["excluded"] += 1
            return
        with self._pending_lock:
            if self._pending_bytes + len(payload) > self.settings.queue_bytes:
                self.counts["dropped"] += 1
                return
            self._pending_bytes += len(payload)
        try:
            self._queue.put_nowait((suffix, payload, now))
        except queue.Full:
            self._release(len(payload))
            self.counts["dropped"] += 1

    def _release(self, n: int) -> None:
        with self._pending_lock:
            self._pending_bytes -= n

    def start(self) -> Recorder:
        """Start the writer thread; returns ``self``."""
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=0.2)
            except queue.Empty:
                self.sink.tick()
                continue
            if item is _STOP:
                return
            suffix, payload, log_ns = item
            self._release(len(payload))
            try:
                self._write(suffix, payload, log_ns)
            except Exception as exc:  # one bad message must not end the recording
                self.counts["undecodable"] += 1
                log.warning("recorder: %s not recorded: %s", suffix, exc)
            self.sink.tick()

    def _write(self, suffix: str, payload: bytes, log_ns: int) -> None:
        self.counts["received"] += 1
        obj: dict[str, Any] | None
        try:
            obj = unpack(payload)
        except WireError:
            obj = None
            self.counts["undecodable"] += 1
        wall = obj.get("wall_time") if obj is not None else None
        seq = obj.get("seq") if obj is not None else None
        publish_ns = round(wall * 1e9) if isinstance(wall, int | float) and wall >= 0 else log_ns
        self.sink.raw(
            suffix, payload, log_ns, publish_ns, seq if isinstance(seq, int) and seq >= 0 else 0
        )
        self.counts["recorded"] += 1
        if obj is None:
            return
        frame = obj.get("frame_seq")
        if isinstance(frame, int) and frame > self.newest_frame.get(suffix, -1):
            self.newest_frame[suffix] = frame
        stamp = obj.get("stamp")
        if suffix == FRAME_KEY and isinstance(seq, int) and isinstance(stamp, int | float):
            self._frame_stamps.append((seq, float(stamp)))
        if not self.settings.viewer or suffix not in VIEWED_SUFFIXES:
            return
        model = model_of(suffix)
        if model is None:
            return
        try:
            msg = validate(obj, model)
            views = self._viewer.views(suffix, msg)
        except LibraryGapError as exc:
            # a recording that joined mid-stream: the mapper sends a key library next
            self.counts["viewer_library_gaps"] += 1
            self._request_key(str(exc))
            return
        except (WireError, ValueError) as exc:
            self.counts["viewer_errors"] += 1
            log.debug("no viewer message for %s: %s", suffix, exc)
            return
        for topic, vmsg in views:
            name, data = self._schema(type(vmsg))
            self.sink.viewer(topic, name, data, vmsg.encode(), log_ns, publish_ns)
            self.counts["viewer"] += 1

    def _schema(self, cls: type) -> tuple[str, bytes]:
        got = self._schemas.get(cls)
        if got is None:
            schema = cls.get_schema()  # type: ignore[attr-defined]
            got = (str(schema.name), bytes(schema.data))
            self._schemas[cls] = got
        return got

    def answered(self, chain: Iterable[str] = FRAME_CHAIN) -> bool:
        """Whether the newest frame's whole chain has been written.

        Whether every key of the frame's ``chain`` that this file has seen at all has
        been written up to the newest frame (messages of different keys arrive in any
        order: a small command can overtake the large observations it derives from).
        """
        newest = self.newest_frame.get(FRAME_KEY)
        if newest is None:
            return False
        return all(self.newest_frame[k] >= newest for k in chain if k in self.newest_frame)

    def stop(self, metadata: Mapping[str, Mapping[str, str]] | None = None) -> dict[str, int]:
        """Finish the file; the counts of what was written.

        Write what is queued, the closing metadata (``semnav.time``,
        ``semnav.recorder``, then ``metadata``) and finish the file.
        """
        if self.sink.closed:
            return self.counts
        if self._thread is not None:
            self._queue.put(_STOP)
            self._thread.join()
        else:
            while not self._queue.empty():
                item = self._queue.get_nowait()
                if item is not _STOP:
                    self._release(len(item[1]))
                    self._write(*item)
        stamps = self._frame_stamps
        self.sink.metadata(
            "semnav.time",
            {
                "clock": self.clock or "unknown",
                "log_time": "receive time, Unix ns",
                "publish_time": "header wall_time, Unix ns",
                "sim_time": "header stamp, s (in each payload)",
                "frames": str(len(stamps)),
                "first_stamp": repr(stamps[0][1]) if stamps else "",
                "last_stamp": repr(stamps[-1][1]) if stamps else "",
                "frame_stamps": json.dumps(stamps),
            },
        )
        counts = {**self.counts, "chunks_by_time": self.sink.stats.chunks_flushed_by_time}
        self.sink.metadata(
            "semnav.recorder",
            {k: str(v) for k, v in counts.items()} | {"stopped_wall": repr(time.time())},
        )
        for name, data in (metadata or {}).items():
            self.sink.metadata(name, dict(data))
        self.sink.close()
        return self.counts
