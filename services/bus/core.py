"""Typed publish/subscribe over the contract, independent of the transport.

:class:`Bus` holds everything a service does on the wire (typed publishers that stamp
the header, subscriptions that decode into mailboxes, rejection counting, the 1 Hz
status heartbeat, liveliness views). A transport subclass supplies four primitives:
declare a raw publisher, declare a raw subscriber, declare a liveliness token and
watch liveliness. :class:`~services.bus.zenoh_bus.ZenohBus` is the real one,
:class:`~services.bus.fake.FakeBus` the in-memory one for unit tests.

Latched topics (``schemas.keys.LATCHED``, e.g. ``goal``): a publisher of such a key
keeps its last message and serves it to subscribers that start later; a subscription to
it asks every live publisher for its last message when it is declared, and hands over
only messages newer (by header ``wall_time``, then ``source`` and ``seq``) than the
newest it already handed over, so the current goal wins over an older one delivered
late (dropped ones are counted in ``latched_older.<topic>``). The transport supplies the
mechanism (zenoh: AdvancedPublisher with a cache of one sample and publisher detection,
AdvancedSubscriber with history and late-publisher detection; FakeHub: kept payloads).
"""

from __future__ import annotations

import abc
import contextlib
import logging
import threading
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

from schemas.codec import decode
from schemas.errors import WireError
from schemas.keys import (
    LATCHED,
    Keys,
    Topic,
    delay_topic,
    status_topic,
)
from schemas.messages import (
    STATUS_PERIOD,
    Message,
    ObjectLibrary,
    ServiceStatus,
    SettingsUpdate,
)
from services.bus.config import BusConfig
from services.bus.delay import DiagError, OutputDelay
from services.bus.library import subscribe_library
from services.bus.liveliness import LivelinessView
from services.bus.mailbox import Latest, Mailbox, Queue, Wakeup
from services.bus.publisher import Publisher, RawSink, checked
from services.bus.status import StatusReporter

M = TypeVar("M", bound=Message)
log = logging.getLogger("semnav.bus")


def latched_order(msg: Message) -> tuple[float, str, int]:
    """Which of two messages on a latched key is the newer: the greater of these.

    Header ``wall_time`` (s, Unix), then ``source`` and ``seq`` to break ties.
    """
    return (msg.wall_time, msg.source, msg.seq)


