"""The mapper's journal: every input since the last snapshot, appended as it comes.

A snapshot holds the whole library (megabytes of TSDFs: tens of milliseconds to
serialise), so it is written every ``snapshot_every`` frames; the journal holds what came
since, the mapper's *inputs* (each Observations/1 handled and each live settings update
applied, in order), which are small and cost no computation to keep. The library is
deterministic in its inputs, so the last snapshot plus the journal replayed is the library
as it was, frame for frame (:meth:`services.mapper.node.MapperNode.restore`).

File layout (``<snapshot_path>.journal``): records of ``length`` (uint32, little endian),
``crc32`` (uint32 LE, of the body) and a msgpack body. The first record is the header
``{"kind": "header", "run_id", "scenario"}``; every further record is
``{"kind": "observation" | "settings", "seq", "data"}``: ``seq`` counts the run's
journalled inputs from 1 (a snapshot's header names the last ``journal_seq`` it holds),
``data`` is the Observations/1 message as its wire bytes, or the settings values map. A
record cut short by a kill (or failing its CRC) ends the journal there.

Writing: :class:`JournalWriter` appends from a thread of its own (the loop only hands the
message over); each record is one ``write`` to the file, which survives the process being
killed (the OS has it); it is fsynced when the journal is compacted after each snapshot,
so a power loss can cost the inputs since the last snapshot. After snapshot ``k`` is on
disk, the journal is rewritten atomically without the records it holds (seq <= k).
"""

from __future__ import annotations

import collections
import logging
import os
import struct
import threading
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import msgpack

from schemas.codec import encode
from schemas.messages import Observations

log = logging.getLogger("semnav.mapper")

_PREFIX = struct.Struct("<II")
Kind = Literal["observation", "settings"]


@dataclass(frozen=True)
class Entry:
    """One journalled input."""

    seq: int
    kind: Kind
    data: Any
    """observation: the message's wire bytes; settings: the values map"""


@dataclass(frozen=True)
class Journal:
    """What :func:`read_journal` found."""

    run_id: str
    scenario: str
    entries: tuple[Entry, ...]
    torn: bool
    """a record at the end was cut short or failed its CRC (a kill mid-write)"""


def journal_path(snapshot_path: Path) -> Path:
    """The journal next to a snapshot."""
    return snapshot_path.with_name(snapshot_path.name + ".journal")


def _record(body: dict[str, Any]) -> bytes:
    data: bytes = msgpack.packb(body, use_bin_type=True)
    return _PREFIX.pack(len(data), zlib.crc32(data)) + data


def read_journal(path: Path) -> Journal | None:
    """The journal at ``path``.

    None if there is none, it cannot be read or its header is unreadable.
    """
    try:
        raw = path.read_bytes()
    except OSError:
        return None
    bodies: list[Any] = []
    pos, torn = 0, False
    while pos < len(raw):
        if pos + _PREFIX.size > len(raw):
            torn = True
            break
        n, crc = _PREFIX.unpack_from(raw, pos)
        body = raw[pos + _PREFIX.size : pos + _PREFIX.size + n]
        if len(body) < n or zlib.crc32(body) != crc:
            torn = True
            break
        try:
            bodies.append(msgpack.unpackb(body, raw=False))
        except Exception:  # a CRC-valid body that does not decode: treat as the end
            torn = True
            break
        pos += _PREFIX.size + n
    if not bodies or not isinstance(bodies[0], dict) or bodies[0].get("kind") != "header":
        return None
    head = bodies[0]
    entries: list[Entry] = []
    for b in bodies[1:]:
        if not isinstance(b, dict) or b.get("kind") not in ("observation", "settings"):
            torn = True
            break
        entries.append(Entry(int(b["seq"]), b["kind"], b["data"]))
    return Journal(str(head.get("run_id", "")), str(head.get("scenario", "")), tuple(entries), torn)


JournalFailed = Callable[[Exception], None]


