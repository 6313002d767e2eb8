"""MCAP files of the wire: their layout and the writer.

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
finished chunk readable: :mod:`.reader` reads such a file record by record up to where
it was cut, and says that it was (``truncated``).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from schemas.keys import schema_for
from schemas.messages import Message as WireMessage

RAW_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
KIND_RAW = "raw"
KIND_VIEWER = "viewer"
LIBRARY = "semnav recorder (mcap python)"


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
    """A file whose every write goes straight to the OS.

    A file that writes each record batch straight to the OS (one write call each), so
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
    """Counts of a writer: messages (raw, viewer), chunks flushed by time, bytes in."""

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
        """Add a metadata record ``name`` (string keys and values) to the file."""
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
