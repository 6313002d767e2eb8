"""Full object libraries from the ObjectLibrary/2 stream (the one decoder for clients).

The mapper publishes ``mapper/objects`` as ObjectLibrary/2
(:class:`~schemas.messages.ObjectLibraryDelta`): every object every frame, but its TSDF
only when it changed, referred to by ``(id, tsdf_version)`` otherwise, with a key
library (every TSDF) every ``key_every`` frames, after a start, restart, restore or
reset, and on the next frame after a :class:`~schemas.messages.LibraryRequest`.
:class:`LibraryAssembler` turns that stream back into full libraries: the
ObjectLibrary/1 (:class:`~schemas.messages.ObjectLibrary`) each message stands for,
with that message's header. Every semnav subscriber of the library uses it at its bus
edge, and so can any outside client::

    assembler = LibraryAssembler()
    try:
        library = assembler.feed(decode(payload, ObjectLibraryDelta))
    except LibraryGapError:
        ...  # publish a LibraryRequest; the next library will be a key library
    except StaleLibraryError:
        ...  # an older message than one already rebuilt: drop it

A delta is rebuilt only from the key library or deltas of its own stream; when it
refers to a TSDF version the assembler does not hold (the subscriber started late or
lost a message, the mapper restarted) :meth:`LibraryAssembler.feed` raises
:class:`LibraryGapError` instead of passing an older TSDF off as the current one, and
keeps what it holds, so a later delta that refers only to held versions is rebuilt.
"""

from __future__ import annotations

from collections.abc import Mapping

from schemas.messages import LibraryObject, MappedObject, ObjectLibrary, ObjectLibraryDelta, Tsdf


class LibraryStreamError(ValueError):
    """An ObjectLibrary/2 that cannot be rebuilt into a full library.

    Attributes:
        seq: the message's header ``seq``.
        kind: a short, bounded-cardinality label for a counter.
    """

    kind = "library_stream"

    def __init__(self, seq: int, reason: str) -> None:
        super().__init__(f"library seq {seq}: {reason}")
        self.seq = seq
        self.reason = reason


class LibraryGapError(LibraryStreamError):
    """A delta refers to a TSDF the assembler does not hold: ask for a key library.

    ``object_id``/``tsdf_version`` name the missing TSDF (None when the whole base is
    missing: no key library yet, or one of another stream).
    """

    kind = "library_gap"

    def __init__(
        self, seq: int, reason: str, object_id: int | None = None, tsdf_version: int | None = None
    ) -> None:
        super().__init__(seq, reason)
        self.object_id = object_id
        self.tsdf_version = tsdf_version


class StaleLibraryError(LibraryStreamError):
    """A message of the current stream no newer (by ``seq``) than one already rebuilt."""

    kind = "library_stale"


STREAMS_HELD = 4
"""Streams whose TSDFs an assembler holds at once (the newest used)."""


