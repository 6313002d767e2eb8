"""MCAP files of the wire: the writer, a crash-tolerant reader, ``info`` and the schema check.

Layout of a semnav file (MCAP spec, chunked, zstd, message indexes and summary):

* one channel per key, topic = the full key (``semnav/sim/frame``), ``message_encoding``
  ``msgpack``, the payload bytes exactly as they came over the wire; its schema is the
  pydantic model's JSON Schema (``encoding`` ``jsonschema``, ``name`` the model's
  ``"<Name>/<version>"``). Channel metadata: ``key`` (the suffix after the namespace) and
  ``semnav.kind = raw``. A key outside the contract is recorded without a schema (id 0).
* ``log_time`` = receive time, ``publish_time`` = the header's ``wall_time``, both Unix
  nanoseconds; ``sequence`` = the header's ``seq`` (modulo 2^32).
* viewer channels (``semnav.kind = viewer``, topics under ``<ns>/viewer/``): Foxglove's
  protobuf schemas as foxglove-sdk writes them (``foxglove.RawImage`` ...,
  ``encoding`` ``protobuf``, the schema's FileDescriptorSet), see :mod:`.viewer`.
* metadata records: ``semnav.recording`` (namespace, keys, start), ``semnav.run``
  (scenario and settings, when a run wrote the file), and at the end ``semnav.time``
  (the clock and the header stamps, i.e. simulation time, of the frames: log times are
  wall time, which in lockstep is not simulation time) and ``semnav.recorder`` (counts).

A chunk is written to the file as soon as it is full or ``flush_seconds`` old, each
with one ``write`` on an unbuffered file, so a writer killed with SIGKILL leaves every
finished chunk readable: :func:`read_raw` and :func:`info` read such a file record by
record up to where it was cut, and say that it was (``truncated``).
"""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import InvalidMagic, McapError
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema, Statistics
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from schemas.keys import schema_for
from schemas.messages import BY_SCHEMA
from schemas.messages import Message as WireMessage
from services.recorder.errors import RecordingError

RAW_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
KIND_RAW = "raw"
KIND_VIEWER = "viewer"
LIBRARY = "semnav recorder (mcap python)"
IGNORED_SCHEMA_KEYS = frozenset({"title", "description", "examples"})
"""JSON Schema keywords that document but do not constrain; a change there is no mismatch."""


@cache
def json_schema(model: type[WireMessage]) -> bytes:
    """The model's JSON Schema as stored in a file (UTF-8 JSON, sorted keys)."""
    schema = model.model_json_schema(by_alias=True)
    return json.dumps(schema, sort_keys=True).encode()


def model_of(suffix: str) -> type[WireMessage] | None:
    """The contract's model of a key suffix, or None for a key outside the contract."""
    try:
        return schema_for(suffix)
    except KeyError:
        return None


class _Unbuffered:
    """A file that writes each record batch straight to the OS (one write call each), so
    that what the writer finished is in the file even if the process is killed.
    """

    def __init__(self, path: Path, overwrite: bool) -> None:
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        self._fd = os.open(path, flags, 0o644)
        self._pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        os.close(self._fd)


@dataclass
class WriterStats:
    messages: int = 0
    raw: int = 0
    viewer: int = 0
    chunks_flushed_by_time: int = 0
    bytes_in: int = 0


