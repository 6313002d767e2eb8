"""Typed publish/subscribe over the contract, independent of the transport.

:class:`Bus` holds everything a service does on the wire (typed publishers that stamp
the header, subscriptions that decode into mailboxes, rejection counting, the 1 Hz
status heartbeat, liveliness views). A transport subclass supplies four primitives:
declare a raw publisher, declare a raw subscriber, declare a liveliness token and
watch liveliness. :class:`~services.bus.zenoh_bus.ZenohBus` is the real one,
:class:`~services.bus.fake.FakeBus` the in-memory one for unit tests.
"""

from __future__ import annotations

import abc
import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Generic, TypeVar

from schemas.codec import decode, encode
from schemas.errors import WireError
from schemas.keys import TOPICS, Keys
from schemas.messages import Message, ServiceStatus
from services.bus.config import BusConfig
from services.bus.mailbox import Latest, Mailbox, Queue, Wakeup
from services.bus.status import StatusReporter

M = TypeVar("M", bound=Message)
RawSink = Callable[[bytes], None]
log = logging.getLogger("semnav.bus")


class Publisher(Generic[M]):
    """Publishes one model on one key, stamping seq, wall_time and source."""

    def __init__(self, bus: Bus, suffix: str, model: type[M], sink: RawSink) -> None:
        self._bus = bus
        self.suffix = suffix
        self.model = model
        self._sink = sink
        self._seq = 0
        self._lock = threading.Lock()

    def put(self, msg: M) -> M:
        """Stamp and send ``msg``; returns the message as sent."""
        if not isinstance(msg, self.model):
            raise TypeError(
                f"{self.suffix} carries {self.model.__name__}, got {type(msg).__name__}"
            )
        with self._lock:
            seq = self._seq
            self._seq += 1
        stamped = msg.model_copy(
            update={"seq": seq, "wall_time": time.time(), "source": self._bus.service}
        )
        self._sink(encode(stamped))
        self._bus.status.count("published")
        return stamped

    @property
    def next_seq(self) -> int:
        return self._seq


class LivelinessView:
    """The set of services whose liveliness token is present (thread-safe)."""

    def __init__(self, prefix: str, wakeup: Wakeup | None = None) -> None:
        self._prefix = prefix
        self._alive: dict[str, float] = {}
        self._lock = threading.Lock()
        self._wakeup = wakeup
        self.changes = 0

    def _on_change(self, key: str, alive: bool) -> None:
        name = key[len(self._prefix) :] if key.startswith(self._prefix) else key
        with self._lock:
            if alive:
                self._alive[name] = time.monotonic()
            else:
                self._alive.pop(name, None)
            self.changes += 1
        if self._wakeup is not None:
            self._wakeup.set()

    def alive(self) -> set[str]:
        with self._lock:
            return set(self._alive)

    def is_alive(self, service: str) -> bool:
        with self._lock:
            return service in self._alive


