"""The mapper's snapshot file: its header, readable without the mapper (docs/wire.md).

A snapshot is one msgpack map ``{format, version, crc32, payload, header}``; ``payload``
(bytes, CRC-32 checked) is the library, ``header`` (a plain map) says what the library is
of and where it stands, so that whoever starts a run can check a file before resuming from
it (``semnav run --resume-map FILE``, ``semnav up --resume-map``) without decoding the
TSDFs. Header fields: ``scenario`` (the scenario identity, :func:`scenario_identity`, or ""
when the mapper was not told), ``run_id`` (the stack start that wrote it), ``frame_seq`` and
``stamp`` (the last frame integrated, -1 / 0.0 before any), ``frame_count`` (frames
integrated in all), ``journal_seq`` (the last journal entry the library contains) and
``objects`` (how many).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import msgpack
from pydantic import BaseModel, ConfigDict, Field, ValidationError

SNAPSHOT_FORMAT = "semnav.mapper.snapshot"
SNAPSHOT_VERSION = 2
UNKNOWN_SCENARIO = ""


class SnapshotHeaderError(ValueError):
    """A snapshot's header is missing, malformed or does not fit the run resuming it."""


class SnapshotHeader(BaseModel):
    """What a snapshot is of (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    scenario: str = Field(description="scenario identity, '' if unknown")
    run_id: str = Field(description="id of the stack start that wrote the snapshot")
    frame_seq: int = Field(ge=-1, description="frame_seq of the last frame integrated")
    stamp: float = Field(allow_inf_nan=False, description="its simulation time, s")
    frame_count: int = Field(ge=0, description="frames integrated in all")
    journal_seq: int = Field(ge=0, description="last journal entry contained")
    objects: int = Field(ge=0, description="objects in the library")


def scenario_identity(name: str, world: Any) -> str:
    """``NAME@sha256:HEX16``: a scenario's name and a hash of what the map is of.

    ``world``: the scenario's objects and scripted events as plain data (JSON-able, e.g.
    ``model_dump(mode="json", by_alias=True)`` of both). Two files that place the same
    objects and script the same events under one name are the same scenario for a map;
    the robot's start, the goal and settings defaults are not part of it.
    """
    text = json.dumps(world, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return f"{name}@sha256:{hashlib.sha256(text.encode()).hexdigest()[:16]}"


def describe(scenario: str) -> str:
    """A scenario identity for messages ('an unknown scenario' for '')."""
    return repr(scenario) if scenario else "an unknown scenario"


def header_of(data: bytes) -> SnapshotHeader:
    """The header of snapshot bytes (the payload is not decoded or checked here)."""
    try:
        outer = msgpack.unpackb(data, raw=False)
    except Exception as exc:  # msgpack raises several unrelated types
        raise SnapshotHeaderError(f"not a snapshot (not valid msgpack: {exc})") from exc
    if not isinstance(outer, dict) or outer.get("format") != SNAPSHOT_FORMAT:
        raise SnapshotHeaderError("not a mapper snapshot (format field)")
    if outer.get("version") != SNAPSHOT_VERSION:
        raise SnapshotHeaderError(
            f"snapshot version {outer.get('version')!r} unsupported (expected {SNAPSHOT_VERSION})"
        )
    try:
        return SnapshotHeader.model_validate(outer.get("header"))
    except ValidationError as exc:
        raise SnapshotHeaderError(f"snapshot header malformed: {exc}") from exc


def read_header(path: Path | str) -> SnapshotHeader:
    """The header of the snapshot file at ``path``; SnapshotHeaderError if there is none."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SnapshotHeaderError(f"cannot read the snapshot {path}: {exc}") from exc
    try:
        return header_of(data)
    except SnapshotHeaderError as exc:
        raise SnapshotHeaderError(f"{path}: {exc}") from exc


def check_resume(header: SnapshotHeader, scenario: str, path: Path | str) -> None:
    """Refuse to resume a run of ``scenario`` from a snapshot of another scenario."""
    if header.scenario != scenario:
        raise SnapshotHeaderError(
            f"the map {path} belongs to scenario {describe(header.scenario)}, this run is "
            f"{describe(scenario)}: refusing to resume from it (start without --resume-map "
            f"for an empty map)"
        )