class JournalWriter:
    """Appends journal records from a thread of its own, in the order they are given.

    :meth:`open` starts a journal file (header and the records kept from before);
    :meth:`append` hands over one input (an Observations message is encoded to its wire
    bytes in the thread: the loop does not wait for it); :meth:`compact` drops the records a
    snapshot now holds. A failure is reported to ``on_error`` and the journal goes on.
    """

    def __init__(self, path: Path, run_id: str, scenario: str, on_error: JournalFailed) -> None:
        self.path = path
        self._head = {"kind": "header", "run_id": run_id, "scenario": scenario}
        self._on_error = on_error
        self._cond = threading.Condition()
        self._ops: collections.deque[tuple[str, Any]] = collections.deque()
        self._busy = False
        self._closed = False
        self._thread: threading.Thread | None = None
        self._fh: Any = None
        self._kept: list[tuple[int, int, int]] = []
        """(seq, offset, length) of every record in the file after its header"""
        self._size = 0

    def open(self, entries: tuple[Entry, ...] = ()) -> None:
        """Start the journal file with ``entries`` (written atomically, before returning)."""
        records = [
            (e.seq, _record({"kind": e.kind, "seq": e.seq, "data": e.data})) for e in entries
        ]
        self._rewrite(records)
        self._thread = threading.Thread(target=self._run, name="mapper-journal", daemon=True)
        self._thread.start()

    def append(self, seq: int, kind: Kind, data: Observations | dict[str, Any]) -> None:
        """Queue input ``seq`` (an observation or applied settings) to be appended."""
        self._submit(("append", (seq, kind, data)))

    def compact(self, upto: int) -> None:
        """Drop the records with seq <= ``upto`` (a snapshot holding them is on disk)."""
        self._submit(("compact", upto))

    def flush(self, timeout: float | None = None) -> bool:
        """Wait until everything handed over is written; False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._ops and not self._busy, timeout)

    def close(self) -> None:
        """Write what is queued, then stop the thread and close the file."""
        self.flush()
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join()
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def _submit(self, op: tuple[str, Any]) -> None:
        with self._cond:
            self._ops.append(op)
            self._cond.notify_all()

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: bool(self._ops) or self._closed)
                if not self._ops:
                    return
                what, arg = self._ops.popleft()
                self._busy = True
            try:
                if what == "append":
                    self._append(*arg)
                else:
                    self._rewrite(self._read_kept(arg))
            except Exception as exc:  # reported to the node, which counts it
                try:
                    self._on_error(exc)
                except Exception:
                    log.exception("journal report failed")
            with self._cond:
                self._busy = False
                self._cond.notify_all()

    def _append(self, seq: int, kind: Kind, data: Observations | dict[str, Any]) -> None:
        payload = encode(data) if isinstance(data, Observations) else data
        record = _record({"kind": kind, "seq": seq, "data": payload})
        if self._fh is None:
            raise OSError(f"journal {self.path} is not open")
        self._fh.write(record)
        self._fh.flush()  # into the OS: survives the process being killed
        self._kept.append((seq, self._size, len(record)))
        self._size += len(record)

    def _read_kept(self, upto: int) -> list[tuple[int, bytes]]:
        """The records with seq > ``upto``, read back from the file."""
        keep = [k for k in self._kept if k[0] > upto]
        if not keep:
            return []
        with open(self.path, "rb") as fh:
            fh.seek(keep[0][1])
            tail = fh.read()
        start = keep[0][1]
        return [(seq, tail[off - start : off - start + n]) for seq, off, n in keep]

    def _rewrite(self, records: list[tuple[int, bytes]]) -> None:
        """The journal file anew (temp file, fsync, rename), then open for appending."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        head = _record(self._head)
        self._kept, offset = [], len(head)
        with open(tmp, "wb") as fh:
            fh.write(head)
            for seq, r in records:
                fh.write(r)
                self._kept.append((seq, offset, len(r)))
                offset += len(r)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)
        self._size = offset
        self._fh = open(self.path, "ab")  # noqa: SIM115 (held open between appends)
