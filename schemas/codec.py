"""msgpack codec of the contract: one map with string keys per message.

``encode`` dumps a model (arrays as ``{dtype, shape, data}``) and packs it;
``decode`` unpacks, checks the schema name and validates, turning every failure into a
:class:`~schemas.errors.WireError` that names the field.
"""

from __future__ import annotations

from typing import Any, TypeVar

import msgpack
from pydantic import ValidationError

from schemas.arrays import DEFAULT_MAX_ARRAY_BYTES
from schemas.errors import WireError
from schemas.messages import BY_SCHEMA, Message

M = TypeVar("M", bound=Message)

MAX_PAYLOAD_BYTES = 256 * 1024 * 1024
"""Hard cap on one payload, whatever a service configures for its arrays."""


def to_wire(msg: Message) -> dict[str, Any]:
    """The message as the plain map that goes on the wire (arrays as maps)."""
    return msg.model_dump(by_alias=True)


def encode(msg: Message) -> bytes:
    """Pack a message as one msgpack map (bin type for array buffers)."""
    return msgpack.packb(to_wire(msg), use_bin_type=True)  # type: ignore[no-any-return]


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


def decode(
    payload: Payload,
    model: type[M],
    max_array_bytes: int = DEFAULT_MAX_ARRAY_BYTES,
) -> M:
    """Decode and validate one payload as ``model``; raises WireError naming the field."""
    return validate(unpack(payload), model, max_array_bytes)


def decode_any(payload: Payload, max_array_bytes: int = DEFAULT_MAX_ARRAY_BYTES) -> Message:
    """Decode a payload of any known schema (dispatch on its ``schema`` field)."""
    obj = unpack(payload)
    model = BY_SCHEMA.get(obj.get("schema"))  # type: ignore[arg-type]
    if model is None:
        raise WireError("schema", f"unknown schema {obj.get('schema')!r}")
    return validate(obj, model, max_array_bytes)
