"""Reading a semnav MCAP file (:mod:`.mcapio`'s layout): raw messages, ``info``, its text.

The text is what ``semnav info`` prints (:func:`format_info`). The file is read record by
record, so a file cut short by a crash (a writer killed with SIGKILL) yields every
finished chunk and says where it was cut (``truncated``).
"""

from __future__ import annotations

import contextlib
import json
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import InvalidMagic, McapError
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader, breakup_chunk

from services.recorder.errors import RecordingError
from services.recorder.mcapio import RAW_ENCODING
from services.recorder.schema_check import check_schemas


@dataclass(frozen=True)
class RawMessage:
    """One message of a file with its channel."""

    topic: str
    key: str | None
    """The key suffix after the namespace (raw channels), None for viewer channels."""
    message_encoding: str
    schema_name: str | None
    log_time: int
    publish_time: int
    data: bytes


@dataclass
class ChannelInfo:
    """One channel of a file: its topic, encodings, schema name, kind and message count."""

    topic: str
    message_encoding: str
    schema_name: str | None
    schema_encoding: str | None
    kind: str
    messages: int = 0


@dataclass
class FileInfo:
    """What ``semnav info`` prints."""

    path: Path
    size_bytes: int
    channels: dict[str, ChannelInfo] = field(default_factory=dict)
    schemas: dict[str, bytes] = field(default_factory=dict)
    """schema name -> its data (JSON Schema text for raw channels)."""
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    chunks: int = 0
    complete: bool = False
    """The file has its footer (the writer finished); False for a file cut short."""
    truncated_at: int | None = None
    """Byte offset where a cut-short file stops being readable."""

    @property
    def messages(self) -> int:
        """All messages of the file, every channel."""
        return sum(c.messages for c in self.channels.values())

    @property
    def duration_s(self) -> float:
        """Seconds between the first and the last message's log time."""
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def as_dict(self) -> dict[str, Any]:
        """The summary as plain JSON data (``semnav info --json``)."""
        return {
            "path": str(self.path),
            "size_bytes": self.size_bytes,
            "complete": self.complete,
            "truncated_at": self.truncated_at,
            "chunks": self.chunks,
            "messages": self.messages,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": self.duration_s,
            "channels": [vars(c) for c in self.channels.values()],
            "metadata": self.metadata,
        }


