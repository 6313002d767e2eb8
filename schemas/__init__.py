"""The semnav wire contract: message models, msgpack codec and key expressions."""

from schemas.codec import decode, decode_any, encode, to_wire
from schemas.errors import WireError
from schemas.keys import DEFAULT_NAMESPACE, TOPICS, Keys, schema_for
from schemas.messages import *  # noqa: F403
from schemas.messages import BY_SCHEMA, MESSAGES, Message

__all__ = [
    "BY_SCHEMA",
    "DEFAULT_NAMESPACE",
    "MESSAGES",
    "TOPICS",
    "Keys",
    "Message",
    "WireError",
    "decode",
    "decode_any",
    "encode",
    "schema_for",
    "to_wire",
]
