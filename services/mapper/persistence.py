"""Snapshots of the object map: one msgpack file, CRC-checked, written atomically.

Layout (``schemas.snapshot``, docs/wire.md): the outer map ``{format, version, header,
crc32, payload}``; ``payload`` is the msgpack map ``{next_id, frame_count, stamp,
settings, objects}``, each object with its Gauss-Beta state, pose and TSDF volume (live
and reference layers). Arrays are the wire's array maps ``{dtype, shape, data}``
(:class:`schemas.arrays.ArraySpec`, the same codec as every message), so a snapshot
written before this module existed reads byte for byte the same.
"""

from __future__ import annotations

import os
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import msgpack
import numpy as np
from pydantic import TypeAdapter, ValidationError

from schemas.arrays import ArraySpec
from schemas.snapshot import (
    SNAPSHOT_FORMAT,
    SNAPSHOT_VERSION,
    SnapshotHeader,
    SnapshotHeaderError,
    header_of,
)

from .config import MapperSettings, TsdfGeometry
from .consistency import GaussBeta
from .errors import SnapshotError
from .fusion import TsdfVolume
from .integration import ObjectMap, TrackedObject

_VECTOR = ArraySpec("<f8", 1, (3,))
_INDEX = ArraySpec("<i8", 1, (3,))
_GRID = ArraySpec("<f4", 3)
_WEIGHTS = ArraySpec("<f4", 3, min_value=0.0)
_READERS = {
    spec: TypeAdapter(Annotated[np.ndarray, spec]) for spec in (_VECTOR, _INDEX, _GRID, _WEIGHTS)
}


@dataclass(frozen=True)
class LoadResult:
    """Outcome of :func:`load_map`."""

    objects: ObjectMap
    status: Literal["loaded", "missing", "corrupt"]
    reason: str = ""
    moved_to: Path | None = None
    header: SnapshotHeader | None = None
    """The loaded snapshot's header (schemas.snapshot)."""
    saved_settings: dict[str, Any] | None = None
    """The settings of the map that was saved (``MapperSettings`` as JSON data)."""


def default_header(objects: ObjectMap) -> SnapshotHeader:
    """A header saying only what the map knows (no scenario, run or frame_seq)."""
    return SnapshotHeader(
        scenario="",
        run_id="",
        frame_seq=-1,
        stamp=objects.stamp,
        frame_count=objects.frame_count,
        journal_seq=0,
        objects=len(objects),
    )


def snapshot_bytes(objects: ObjectMap, header: SnapshotHeader | None = None) -> bytes:
    """The whole map as snapshot bytes.

    ``header`` (schemas.snapshot: scenario, run, frame; default :func:`default_header`)
    is readable on its own; the payload carries the map's settings and is CRC-32 checked.
    """
    header = default_header(objects) if header is None else header
    payload = {
        "next_id": objects.next_id,
        "frame_count": objects.frame_count,
        "stamp": objects.stamp,
        "settings": objects.settings.model_dump(mode="json"),
        "objects": [_object_to_dict(o) for o in objects.objects.values()],
    }
    body = msgpack.packb(payload, use_bin_type=True)
    outer = {
        "format": SNAPSHOT_FORMAT,
        "version": SNAPSHOT_VERSION,
        "header": header.model_dump(),
        "crc32": zlib.crc32(body),
        "payload": body,
    }
    data: bytes = msgpack.packb(outer, use_bin_type=True)
    return data


def load_snapshot(
    data: bytes, settings: MapperSettings | None = None
) -> tuple[ObjectMap, SnapshotHeader, dict[str, Any]]:
    """(map, header, saved settings as JSON data) of snapshot bytes.

    Raises :class:`SnapshotError` naming what is wrong.
    """
    try:
        header = header_of(data)
    except SnapshotHeaderError as exc:
        raise SnapshotError(str(exc)) from exc
    outer = msgpack.unpackb(data, raw=False)  # valid: header_of parsed it
    body = outer.get("payload")
    if not isinstance(body, bytes) or zlib.crc32(body) != outer.get("crc32"):
        raise SnapshotError("snapshot payload fails its crc32 check")
    try:
        payload = msgpack.unpackb(body, raw=False)
        objects = ObjectMap(settings)
        objects.next_id = int(payload["next_id"])
        objects.frame_count = int(payload["frame_count"])
        objects.stamp = float(payload["stamp"])
        saved = payload["settings"]
        if not isinstance(saved, dict):
            raise TypeError("settings is not a map")
        for raw in payload["objects"]:
            obj = _object_from_dict(raw, objects.settings)
            objects.objects[obj.id] = obj
    except SnapshotError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise SnapshotError(f"snapshot payload malformed: {exc!r}") from exc
    if objects.objects and objects.next_id <= max(objects.objects):
        raise SnapshotError("snapshot next_id is not above every object id")
    if objects.frame_count != header.frame_count or len(objects) != header.objects:
        raise SnapshotError("snapshot header does not match its payload")
    return objects, header, saved


def save_atomic(objects: ObjectMap, path: Path | str, header: SnapshotHeader | None = None) -> Path:
    """Write the map's snapshot to ``path`` atomically (:func:`write_atomic`)."""
    return write_atomic(path, snapshot_bytes(objects, header))