class _Scan:
    """Walk a file record by record, tolerating a cut-off tail."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.complete = False
        self.truncated_at: int | None = None
        self.chunks = 0
        self.statistics: Statistics | None = None

    def records(self, stream: IO[bytes]) -> Iterator[Schema | Channel | Message]:
        reader = StreamReader(stream, emit_chunks=True, record_size_limit=1 << 31)
        pos = 0
        try:
            for rec in reader.records:
                pos = stream.tell()
                if isinstance(rec, Chunk):
                    self.chunks += 1
                    inner = breakup_chunk(rec, validate_crc=True)
                    for r in inner:
                        if isinstance(r, Schema | Channel | Message):
                            yield from self._keep(r)
                elif isinstance(rec, Schema | Channel | Message):
                    yield from self._keep(rec)
                elif isinstance(rec, Metadata):
                    self.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Statistics):
                    self.statistics = rec
                elif isinstance(rec, Footer):
                    self.complete = True
        except InvalidMagic:
            if pos == 0:
                raise RecordingError(f"{self.path}: not an MCAP file") from None
            self.truncated_at = pos
        except (McapError, ValueError, EOFError) as exc:
            if pos == 0 and stream.tell() <= 8:
                raise RecordingError(f"{self.path}: not an MCAP file ({exc!r})") from None
            # a file cut short (a killed writer): everything before this record counts
            self.truncated_at = pos

    def _keep(self, rec: Schema | Channel | Message) -> Iterator[Schema | Channel | Message]:
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            self.channels[rec.id] = rec
        yield rec


def _schema_name(scan: _Scan, channel: Channel) -> str | None:
    s = scan.schemas.get(channel.schema_id)
    return None if s is None else s.name


def read_raw(
    path: Path, topics: set[str] | None = None, raw_only: bool = True
) -> Iterator[RawMessage]:
    """The raw messages of a file, in file (receive) order.

    The file's messages in file order (receive order), optionally only ``topics`` and
    by default only the raw (msgpack) channels. A file cut short by a crash yields every
    message up to the last complete chunk.
    """
    scan = _Scan(path)
    with open(path, "rb", buffering=1 << 20) as f:
        for rec in scan.records(f):
            if not isinstance(rec, Message):
                continue
            ch = scan.channels.get(rec.channel_id)
            if ch is None:
                continue
            if raw_only and ch.message_encoding != RAW_ENCODING:
                continue
            if topics is not None and ch.topic not in topics:
                continue
            key = ch.metadata.get("key") if ch.message_encoding == RAW_ENCODING else None
            yield RawMessage(
                ch.topic,
                key,
                ch.message_encoding,
                _schema_name(scan, ch),
                rec.log_time,
                rec.publish_time,
                rec.data,
            )


def info(path: Path) -> FileInfo:
    """What a file holds: channels, counts, time range, metadata and schemas.

    Channels with message counts, time range, metadata, schemas; reads the whole file
    (so counts are right for a file cut short too).
    """
    path = Path(path)
    scan = _Scan(path)
    out = FileInfo(path=path, size_bytes=path.stat().st_size)
    counts: Counter[int] = Counter()
    with open(path, "rb", buffering=1 << 20) as f:
        for rec in scan.records(f):
            if isinstance(rec, Message):
                counts[rec.channel_id] += 1
                t = rec.log_time
                out.start_ns = t if out.start_ns is None else min(out.start_ns, t)
                out.end_ns = t if out.end_ns is None else max(out.end_ns, t)
    for cid, ch in scan.channels.items():
        schema = scan.schemas.get(ch.schema_id)
        out.channels[ch.topic] = ChannelInfo(
            topic=ch.topic,
            message_encoding=ch.message_encoding,
            schema_name=None if schema is None else schema.name,
            schema_encoding=None if schema is None else schema.encoding,
            kind=ch.metadata.get("semnav.kind", ""),
            messages=counts[cid],
        )
    out.schemas = {s.name: s.data for s in scan.schemas.values()}
    out.metadata = scan.metadata
    out.chunks = scan.chunks
    out.complete = scan.complete
    out.truncated_at = scan.truncated_at
    return out


def format_info(fi: FileInfo) -> str:
    """The human-readable ``semnav info``."""
    lines = [
        f"file:      {fi.path} ({fi.size_bytes / 1e6:.1f} MB, {fi.chunks} chunks"
        f"{'' if fi.complete else ', CUT SHORT: read up to byte ' + str(fi.truncated_at)})",
        f"messages:  {fi.messages}",
        f"duration:  {fi.duration_s:.2f} s (receive time)",
    ]
    t = fi.metadata.get("semnav.time", {})
    if t.get("first_stamp"):
        lines.append(
            f"sim time:  {float(t['first_stamp']):.2f} .. {float(t['last_stamp']):.2f} s"
            f" ({t.get('frames')} frames, clock {t.get('clock')})"
        )
    run = fi.metadata.get("semnav.run", {})
    if run:
        lines.append(f"scenario:  {run.get('scenario', '?')}")
        with contextlib.suppress(ValueError):
            s = json.loads(run.get("settings", "{}"))
            lines.append(
                "settings:  " + ", ".join(f"{k}={v}" for k, v in s.items() if k not in ("out",))
            )
    problems = check_schemas(fi.schemas)
    if problems:
        lines.append(
            f"schemas:   {len(problems)} difference(s) from the installed contract "
            "(replay needs --force):"
        )
        lines += [f"           {p}" for p in problems[:10]]
    else:
        lines.append("schemas:   as installed")
    lines.append("")
    lines.append(f"{'topic':40s} {'messages':>8s}  {'encoding':9s} schema")
    for c in sorted(fi.channels.values(), key=lambda c: (c.kind != "raw", c.topic)):
        lines.append(
            f"{c.topic:40s} {c.messages:>8d}  {c.message_encoding:9s} {c.schema_name or '-'}"
        )
    return "\n".join(lines)
