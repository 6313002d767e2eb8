"""msgpack codec of the contract: one map with string keys per message.

``encode`` dumps a model (arrays as ``{dtype, shape, data}``) and packs it;
``decode`` unpacks, checks the schema name and validates, turning every failure into a
:class:`~schemas.errors.WireError` that names the field.

Two decoders read the same bytes. The plain one (:func:`unpack` + :func:`validate`,
``msgpack``) copies every ``bin`` out of the payload. The fast one, used by
:func:`decode` for models that carry arrays, reads the payload with ``msgspec`` into a
mirror of the model's tree whose array buffers are ``memoryview`` slices of the payload
itself, so the arrays of a decoded message are read-only views on the received bytes
(no copy). It rebuilds the very map the plain decoder would give and validates it the
same way; anything it does not accept (a missing or unknown key, a wrong type where an
array map should be, garbage) goes through the plain decoder instead, so errors and
results are the plain decoder's. Encoding is ``msgspec``'s msgpack encoder, which
writes the same bytes as ``msgpack.packb(..., use_bin_type=True)`` (tested).
"""

from __future__ import annotations

import functools
import operator
from collections.abc import Callable
from typing import Any, TypeVar, get_args, get_origin

import msgpack
import msgspec
from pydantic import BaseModel, ValidationError

from schemas.arrays import DEFAULT_MAX_ARRAY_BYTES, ArraySpec
from schemas.errors import WireError
from schemas.messages import BY_SCHEMA, Message

M = TypeVar("M", bound=Message)

MAX_PAYLOAD_BYTES = 256 * 1024 * 1024
"""Hard cap on one payload, whatever a service configures for its arrays."""

_ENCODER = msgspec.msgpack.Encoder()


def to_wire(msg: Message) -> dict[str, Any]:
    """The message as the plain map that goes on the wire (arrays as maps)."""
    return msg.model_dump(by_alias=True)


def encode(msg: Message) -> bytes:
    """Pack a message as one msgpack map (bin type for array buffers)."""
    return _ENCODER.encode(to_wire(msg))


def encode_into(msg: Message, buffer: bytearray) -> None:
    """Pack a message into ``buffer``, reused from one message to the next.

    Pack a message into ``buffer`` (resized to the payload; its memory is reused
    from one message to the next, which spares a large allocation per message).
    """
    _ENCODER.encode_into(to_wire(msg), buffer)


Payload = bytes | bytearray | memoryview


def unpack(payload: Payload, max_bytes: int = MAX_PAYLOAD_BYTES) -> dict[str, Any]:
    """Unpack a payload into its top-level map, or raise WireError(``<payload>``)."""
    if len(payload) > max_bytes:
        raise WireError("<payload>", f"payload of {len(payload)} bytes exceeds {max_bytes}")
    try:
        obj = msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=True,
            max_bin_len=max_bytes,
            max_str_len=1 << 20,
            max_array_len=1 << 20,
            max_map_len=1 << 16,
        )
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise WireError("<payload>", f"not msgpack ({type(exc).__name__})") from exc
    if not isinstance(obj, dict):
        raise WireError("<payload>", f"top level is {type(obj).__name__}, not a map")
    return obj


def validate(
    obj: dict[str, Any], model: type[M], max_array_bytes: int = DEFAULT_MAX_ARRAY_BYTES
) -> M:
    """Validate an unpacked map against ``model``."""
    got = obj.get("schema")
    if got != model.SCHEMA:
        raise WireError("schema", f"got {got!r}, expected {model.SCHEMA!r}")
    try:
        return model.model_validate(obj, context={"max_array_bytes": max_array_bytes})
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        loc = [str(p) for p in err["loc"]]
        msg = str(err["msg"])
        if msg.startswith("Value error, ") and ": " in msg:
            # model-level checks say "field: reason"; fold the field into the path
            inner, _, msg = msg.removeprefix("Value error, ").partition(": ")
            loc.append(inner)
        raise WireError(".".join(loc) or "<message>", msg) from None


# -- the zero-copy reader -------------------------------------------------------------


