"""The object map as the wire's ObjectLibrary/2: the one export of the map.

Each object becomes a :class:`schemas.messages.LibraryObject` whose TSDF carries the
Euclidean estimate of the object's live layer (:func:`.euclidean.euclidean_estimate`,
float32 (nx, ny, nz), metres) and a copy of its weights. Computing and validating a TSDF
costs more than everything else of a frame's export, so a :class:`MapExporter` keeps the
wire TSDF of each object and builds it again only when the object's volume changed (its
``version`` or arrays); an object out of view is published with the very same arrays.

TSDF versions: a rebuilt wire TSDF that differs from the one kept (any voxel's distance
or weight, origin or voxel size) takes the next number of one counter for the whole map,
so ``(id, tsdf_version)`` names one TSDF within the exporter's ``stream`` (a fresh random
token per exporter, i.e. per mapper start, restart, restore or reset). A delta library
carries the TSDF of an object only when its version differs from the one the previous
library sent; a key library carries every TSDF.
"""

from __future__ import annotations

import secrets

import numpy as np

from schemas.messages import GaussBetaState, LibraryObject, ObjectLibraryDelta, Tsdf

from .euclidean import euclidean_estimate
from .fusion import TsdfVolume
from .integration import ObjectMap, TrackedObject

_Key = tuple[TsdfVolume, int, object, object]
"""(volume, version, distance array, weight array) a wire TSDF was built from."""


def wire_tsdf(t: TsdfVolume) -> Tsdf:
    """The exported TSDF of a volume (Euclidean distances, weights copied), read-only."""
    distance = euclidean_estimate(t.distance, t.weight, t.voxel_size)
    weight = t.weight.copy()
    for array in (distance, weight):
        array.setflags(write=False)
    return Tsdf(
        origin=[float(v) for v in t.origin],
        voxel_size=float(t.voxel_size),
        distance=distance,
        weight=weight,
    )


def same_tsdf(a: Tsdf, b: Tsdf) -> bool:
    """Whether two wire TSDFs are the same TSDF (geometry and every voxel, bit for bit)."""
    return (
        a.origin == b.origin
        and a.voxel_size == b.voxel_size
        and a.distance.shape == b.distance.shape
        and np.array_equal(a.distance, b.distance)
        and np.array_equal(a.weight, b.weight)
    )


def wire_object(obj: TrackedObject, version: int, tsdf: Tsdf | None) -> LibraryObject:
    """One tracked object on the wire: TSDF ``version``, its ``tsdf`` or None (unchanged)."""
    st = obj.state
    return LibraryObject(
        id=obj.id,
        class_name=obj.class_name,
        stationarity=1 if obj.stationarity else 0,
        position=[float(v) for v in obj.position],
        heading=float(obj.heading),
        consistency=float(st.expected_v),
        state=GaussBetaState(
            mu=float(st.mu), sigma=float(st.sigma), alpha=float(st.alpha), beta=float(st.beta)
        ),
        n_observations=int(obj.n_observations),
        last_seen=float(obj.last_seen),
        tsdf_version=version,
        tsdf=tsdf,
    )


class MapExporter:
    """Exports an :class:`ObjectMap` as ObjectLibrary/2, a TSDF only when it changed.

    ``stream`` is drawn here; the first library exported is a key library, and so is
    the first one of a map that replaced the one exported before (a restore).
    """

    def __init__(self, stream: str | None = None) -> None:
        self.stream = stream or secrets.token_hex(8)
        self._tsdfs: dict[int, tuple[_Key, Tsdf, int]] = {}
        self._versions = 0
        self._sent: dict[int, int] | None = None
        """Object id -> TSDF version of the previous library (None: nothing sent yet)."""
        self._map: ObjectMap | None = None

    def tsdf(self, obj: TrackedObject) -> tuple[int, Tsdf]:
        """The TSDF version and wire TSDF of ``obj``, rebuilt only when its volume changed.

        The version moves only when the rebuilt TSDF differs from the one kept.
        """
        t = obj.tsdf
        key: _Key = (t, t.version, t.distance, t.weight)
        hit = self._tsdfs.get(obj.id)
        if hit is not None:
            (was, version, distance, weight), wire, number = hit
            if was is t and version == t.version and distance is t.distance and weight is t.weight:
                return number, wire
        new = wire_tsdf(t)
        if hit is not None and same_tsdf(hit[1], new):
            self._tsdfs[obj.id] = (key, hit[1], hit[2])
            return hit[2], hit[1]
        self._versions += 1
        self._tsdfs[obj.id] = (key, new, self._versions)
        return self._versions, new

    def objects(self, objects: ObjectMap, key: bool = True) -> list[LibraryObject]:
        """Every object of the map on the wire, ordered by id (every TSDF when ``key``)."""
        for oid in [i for i in self._tsdfs if i not in objects.objects]:
            del self._tsdfs[oid]
        sent = {} if self._sent is None else self._sent
        out: list[LibraryObject] = []
        for o in sorted(objects.objects.values(), key=lambda o: o.id):
            version, tsdf = self.tsdf(o)
            out.append(wire_object(o, version, tsdf if key or sent.get(o.id) != version else None))
        self._sent = {o.id: o.tsdf_version for o in out}
        return out

    def message(
        self,
        objects: ObjectMap,
        stamp: float,
        frame_seq: int,
        map_stamp: float | None = None,
        key: bool = False,
    ) -> ObjectLibraryDelta:
        """ObjectLibrary/2 of the map as it stands (the header is the publisher's).

        ``stamp``, ``frame_seq``: of the frame answered; ``map_stamp``: sim time of the
        newest observation integrated (None: none yet); ``key``: a key library (it is one
        anyway when nothing was exported yet or ``objects`` is another map than before).
        """
        key = key or self._sent is None or objects is not self._map
        self._map = objects
        return ObjectLibraryDelta(
            stamp=float(stamp),
            frame_seq=frame_seq,
            map_stamp=map_stamp,
            key=key,
            stream=self.stream,
            objects=self.objects(objects, key),
        )