def write_atomic(path: Path | str, data: bytes) -> Path:
    """Write ``data`` into ``path`` atomically; returns the path.

    Temp file in the same directory, fsync, rename, fsync of the directory: whenever the
    process dies, ``path`` holds the old or the new bytes.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return path


def load_map(path: Path | str, settings: MapperSettings | None = None) -> LoadResult:
    """Restore a map from the snapshot at ``path``.

    Missing file: an empty map, status "missing". Corrupt file: it is moved aside to
    ``<path>.corrupt-<unix time>`` and an empty map returned with status "corrupt" and
    the reason; it is never loaded.
    """
    path = Path(path)
    if not path.exists():
        return LoadResult(ObjectMap(settings), "missing", f"{path} does not exist")
    try:
        objects, header, saved = load_snapshot(path.read_bytes(), settings)
    except SnapshotError as exc:
        moved = path.with_name(f"{path.name}.corrupt-{int(time.time())}")
        os.replace(path, moved)
        return LoadResult(ObjectMap(settings), "corrupt", str(exc), moved)
    return LoadResult(objects, "loaded", header=header, saved_settings=saved)


# ----------------------------------------------------------------- encoding
def _array(m: Any, spec: ArraySpec, name: str) -> np.ndarray:
    """The array of a snapshot's array map (a copy, writable); SnapshotError names ``name``."""
    if not isinstance(m, dict):
        raise SnapshotError(f"snapshot array {name!r} malformed: not an array map")
    try:
        return np.array(_READERS[spec].validate_python(m))
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        raise SnapshotError(f"snapshot array {name!r} malformed: {err['msg']}") from None


def _object_to_dict(obj: TrackedObject) -> dict[str, Any]:
    t = obj.tsdf
    return {
        "id": obj.id,
        "class_name": obj.class_name,
        "stationarity": obj.stationarity,
        "state": {
            "mu": obj.state.mu,
            "sigma2": obj.state.sigma2,
            "alpha": obj.state.alpha,
            "beta": obj.state.beta,
        },
        "created": obj.created,
        "last_seen": obj.last_seen,
        "n_observations": obj.n_observations,
        "n_updates": obj.n_updates,
        "heading": obj.heading,
        "position": _VECTOR.to_wire(obj.position),
        "lower": _VECTOR.to_wire(obj.lower),
        "upper": _VECTOR.to_wire(obj.upper),
        "last_delta": obj.last_delta,
        "tsdf": {
            "voxel_size": t.voxel_size,
            "truncation": t.truncation,
            "max_weight": t.max_weight,
            "truncation_behind": t.truncation_behind,
            "freeze_weight": t.freeze_weight,
            "origin_index": _INDEX.to_wire(t.origin_index),
            "distance": _GRID.to_wire(t.distance),
            "weight": _WEIGHTS.to_wire(t.weight),
            "ref_distance": _GRID.to_wire(t.ref_distance),
            "ref_weight": _WEIGHTS.to_wire(t.ref_weight),
        },
    }


def _tsdf_from_dict(t: Any, name: str, settings: MapperSettings) -> TsdfVolume:
    geometry = TsdfGeometry(
        voxel_size=float(t["voxel_size"]),
        truncation=float(t["truncation"]),
        truncation_behind=float(t["truncation_behind"]),
        max_weight=float(t["max_weight"]),
        freeze_weight=float(t["freeze_weight"]),
        max_voxels=settings.max_voxels_per_object,
    )
    return TsdfVolume.from_arrays(
        geometry,
        _array(t["origin_index"], _INDEX, f"{name}.origin_index"),
        _array(t["distance"], _GRID, f"{name}.distance"),
        _array(t["weight"], _WEIGHTS, f"{name}.weight"),
        _array(t["ref_distance"], _GRID, f"{name}.ref_distance"),
        _array(t["ref_weight"], _WEIGHTS, f"{name}.ref_weight"),
    )


def _object_from_dict(raw: Any, settings: MapperSettings) -> TrackedObject:
    oid = raw["id"]
    tsdf = _tsdf_from_dict(raw["tsdf"], f"objects[{oid}].tsdf", settings)
    st = raw["state"]
    state = GaussBeta(float(st["mu"]), float(st["sigma2"]), float(st["alpha"]), float(st["beta"]))
    if not (state.sigma2 > 0 and state.alpha > 0 and state.beta > 0):
        raise SnapshotError(f"snapshot objects[{oid}].state is not a valid Gauss-Beta state")
    stationarity = int(raw["stationarity"])
    if stationarity not in (0, 1):
        raise SnapshotError(f"snapshot objects[{oid}].stationarity is {stationarity}")
    last_delta = raw["last_delta"]
    return TrackedObject(
        id=int(oid),
        class_name=str(raw["class_name"]),
        stationarity=stationarity,
        state=state,
        tsdf=tsdf,
        created=float(raw["created"]),
        last_seen=float(raw["last_seen"]),
        n_observations=int(raw["n_observations"]),
        n_updates=int(raw["n_updates"]),
        position=_array(raw["position"], _VECTOR, f"objects[{oid}].position"),
        heading=float(raw["heading"]),
        lower=_array(raw["lower"], _VECTOR, f"objects[{oid}].lower"),
        upper=_array(raw["upper"], _VECTOR, f"objects[{oid}].upper"),
        last_delta=None if last_delta is None else float(last_delta),
    )