class LibraryAssembler:
    """Rebuilds full libraries from ObjectLibrary/2 messages, fed in arrival order.

    Holds, per stream, the TSDFs of the newest library rebuilt from it (one per object,
    with its version) and that library's ``seq``, for the :data:`STREAMS_HELD` streams
    used last: a second publisher on the key (an outside tool beside the mapper) does
    not break the mapper's deltas, and a restarted mapper's old stream is soon
    forgotten. Pure (no bus); not thread-safe (feed it from one thread). The TSDFs of a
    rebuilt library are the very arrays of the message that carried them (read-only
    when decoded from the wire), shared by later libraries while the object's TSDF is
    unchanged.
    """

    def __init__(self) -> None:
        self._streams: dict[str, tuple[int, dict[int, tuple[int, Tsdf]]]] = {}
        self._newest: str | None = None

    @property
    def stream(self) -> str | None:
        """The stream of the newest library rebuilt (None before the first key library)."""
        return self._newest

    @property
    def holds(self) -> Mapping[int, int]:
        """Object id -> the TSDF version held for it, in the newest library's stream."""
        if self._newest is None:
            return {}
        return {oid: v for oid, (v, _) in self._streams[self._newest][1].items()}

    def reset(self) -> None:
        """Forget everything held (the next library must be a key library)."""
        self._streams, self._newest = {}, None

    def feed(self, msg: ObjectLibraryDelta) -> ObjectLibrary:
        """The full library ``msg`` stands for; raises LibraryGapError or StaleLibraryError.

        A key library is always rebuilt (it starts its stream afresh, unless that stream
        already had a library at least as new); a delta only on the key library of its
        own stream and the messages after it. On an error nothing held changes.
        """
        held_stream = self._streams.get(msg.stream)
        if held_stream is not None and msg.seq <= held_stream[0]:
            raise StaleLibraryError(
                msg.seq, f"not newer than library seq {held_stream[0]} of stream {msg.stream!r}"
            )
        if not msg.key and held_stream is None:
            if self._newest is None:
                raise LibraryGapError(msg.seq, "a delta before any key library")
            raise LibraryGapError(
                msg.seq,
                f"a delta of stream {msg.stream!r} without its key library (the key "
                f"library held is of {self._newest!r}: the mapper restarted or reset)",
            )
        held = {} if held_stream is None or msg.key else held_stream[1]
        tsdfs: dict[int, tuple[int, Tsdf]] = {}
        objects: list[MappedObject] = []
        for o in msg.objects:
            tsdf = o.tsdf
            if tsdf is None:
                have = held.get(o.id)
                if have is None or have[0] != o.tsdf_version:
                    what = "none" if have is None else f"version {have[0]}"
                    raise LibraryGapError(
                        msg.seq,
                        f"object {o.id}: TSDF version {o.tsdf_version} not held ({what})",
                        o.id,
                        o.tsdf_version,
                    )
                tsdf = have[1]
            tsdfs[o.id] = (o.tsdf_version, tsdf)
            objects.append(_full_object(o, tsdf))
        self._streams.pop(msg.stream, None)
        self._streams[msg.stream] = (msg.seq, tsdfs)  # the newest last
        while len(self._streams) > STREAMS_HELD:
            del self._streams[next(iter(self._streams))]
        self._newest = msg.stream
        return ObjectLibrary.model_construct(
            schema_=ObjectLibrary.SCHEMA,
            seq=msg.seq,
            stamp=msg.stamp,
            frame_seq=msg.frame_seq,
            wall_time=msg.wall_time,
            source=msg.source,
            objects=objects,
            map_stamp=msg.map_stamp,
        )


_COMMON = tuple(n for n in MappedObject.model_fields if n != "tsdf")
_set = object.__setattr__


def _construct(d: dict[str, object]) -> MappedObject:
    """``MappedObject.model_construct(**d)`` for a ``d`` holding every field, in order.

    What pydantic's ``model_construct`` does for such a model (no defaults to fill, no
    extra or private attributes, no post-init), without its per-field alias lookups: the
    rebuild constructs every object of every library, and this is a third of its cost
    (tested equal to ``model_construct``).
    """
    m = MappedObject.__new__(MappedObject)
    _set(m, "__dict__", d)
    _set(m, "__pydantic_fields_set__", set(d))
    _set(m, "__pydantic_extra__", None)
    _set(m, "__pydantic_private__", None)
    return m


def _full_object(o: LibraryObject, tsdf: Tsdf) -> MappedObject:
    """``o`` with its TSDF, as a MappedObject (its fields are validated already)."""
    d = o.__dict__.copy()  # the fields in MappedObject's order, tsdf last
    del d["tsdf_version"]
    d["tsdf"] = tsdf
    return _construct(d)


def key_library(
    library: ObjectLibrary, stream: str, versions: Mapping[int, int] | None = None
) -> ObjectLibraryDelta:
    """``library`` as an ObjectLibrary/2 key library of ``stream``.

    ``versions``: object id -> TSDF version (default 0 for every object): for a
    publisher of whole libraries (a tool, a test) that has no deltas to send.
    """
    v = versions or {}
    return ObjectLibraryDelta(
        stamp=library.stamp,
        frame_seq=library.frame_seq,
        map_stamp=library.map_stamp,
        key=True,
        stream=stream,
        objects=[
            LibraryObject(
                **{n: getattr(o, n) for n in _COMMON}, tsdf_version=v.get(o.id, 0), tsdf=o.tsdf
            )
            for o in library.objects
        ],
    )