class Bus(abc.ABC):
    """A service's connection to the stack. Use as a context manager or call close()."""

    def __init__(self, service: str, config: BusConfig) -> None:
        self.service = service
        self.config = config
        self.keys = Keys(config.namespace)
        self.status = StatusReporter(service)
        self.wakeup = Wakeup()
        self._closed = threading.Event()
        self._heartbeat: threading.Thread | None = None
        self._status_pub: Publisher[ServiceStatus] | None = None

    # -- transport primitives -----------------------------------------------------------
    @abc.abstractmethod
    def _declare_publisher(self, key: str) -> RawSink: ...

    @abc.abstractmethod
    def _declare_subscriber(self, key_expr: str, on_payload: Callable[[str, bytes], None]) -> None:
        ...

    @abc.abstractmethod
    def _declare_token(self, key: str) -> None: ...

    @abc.abstractmethod
    def _watch_liveliness(self, key_expr: str, on_change: Callable[[str, bool], None]) -> None:
        ...

    @abc.abstractmethod
    def _close_transport(self) -> None: ...

    # -- typed API ----------------------------------------------------------------------
    def publisher(self, suffix: str, model: type[M]) -> Publisher[M]:
        """A publisher for a contract topic (``suffix`` like ``"sim/frame"``)."""
        want = TOPICS.get(suffix)
        if want is not None and want is not model:
            raise TypeError(f"{suffix} carries {want.__name__}, not {model.__name__}")
        return Publisher(self, suffix, model, self._declare_publisher(self.keys.key(suffix)))

    def subscribe(self, suffix: str, model: type[M], mailbox: Mailbox[M]) -> Mailbox[M]:
        """Decode every payload on ``suffix`` (may end in ``*``) into ``mailbox``.

        The callback only decodes and hands over; a payload that fails is dropped,
        counted as ``rejected`` (and per topic) and logged once per reason.
        """
        limit = self.config.max_array_bytes
        status = self.status

        def on_payload(key: str, payload: bytes) -> None:
            topic = key[len(self.keys.namespace) + 1 :]
            status.count("received")
            status.count(f"received.{topic}")
            try:
                msg = decode(payload, model, limit)
            except WireError as exc:
                status.reject(topic, exc.kind)
                return
            except Exception as exc:  # a decoder bug must not kill the transport thread
                status.reject(topic, f"{type(exc).__name__}")
                return
            mailbox.put(msg)

        self._declare_subscriber(self.keys.key(suffix), on_payload)
        return mailbox

    def latest(self, suffix: str, model: type[M]) -> Latest[M]:
        """Subscribe with latest-wins hand-over (state streams)."""
        box: Latest[M] = Latest(self.wakeup)
        self.subscribe(suffix, model, box)
        return box

    def queue(self, suffix: str, model: type[M], maxlen: int = 64) -> Queue[M]:
        """Subscribe with a bounded FIFO (streams where every message matters)."""
        box: Queue[M] = Queue(maxlen, self.wakeup)
        self.subscribe(suffix, model, box)
        return box

    def wait(self, timeout: float | None) -> bool:
        """Block until any subscription of this bus received a message, or timeout."""
        return self.wakeup.wait(timeout)

    def liveliness(self, wakeup: bool = False) -> LivelinessView:
        """A live view of which services hold their ``alive/<service>`` token."""
        prefix = self.keys.alive("")
        view = LivelinessView(prefix, self.wakeup if wakeup else None)
        self._watch_liveliness(self.keys.alive("*"), view._on_change)
        return view

    # -- lifecycle ----------------------------------------------------------------------
    def start(self, state: Any = "running") -> None:
        """Declare this service alive and start the 1 Hz status heartbeat."""
        self._declare_token(self.keys.alive(self.service))
        self._status_pub = self.publisher(f"status/{self.service}", ServiceStatus)
        self.status.state = state
        self._heartbeat = threading.Thread(
            target=self._beat, name=f"{self.service}-status", daemon=True
        )
        self._heartbeat.start()

    def publish_status(self) -> None:
        if self._status_pub is None:
            return
        s = self.status
        self._status_pub.put(
            ServiceStatus(
                service=self.service,
                state=s.state,
                rate_hz=s.rate_hz(),
                last_error=s.last_error,
                counters=s.counters(),
                stamp=0.0,
            )
        )

    def _beat(self) -> None:
        while not self._closed.wait(1.0):
            try:
                self.publish_status()
            except Exception as exc:  # a closed session at shutdown, say
                if not self._closed.is_set():
                    self.status.error("status", exc)

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    def close(self) -> None:
        if self._closed.is_set():
            return
        self.status.state = "stopping"
        try:
            self.publish_status()
        except Exception as exc:
            log.debug("final status not sent: %s", exc)
        self._closed.set()
        if self._heartbeat is not None:
            self._heartbeat.join(timeout=2.0)
        self._close_transport()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
