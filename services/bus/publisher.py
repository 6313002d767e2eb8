"""Typed publishers: one model on one key, the header stamped (seq, wall_time, source)."""

from __future__ import annotations

import struct
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Generic, TypeVar

from schemas.codec import encode_into
from schemas.keys import TOPICS, Topic
from schemas.messages import Message

if TYPE_CHECKING:
    from services.bus.core import Bus

M = TypeVar("M", bound=Message)
RawSink = Callable[[bytes | bytearray], None]
"""Sends one payload; it must not keep the buffer after returning (publishers reuse it)."""


class Publisher(Generic[M]):
    """Publishes one model on one key, stamping seq, wall_time and source."""

    def __init__(
        self,
        bus: Bus,
        suffix: str,
        model: type[M],
        sink: RawSink,
        undeclare: list[Callable[[], None]] | None = None,
    ) -> None:
        self._bus = bus
        self.suffix = suffix
        self.model = model
        self._sink = sink
        self._undeclare = undeclare or []
        self._closed = False
        self._seq = 0
        self._lock = threading.Lock()
        self._buffer = bytearray()
        self._buffer_lock = threading.Lock()
        self.last_bytes = 0
        """Size of the last payload sent, bytes."""

    def put(self, msg: M) -> M:
        """Stamp and send ``msg``; returns the message as sent."""
        if not isinstance(msg, self.model):
            raise TypeError(
                f"{self.suffix} carries {self.model.__name__}, got {type(msg).__name__}"
            )
        with self._lock:
            if self._closed:
                raise RuntimeError(f"{self.suffix}: the publisher is closed")
            seq = self._seq
            self._seq += 1
        if self._bus.delay.hold() > 0.0:
            self._bus.status.count("delayed")
        stamped = msg.model_copy(
            update={"seq": seq, "wall_time": time.time(), "source": self._bus.service}
        )
        with self._buffer_lock:
            # one buffer per publisher, reused: no fresh multi-MB allocation per message
            encode_into(stamped, self._buffer)
            # wall_time is the moment the bytes go out, after the encode (so a stage's
            # encode counts in that stage, not in the next one's hop)
            now = time.time()
            if _restamp(self._buffer, now):
                stamped = stamped.model_copy(update={"wall_time": now})
            self._sink(self._buffer)
            self.last_bytes = len(self._buffer)
        self._bus.status.count("published")
        return stamped

    def close(self) -> None:
        """Undeclare it: a latched publisher's last message is no longer served.

        Idempotent; a ``put`` after it raises RuntimeError.
        """
        with self._lock:
            undeclare, self._undeclare = self._undeclare, []
            self._closed = True
        for u in reversed(undeclare):
            u()

    @property
    def next_seq(self) -> int:
        """The seq the next ``put`` will stamp."""
        return self._seq


def checked(topic: Topic[M]) -> tuple[str, type[M]]:
    """``topic``'s suffix and model, checked against the contract.

    ``topic``'s suffix and model; TypeError if a contract suffix names another model
    (a Topic built by hand, not one of the ``schemas.keys`` constants).
    """
    want = TOPICS.get(topic.suffix)
    if want is not None and want is not topic.model:
        raise TypeError(f"{topic.suffix} carries {want.__name__}, not {topic.model.__name__}")
    return topic.suffix, topic.model


_WALL_TIME_KEY = b"\xa9wall_time\xcb"  # fixstr(9) "wall_time", then a msgpack float64


def _restamp(payload: bytearray, wall_time: float) -> bool:
    """Overwrite the header's ``wall_time`` in place.

    Overwrite the header's ``wall_time`` (a float64 near the start of every encoded
    message) in place; False if it is not where the header puts it.
    """
    at = payload.find(_WALL_TIME_KEY, 0, 256)
    if at < 0:
        return False
    at += len(_WALL_TIME_KEY)
    payload[at : at + 8] = struct.pack(">d", wall_time)
    return True