class _DelayInbox(Mailbox[SettingsUpdate]):
    """Applies each delay request as it arrives (in the transport's thread)."""

    def __init__(self, bus: Bus) -> None:
        super().__init__(None)
        self._bus = bus

    def _put(self, item: SettingsUpdate) -> None:
        self._bus._apply_delay(item)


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
        self.delay = OutputDelay()
        """Output delay for fault injection (see the module docstring)."""
        self._scopes: list[list[Callable[[], None]]] = []
        self._unscoped = False
        self._scope_lock = threading.Lock()
        self._capture = threading.local()
        """``owned``: where this thread's declarations register their undeclare instead of
        the innermost scope (a publisher collecting its own, :meth:`publisher`)."""
        self.run_id: str | None = None
        """The run this service's state belongs to (the newest Reset/1's ``run_id``)."""

    # -- transport primitives -----------------------------------------------------------
    @abc.abstractmethod
    def _declare_publisher(self, key: str, latched: bool = False) -> RawSink:
        """A raw sink for ``key``; ``latched``: keep the last payload for late subscribers."""

    @abc.abstractmethod
    def _declare_subscriber(
        self, key_expr: str, on_payload: Callable[[str, bytes], None], latched: bool = False
    ) -> None:
        """Deliver payloads on ``key_expr`` to ``on_payload``.

        Deliver payloads on ``key_expr``; ``latched``: also ask the live publishers for
        the payload they keep, once, now.
        """

    @abc.abstractmethod
    def _declare_token(self, key: str) -> None: ...

    def _own(self, undeclare: Callable[[], None]) -> None:
        """Register how to undeclare an entity just declared, in the innermost scope."""
        captured: list[Callable[[], None]] | None = getattr(self._capture, "owned", None)
        if captured is not None:
            captured.append(undeclare)
            return
        with self._scope_lock:
            if self._scopes and not self._unscoped:
                self._scopes[-1].append(undeclare)

    @contextlib.contextmanager
    def scope(self) -> Iterator[None]:
        """Undeclare, on exit, every publisher and subscription declared inside.

        A reset (``services.runtime``) runs each incarnation of a node in a scope, so the
        old node's subscriptions stop delivering and its publishers go before the new one
        starts. What :meth:`start` declares (token, heartbeat, delay requests) outlives
        every scope.
        """
        owned: list[Callable[[], None]] = []
        with self._scope_lock:
            self._scopes.append(owned)
        try:
            yield
        finally:
            with self._scope_lock:
                self._scopes.remove(owned)
            for undeclare in reversed(owned):
                try:
                    undeclare()
                except Exception as exc:  # a transport error must not stop the reset
                    log.warning("%s: undeclare failed: %s", self.service, exc)

    @abc.abstractmethod
    def _watch_liveliness(self, key_expr: str, on_change: Callable[[str, bool], None]) -> None: ...

    @abc.abstractmethod
    def _close_transport(self) -> None: ...

    # -- typed API ----------------------------------------------------------------------
    def publisher(self, topic: Topic[M]) -> Publisher[M]:
        """A publisher of ``topic`` (a constant of ``schemas.keys`` such as ``SIM_FRAME``).

        It is undeclared by :meth:`Publisher.close`, at the end of the scope it was made
        in, or when the bus closes, whichever comes first.
        """
        suffix, model = checked(topic)
        owned: list[Callable[[], None]] = []
        self._capture.owned = owned
        try:
            sink = self._declare_publisher(
                self.keys.key(suffix), latched=topic.latched or suffix in LATCHED
            )
        finally:
            self._capture.owned = None
        pub = Publisher(self, suffix, model, sink, owned)
        self._own(pub.close)
        return pub

    def subscribe(self, topic: Topic[M], mailbox: Mailbox[M]) -> Mailbox[M]:
        """Decode every payload on ``topic`` (its suffix may end in ``*``) into ``mailbox``.

        The callback only decodes and hands over; a payload that fails is dropped,
        counted as ``rejected`` (and per topic) and logged once per reason.
        """
        suffix, model = checked(topic)
        limit = self.config.max_array_bytes
        status = self.status
        latched = topic.latched or suffix in LATCHED
        newest: list[tuple[float, str, int]] = []  # latched: the newest handed over
        newest_lock = threading.Lock()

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
            if latched:
                order = latched_order(msg)
                with newest_lock:
                    if newest and order <= newest[0]:
                        status.count(f"latched_older.{topic}")
                        return
                    newest[:] = [order]
            mailbox.put(msg)

        self._declare_subscriber(self.keys.key(suffix), on_payload, latched=latched)
        return mailbox

    def subscribe_raw(self, suffix: str, on_payload: Callable[[str, bytes], None]) -> None:
        """Hand every payload on ``suffix`` to ``on_payload`` undecoded.

        Hand every payload on ``suffix`` (may contain ``*``/``**``) to ``on_payload``
        undecoded, with its key suffix (the part after the namespace), for tools that keep
        the wire bytes (the recorder). The callback must only hand over; it runs in the
        transport's thread.
        """
        skip = len(self.keys.namespace) + 1
        status = self.status

        def on_raw(key: str, payload: bytes) -> None:
            status.count("received")
            on_payload(key[skip:], payload)

        self._declare_subscriber(self.keys.key(suffix), on_raw)

    def has_subscribers(self, suffix: str) -> bool | None:
        """Whether the transport knows of a subscriber for a key this bus publishes on.

        Whether the transport knows of a subscriber for a key this bus publishes on
        (True/False), or None if it cannot tell. Routes appear asynchronously: a tool
        that must not lose its first messages (the replayer) waits for True.
        """
        return self._matching(self.keys.key(suffix))

    def _matching(self, key: str) -> bool | None:
        return None

    def publisher_raw(self, suffix: str) -> RawSink:
        """A sink that puts payloads on ``suffix`` exactly as given.

        A sink that puts payloads on ``suffix`` exactly as given (no stamping): replay
        of recorded wire bytes. The caller is responsible for the payload's validity.
        """
        sink = self._declare_publisher(self.keys.key(suffix))
        status = self.status

        def put(payload: bytes | bytearray) -> None:
            sink(payload)
            status.count("published")

        return put

    def latest(self, topic: Topic[M]) -> Latest[M]:
        """Subscribe with latest-wins hand-over (state streams)."""
        box: Latest[M] = Latest(self.wakeup)
        self.subscribe(topic, box)
        return box

    def queue(self, topic: Topic[M], maxlen: int = 64) -> Queue[M]:
        """Subscribe with a bounded FIFO (streams where every message matters)."""
        box: Queue[M] = Queue(maxlen, self.wakeup)
        self.subscribe(topic, box)
        return box

    def latest_library(self) -> Latest[ObjectLibrary]:
        """Full object libraries, latest wins, rebuilt from ``mapper/objects``.

        Every ObjectLibrary/2 is fed to a :class:`schemas.library.LibraryAssembler` as it
        arrives; what cannot be rebuilt is counted and answered with a key-library
        request (:mod:`services.bus.library`).
        """
        box: Latest[ObjectLibrary] = Latest(self.wakeup)
        subscribe_library(self, box)
        return box

    def library_queue(self, maxlen: int = 64) -> Queue[ObjectLibrary]:
        """Full object libraries in a bounded FIFO (as :meth:`latest_library`)."""
        box: Queue[ObjectLibrary] = Queue(maxlen, self.wakeup)
        subscribe_library(self, box)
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
        """Declare this service alive and start its heartbeat.

        Declare this service alive, start the 1 Hz status heartbeat and obey delay
        requests on ``diag/delay/<service>``. Called again (a node restarted by a reset
        on the same bus), it only sets the state.
        """
        if self._status_pub is not None:
            self.status.state = state
            self.publish_status()  # a reset node is up: say so now, with the run id
            return
        with self._scope_lock:
            self._unscoped = True
        try:
            self.subscribe(delay_topic(self.service), _DelayInbox(self))
            self._declare_token(self.keys.alive(self.service))
            self._status_pub = self.publisher(status_topic(self.service))
        finally:
            with self._scope_lock:
                self._unscoped = False
        self.status.set("delay_ms", 0)
        self.status.state = state
        self._heartbeat = threading.Thread(
            target=self._beat, name=f"{self.service}-status", daemon=True
        )
        self._heartbeat.start()

    def _apply_delay(self, update: SettingsUpdate) -> None:
        try:
            ms, seconds = OutputDelay.parse(update, self.service)
            self.delay.set(ms, seconds)
        except DiagError as exc:
            self.status.count("diag_rejected")
            log.warning("%s: delay request %s rejected: %s", self.service, update.values, exc)
            return
        self.status.set("delay_ms", ms)
        log.warning(
            "%s: output delay %d ms%s",
            self.service,
            ms,
            "" if seconds is None or ms == 0 else f" for {seconds:g} s",
        )

    def publish_status(self) -> None:
        """Publish this bus's ServiceStatus now (the heartbeat calls it at 1 Hz)."""
        if self._status_pub is None:
            return
        s = self.status
        s.set("delay_ms", self.delay.ms)
        self._status_pub.put(
            ServiceStatus(
                service=self.service,
                state=s.state,
                rate_hz=s.rate_hz(),
                last_error=s.last_error,
                counters=s.counters(),
                stamp=0.0,
                run_id=self.run_id,
            )
        )

    def _beat(self) -> None:
        while not self._closed.wait(STATUS_PERIOD):
            try:
                self.publish_status()
            except Exception as exc:  # a closed session at shutdown, say
                if not self._closed.is_set():
                    self.status.error("status", exc)

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has run."""
        return self._closed.is_set()

    def close(self) -> None:
        """Publish a last ``stopping`` status, withdraw the token and close the transport."""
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
