"""LibraryAssembler: full libraries from ObjectLibrary/2 key libraries and deltas."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.codec import decode, decode_plain, encode
from schemas.errors import WireError
from schemas.library import (
    STREAMS_HELD,
    LibraryAssembler,
    LibraryGapError,
    StaleLibraryError,
    key_library,
)
from schemas.messages import (
    GaussBetaState,
    LibraryObject,
    MappedObject,
    ObjectLibrary,
    ObjectLibraryDelta,
    Tsdf,
)


def tsdf(fill: float) -> Tsdf:
    d = np.full((3, 2, 2), fill, np.float32)
    return Tsdf(origin=[0.0, 0.0, 0.0], voxel_size=0.05, distance=d, weight=np.ones_like(d))


def obj(oid: int, version: int, t: Tsdf | None, consistency: float = 0.5) -> LibraryObject:
    return LibraryObject(
        id=oid,
        class_name="box",
        stationarity=1,
        position=[float(oid), 0.0, 0.2],
        heading=0.0,
        consistency=consistency,
        state=GaussBetaState(mu=0.0, sigma=0.1, alpha=2.0, beta=1.0),
        n_observations=3,
        last_seen=1.0,
        tsdf_version=version,
        tsdf=t,
    )


def msg(seq: int, objects: list[LibraryObject], key: bool = False, stream: str = "s1") -> bytes:
    """An ObjectLibrary/2 as it comes off the wire (encoded; header seq set)."""
    m = ObjectLibraryDelta(
        seq=seq, stamp=0.2 * seq, frame_seq=seq, key=key, stream=stream, objects=objects
    )
    return encode(m)


def feed(a: LibraryAssembler, payload: bytes) -> ObjectLibrary:
    return a.feed(decode(payload, ObjectLibraryDelta))


def fills(lib: ObjectLibrary) -> dict[int, float]:
    return {o.id: float(o.tsdf.distance[0, 0, 0]) for o in lib.objects}


def test_a_key_library_then_deltas_rebuild_every_tsdf() -> None:
    a = LibraryAssembler()
    first = feed(a, msg(0, [obj(1, 1, tsdf(0.1)), obj(2, 2, tsdf(0.2))], key=True))
    assert isinstance(first, ObjectLibrary) and first.schema_ == "ObjectLibrary/1"
    assert fills(first) == {1: pytest.approx(0.1), 2: pytest.approx(0.2)}
    # frame 1: object 2 changed (version 3), object 1 unchanged and sent without TSDF
    second = feed(a, msg(1, [obj(1, 1, None, 0.6), obj(2, 3, tsdf(0.3))]))
    assert fills(second) == {1: pytest.approx(0.1), 2: pytest.approx(0.3)}
    assert second.objects[0].consistency == 0.6  # everything but the TSDF is the delta's
    assert (second.seq, second.frame_seq) == (1, 1) and second.stamp == pytest.approx(0.2)
    # the unchanged TSDF is the very array that came with the key library (no copy)
    assert second.objects[0].tsdf.distance is first.objects[0].tsdf.distance
    assert a.holds == {1: 1, 2: 3}


def test_the_rebuilt_library_is_the_objectlibrary_1_the_mapper_meant() -> None:
    a = LibraryAssembler()
    t1, t2 = tsdf(0.1), tsdf(0.4)
    feed(a, msg(0, [obj(1, 1, t1), obj(2, 2, t2)], key=True))
    got = feed(a, msg(1, [obj(1, 1, None), obj(2, 2, None)]))
    want = ObjectLibrary(
        seq=1,
        stamp=0.2,
        frame_seq=1,
        objects=[
            MappedObject(
                **{k: v for k, v in o.__dict__.items() if k != "tsdf_version"} | {"tsdf": t}
            )
            for o, t in ((obj(1, 1, None), t1), (obj(2, 2, None), t2))
        ],
    )
    assert encode(got) == encode(want)
    # and it decodes as an ObjectLibrary/1 (an outside client may re-publish it)
    assert encode(decode_plain(encode(got), ObjectLibrary)) == encode(want)


def test_a_delta_without_its_base_raises_the_named_gap() -> None:
    a = LibraryAssembler()
    with pytest.raises(LibraryGapError, match="before any key library") as e:
        feed(a, msg(5, [obj(1, 1, None)]))
    assert e.value.kind == "library_gap" and e.value.object_id is None
    feed(a, msg(6, [obj(1, 1, tsdf(0.1))], key=True))
    # object 1 changed in a message this subscriber lost (version 4): never the old TSDF
    with pytest.raises(LibraryGapError, match="object 1: TSDF version 4 not held") as e:
        feed(a, msg(8, [obj(1, 4, None)]))
    assert (e.value.object_id, e.value.tsdf_version) == (1, 4)
    # a new object whose first TSDF was lost
    with pytest.raises(LibraryGapError, match="object 9"):
        feed(a, msg(9, [obj(1, 1, None), obj(9, 5, None)]))
    # nothing held changed on the errors: a delta on what is held still rebuilds
    assert fills(feed(a, msg(10, [obj(1, 1, None)]))) == {1: pytest.approx(0.1)}
    # a key library ends the gap
    assert fills(feed(a, msg(11, [obj(1, 4, tsdf(0.7))], key=True))) == {1: pytest.approx(0.7)}


def test_a_removed_object_is_forgotten() -> None:
    a = LibraryAssembler()
    feed(a, msg(0, [obj(1, 1, tsdf(0.1)), obj(2, 2, tsdf(0.2))], key=True))
    assert [o.id for o in feed(a, msg(1, [obj(2, 2, None)])).objects] == [2]
    with pytest.raises(LibraryGapError, match="object 1"):
        feed(a, msg(2, [obj(1, 1, None), obj(2, 2, None)]))


def test_old_and_repeated_messages_are_stale() -> None:
    a = LibraryAssembler()
    feed(a, msg(3, [obj(1, 1, tsdf(0.1))], key=True))
    feed(a, msg(4, [obj(1, 2, tsdf(0.2))]))
    for seq, key in ((4, False), (2, False), (3, True)):
        with pytest.raises(StaleLibraryError) as e:
            feed(a, msg(seq, [obj(1, 1, tsdf(0.1))], key=key))
        assert e.value.kind == "library_stale"
    # what is held is still the newest
    assert fills(feed(a, msg(5, [obj(1, 2, None)]))) == {1: pytest.approx(0.2)}


def test_a_restarted_mapper_is_a_new_stream() -> None:
    a = LibraryAssembler()
    feed(a, msg(40, [obj(1, 7, tsdf(0.1))], key=True, stream="old"))
    # a restarted mapper counts seq from 0 and versions from scratch: its delta that names
    # (1, 7) must not be rebuilt on the old stream's TSDF
    with pytest.raises(LibraryGapError, match="stream 'new'"):
        feed(a, msg(1, [obj(1, 7, None)], stream="new"))
    got = feed(a, msg(0, [obj(1, 7, tsdf(0.9))], key=True, stream="new"))
    assert fills(got) == {1: pytest.approx(0.9)} and a.stream == "new"
    assert fills(feed(a, msg(1, [obj(1, 7, None)], stream="new"))) == {1: pytest.approx(0.9)}
    a.reset()
    with pytest.raises(LibraryGapError):
        feed(a, msg(2, [obj(1, 7, None)], stream="new"))


def test_a_key_library_must_carry_every_tsdf() -> None:
    bad = ObjectLibraryDelta.model_construct(
        schema_="ObjectLibrary/2",
        seq=0,
        stamp=0.0,
        frame_seq=0,
        wall_time=0.0,
        source="x",
        key=True,
        stream="s",
        objects=[obj(1, 1, None)],
        map_stamp=None,
    )
    with pytest.raises(WireError) as e:
        decode(encode(bad), ObjectLibraryDelta)
    assert e.value.field == "objects.0.tsdf"


def test_key_library_of_a_full_library_round_trips() -> None:
    a = LibraryAssembler()
    full = ObjectLibrary(
        stamp=1.0,
        frame_seq=5,
        map_stamp=0.8,
        objects=[
            MappedObject(
                **{
                    k: v
                    for k, v in obj(3, 0, None).__dict__.items()
                    if k not in ("tsdf_version", "tsdf")
                },
                tsdf=tsdf(0.3),
            )
        ],
    )
    k = key_library(full, "tool", {3: 12})
    assert k.key and k.objects[0].tsdf_version == 12
    assert encode(a.feed(decode(encode(k), ObjectLibraryDelta))) == encode(full)


def test_two_publishers_on_the_key_do_not_break_each_others_deltas() -> None:
    """An outside tool's key libraries between the mapper's deltas: both rebuild."""
    a = LibraryAssembler()
    feed(a, msg(0, [obj(1, 1, tsdf(0.1))], key=True, stream="mapper"))
    tool = feed(a, msg(0, [obj(5, 0, tsdf(0.5))], key=True, stream="tool"))
    assert fills(tool) == {5: pytest.approx(0.5)} and a.stream == "tool"
    back = feed(a, msg(1, [obj(1, 1, None)], stream="mapper"))
    assert fills(back) == {1: pytest.approx(0.1)} and a.stream == "mapper"
    # streams beyond STREAMS_HELD are forgotten, the least recently used first
    for i in range(STREAMS_HELD):
        feed(a, msg(0, [obj(9, 0, tsdf(0.9))], key=True, stream=f"other{i}"))
    with pytest.raises(LibraryGapError, match="without its key library"):
        feed(a, msg(2, [obj(1, 1, None)], stream="mapper"))


def test_the_fast_construction_is_pydantics_model_construct() -> None:
    from schemas.library import _full_object

    o, t = obj(4, 2, None, 0.7), tsdf(0.2)
    fast = _full_object(o, t)
    d = {k: v for k, v in o.__dict__.items() if k != "tsdf_version"} | {"tsdf": t}
    ref = MappedObject.model_construct(**d)
    assert fast == ref and fast.model_fields_set == ref.model_fields_set
    assert list(fast.__dict__) == list(MappedObject.model_fields)
    assert fast.model_dump().keys() == ref.model_dump().keys()
    fast.consistency = 0.1  # an instance of its own: assignment works as on any model
    assert ref.consistency == 0.7 and fast.consistency == 0.1
    assert fast.tsdf is t