class _WireArray(msgspec.Struct, forbid_unknown_fields=True):
    """An array map as read by the fast decoder: ``data`` is a view on the payload."""

    dtype: Any = msgspec.UNSET
    shape: Any = msgspec.UNSET
    data: memoryview | msgspec.UnsetType = msgspec.UNSET

    def as_map(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.dtype is not msgspec.UNSET:
            out["dtype"] = self.dtype
        if self.shape is not msgspec.UNSET:
            out["shape"] = self.shape
        if self.data is not msgspec.UNSET:
            out["data"] = self.data
        return out


# how one field of a mirror struct turns back into the plain map's value
_PLAIN, _ARRAY, _NESTED, _NESTED_LIST, _NESTED_OPT = range(5)
_Step = tuple[str, str, int, Any]  # (attribute, wire key, kind, nested mirror)


class _Mirror:
    """A msgspec Struct type mirroring one pydantic model down to its arrays."""

    def __init__(self, model: type[BaseModel]) -> None:
        fields: list[tuple[str, Any, Any]] = []
        rename: dict[str, str] = {}
        self.steps: list[_Step] = []
        for i, (name, info) in enumerate(model.model_fields.items()):
            key = info.alias or name
            attr = f"f{i}"
            rename[attr] = key
            kind, sub = _PLAIN, None
            typ: Any = Any
            ann = info.annotation
            if any(isinstance(m, ArraySpec) for m in info.metadata):
                kind, typ = _ARRAY, _WireArray | msgspec.UnsetType
            elif isinstance(ann, type) and issubclass(ann, BaseModel) and _has_arrays(ann):
                sub = _mirror(ann)
                kind, typ = _NESTED, sub.struct | msgspec.UnsetType
            elif (opt := _optional_model(ann)) is not None and _has_arrays(opt):
                sub = _mirror(opt)
                kind, typ = _NESTED_OPT, sub.struct | None | msgspec.UnsetType
            elif get_origin(ann) is list:
                (item,) = get_args(ann)
                if isinstance(item, type) and issubclass(item, BaseModel) and _has_arrays(item):
                    sub = _mirror(item)
                    kind, typ = _NESTED_LIST, list[sub.struct] | msgspec.UnsetType  # type: ignore[name-defined]
            fields.append((attr, typ, msgspec.UNSET))
            self.steps.append((attr, key, kind, sub))
        self.struct: Any = msgspec.defstruct(
            f"_Wire{model.__name__}", fields, forbid_unknown_fields=True, rename=rename
        )
        # plain fields are fetched all at once (one attrgetter call: most of a message's
        # fields are plain, e.g. an object's pose and state), the others one by one
        plain = [(attr, key) for attr, key, kind, _ in self.steps if kind == _PLAIN]
        self._plain_keys = tuple(key for _, key in plain)
        get = operator.attrgetter(*(attr for attr, _ in plain)) if plain else None
        self._plain_get: Callable[[Any], tuple[Any, ...]] = (
            (lambda obj: ())
            if get is None
            else (lambda obj: (get(obj),))
            if len(plain) == 1
            else get
        )
        self._special = [step for step in self.steps if step[2] != _PLAIN]

    def as_map(self, obj: Any) -> dict[str, Any]:
        """The plain decoder's map for a decoded mirror struct."""
        unset = msgspec.UNSET
        out = {
            k: v
            for k, v in zip(self._plain_keys, self._plain_get(obj), strict=True)
            if v is not unset
        }
        for attr, key, kind, sub in self._special:
            v = getattr(obj, attr)
            if v is unset:
                continue
            if kind == _ARRAY:
                v = v.as_map()
            elif kind == _NESTED:
                v = sub.as_map(v)
            elif kind == _NESTED_LIST:
                v = [sub.as_map(x) for x in v]
            elif kind == _NESTED_OPT and v is not None:
                v = sub.as_map(v)
            out[key] = v
        return out


def _optional_model(ann: Any) -> type[BaseModel] | None:
    """The model ``M`` of an ``M | None`` annotation, else None."""
    args = get_args(ann)
    if len(args) != 2 or type(None) not in args or get_origin(ann) is list:
        return None
    (item,) = (a for a in args if a is not type(None))
    return item if isinstance(item, type) and issubclass(item, BaseModel) else None


def _has_arrays(model: type[BaseModel]) -> bool:
    for info in model.model_fields.values():
        if any(isinstance(m, ArraySpec) for m in info.metadata):
            return True
        ann = info.annotation
        if get_origin(ann) is list:
            (ann,) = get_args(ann)
        ann = _optional_model(ann) or ann
        if isinstance(ann, type) and issubclass(ann, BaseModel) and _has_arrays(ann):
            return True
    return False


@functools.cache
def _mirror(model: type[BaseModel]) -> _Mirror:
    return _Mirror(model)


@functools.cache
def _fast_reader(model: type[Message]) -> tuple[msgspec.msgpack.Decoder[Any], _Mirror] | None:
    if not _has_arrays(model):
        return None  # nothing to gain: the plain decoder copies no large buffer
    mirror = _mirror(model)
    return msgspec.msgpack.Decoder(mirror.struct), mirror


def unpack_views(payload: Payload, model: type[Message]) -> dict[str, Any] | None:
    """The map :func:`unpack` would give, with arrays as read-only views on ``payload``.

    The map :func:`unpack` would give for a payload of ``model``, but with every
    array's ``data`` a read-only view on ``payload``; None if the fast reader does not
    accept the payload (then the plain decoder must judge it).
    """
    reader = _fast_reader(model)
    if reader is None or len(payload) > MAX_PAYLOAD_BYTES:
        return None
    dec, mirror = reader
    try:
        return mirror.as_map(dec.decode(payload))
    except (msgspec.DecodeError, RecursionError, TypeError, ValueError):
        return None


def decode(
    payload: Payload,
    model: type[M],
    max_array_bytes: int = DEFAULT_MAX_ARRAY_BYTES,
) -> M:
    """Decode and validate one payload as ``model``; raises WireError naming the field.

    Arrays of the result are read-only (views on ``payload`` when the fast reader takes
    it): copy before mutating.
    """
    obj = unpack_views(payload, model)
    if obj is None:
        obj = unpack(payload)
    return validate(obj, model, max_array_bytes)


def decode_plain(
    payload: Payload,
    model: type[M],
    max_array_bytes: int = DEFAULT_MAX_ARRAY_BYTES,
) -> M:
    """:func:`decode` through the plain ``msgpack`` decoder only (the reference)."""
    return validate(unpack(payload), model, max_array_bytes)


def decode_any(payload: Payload, max_array_bytes: int = DEFAULT_MAX_ARRAY_BYTES) -> Message:
    """Decode a payload of any known schema (dispatch on its ``schema`` field)."""
    obj = unpack(payload)
    model = BY_SCHEMA.get(obj.get("schema"))  # type: ignore[arg-type]
    if model is None:
        raise WireError("schema", f"unknown schema {obj.get('schema')!r}")
    return validate(obj, model, max_array_bytes)
