"""The object map as the wire's ObjectLibrary/1: the one export of the map.

Each object becomes a :class:`schemas.messages.MappedObject` whose TSDF carries the
Euclidean estimate of the object's live layer (:func:`.euclidean.euclidean_estimate`,
float32 (nx, ny, nz), metres) and a copy of its weights. Computing and validating a TSDF
costs more than everything else of a frame's export, so a :class:`MapExporter` keeps the
wire TSDF of each object and builds it again only when the object's volume changed (its
``version`` or arrays); an object out of view is published with the very same arrays.
"""

from __future__ import annotations

from schemas.messages import GaussBetaState, MappedObject, ObjectLibrary, Tsdf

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


def wire_object(obj: TrackedObject, tsdf: Tsdf) -> MappedObject:
    """One tracked object on the wire, with its exported ``tsdf``."""
    st = obj.state
    return MappedObject(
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
        tsdf=tsdf,
    )


class MapExporter:
    """Exports an :class:`ObjectMap`, keeping each object's wire TSDF while it is unchanged."""

    def __init__(self) -> None:
        self._tsdfs: dict[int, tuple[_Key, Tsdf]] = {}

    def tsdf(self, obj: TrackedObject) -> Tsdf:
        """The wire TSDF of ``obj``, rebuilt only when its volume changed."""
        t = obj.tsdf
        key: _Key = (t, t.version, t.distance, t.weight)
        hit = self._tsdfs.get(obj.id)
        if hit is not None:
            (was, version, distance, weight), wire = hit
            if was is t and version == t.version and distance is t.distance and weight is t.weight:
                return wire
        wire = wire_tsdf(t)
        self._tsdfs[obj.id] = (key, wire)
        return wire

    def objects(self, objects: ObjectMap) -> list[MappedObject]:
        """Every object of the map on the wire, ordered by id."""
        for oid in [i for i in self._tsdfs if i not in objects.objects]:
            del self._tsdfs[oid]
        ordered = sorted(objects.objects.values(), key=lambda o: o.id)
        return [wire_object(o, self.tsdf(o)) for o in ordered]

    def message(
        self, objects: ObjectMap, stamp: float, frame_seq: int, map_stamp: float | None = None
    ) -> ObjectLibrary:
        """ObjectLibrary/1 of the map as it stands (the header is the publisher's).

        ``stamp``, ``frame_seq``: of the frame answered; ``map_stamp``: sim time of the
        newest observation integrated (None: none yet).
        """
        return ObjectLibrary(
            stamp=float(stamp),
            frame_seq=frame_seq,
            map_stamp=map_stamp,
            objects=self.objects(objects),
        )