class McapSink:
    """Writes one semnav MCAP file. Not thread-safe: one thread writes (the recorder's).

    ``chunk_size`` bytes (uncompressed) per chunk, ``flush_seconds`` the longest a
    message waits in memory before its chunk is written. Raises FileExistsError if
    ``path`` exists and not ``overwrite``.
    """

    def __init__(
        self,
        path: Path,
        *,
        namespace: str,
        chunk_size: int = 4 << 20,
        compression: str = "zstd",
        flush_seconds: float = 1.0,
        overwrite: bool = False,
        clock: Any = time.monotonic,
    ) -> None:
        self.path = Path(path)
        self.namespace = namespace
        self._file = _Unbuffered(self.path, overwrite)
        comp = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }[compression]
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp)  # type: ignore[arg-type]
        self._writer.start(profile="", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._flush_seconds = flush_seconds
        self._clock = clock
        self._pending_since: float | None = None
        self.stats = WriterStats()
        self.closed = False

    def _schema_id(self, name: str, encoding: str, data: bytes) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._writer.register_schema(name=name, encoding=encoding, data=data)
            self._schemas[name] = sid
        return sid

    def _raw_channel(self, suffix: str) -> int:
        topic = f"{self.namespace}/{suffix}"
        cid = self._channels.get(topic)
        if cid is None:
            model = model_of(suffix)
            sid = (
                0
                if model is None
                else self._schema_id(model.SCHEMA, SCHEMA_ENCODING, json_schema(model))
            )
            cid = self._writer.register_channel(
                topic=topic,
                message_encoding=RAW_ENCODING,
                schema_id=sid,
                metadata={"key": suffix, "semnav.kind": KIND_RAW},
            )
            self._channels[topic] = cid
        return cid

    def _viewer_channel(self, topic: str, schema_name: str, schema_data: bytes) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schema_id(schema_name, "protobuf", schema_data)
            cid = self._writer.register_channel(
                topic=topic,
                message_encoding="protobuf",
                schema_id=sid,
                metadata={"semnav.kind": KIND_VIEWER},
            )
            self._channels[topic] = cid
        return cid

    def raw(self, suffix: str, payload: bytes, log_ns: int, publish_ns: int, seq: int) -> None:
        """One wire message on key ``<namespace>/<suffix>``, as received."""
        cid = self._raw_channel(suffix)
        self._writer.add_message(
            channel_id=cid,
            log_time=log_ns,
            data=payload,
            publish_time=publish_ns,
            sequence=seq % (1 << 32),
        )
        self.stats.raw += 1
        self._added(len(payload))

    def viewer(
        self,
        topic: str,
        schema_name: str,
        schema_data: bytes,
        data: bytes,
        log_ns: int,
        publish_ns: int,
    ) -> None:
        """One protobuf viewer message on ``<namespace>/viewer/<topic>``."""
        cid = self._viewer_channel(f"{self.namespace}/viewer/{topic}", schema_name, schema_data)
        self._writer.add_message(
            channel_id=cid, log_time=log_ns, data=data, publish_time=publish_ns
        )
        self.stats.viewer += 1
        self._added(len(data))

    def _added(self, n: int) -> None:
        self.stats.messages += 1
        self.stats.bytes_in += n
        if self._pending_since is None:
            self._pending_since = self._clock()

    def tick(self) -> None:
        """Write the chunk in progress if its oldest message waited ``flush_seconds``."""
        if (
            self._pending_since is not None
            and self._clock() - self._pending_since >= self._flush_seconds
        ):
            self._writer.flush()  # type: ignore[no-untyped-call]
            self._pending_since = None
            self.stats.chunks_flushed_by_time += 1

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._writer.add_metadata(name, dict(data))

    def close(self) -> None:
        """Finish the file: last chunk, indexes, summary, footer; then fsync it."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]
            self._file.fsync()
        finally:
            self._file.close()


# --- reading ------------------------------------------------------------------------------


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
        return sum(c.messages for c in self.channels.values())

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def as_dict(self) -> dict[str, Any]:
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
    """The file's messages in file order (receive order), optionally only ``topics`` and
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
    """Channels with message counts, time range, metadata, schemas; reads the whole file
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


# --- schema check ---------------------------------------------------------------------------


def _resolve(node: Any, root: Mapping[str, Any]) -> Any:
    while isinstance(node, Mapping) and "$ref" in node:
        ref = str(node["$ref"])
        if not ref.startswith("#/$defs/"):
            break
        node = root.get("$defs", {}).get(ref.removeprefix("#/$defs/"), {})
    return node


def _diff(
    a: Any,
    b: Any,
    ra: Mapping[str, Any],
    rb: Mapping[str, Any],
    where: str,
    out: list[str],
    depth: int = 0,
) -> None:
    a, b = _resolve(a, ra), _resolve(b, rb)
    if depth > 32:
        return
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        for k in sorted(set(a) | set(b)):
            if k in IGNORED_SCHEMA_KEYS or k == "$defs":
                continue
            if k == "properties":
                pa, pb = a.get(k, {}), b.get(k, {})
                for name in sorted(set(pa) | set(pb)):
                    here = f"{where}.{name}" if where else name
                    if name not in pb:
                        out.append(f"field {here}: in the file, not installed")
                    elif name not in pa:
                        out.append(f"field {here}: installed, not in the file")
                    else:
                        _diff(pa[name], pb[name], ra, rb, here, out, depth + 1)
            elif k not in b or k not in a:
                out.append(
                    f"field {where or '<message>'}: '{k}' "
                    f"{'only in the file' if k in a else 'only installed'}"
                )
            else:
                sub = where
                if k in ("items", "prefixItems", "anyOf", "oneOf", "allOf"):
                    sub = where  # same field, a nested part of its type
                if isinstance(a[k], Mapping | list) or isinstance(b[k], Mapping | list):
                    _diff(a[k], b[k], ra, rb, sub, out, depth + 1)
                elif a[k] != b[k]:
                    out.append(
                        f"field {where or '<message>'}: {k} is {a[k]!r} in the file, "
                        f"{b[k]!r} installed"
                    )
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(
                f"field {where or '<message>'}: {len(a)} alternatives/items in the "
                f"file, {len(b)} installed"
            )
            return
        for x, y in zip(a, b, strict=True):
            _diff(x, y, ra, rb, where, out, depth + 1)
    elif a != b:
        out.append(f"field {where or '<message>'}: {a!r} in the file, {b!r} installed")


def schema_differences(recorded: Mapping[str, Any], installed: Mapping[str, Any]) -> list[str]:
    """Where two JSON Schemas of one message differ, each as ``field <path>: ...``
    (documentation keywords ignored).
    """
    out: list[str] = []
    _diff(recorded, installed, recorded, installed, "", out)
    return out


def check_schemas(file_schemas: Mapping[str, bytes]) -> list[str]:
    """Every difference between a file's message schemas and the installed contract, as
    ``<Schema>: field <path>: ...``; a schema the installed contract lacks is one too.
    """
    problems: list[str] = []
    for name, data in sorted(file_schemas.items()):
        if name.startswith("foxglove."):
            continue
        model = BY_SCHEMA.get(name)
        if model is None:
            problems.append(f"{name}: not a message of the installed contract")
            continue
        try:
            recorded = json.loads(data)
        except ValueError:
            problems.append(f"{name}: the file's schema is not JSON")
            continue
        installed = json.loads(json_schema(model))
        problems += [f"{name}: {d}" for d in schema_differences(recorded, installed)]
    return problems
