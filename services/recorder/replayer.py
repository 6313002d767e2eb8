"""Replaying a recording: its raw messages back onto a bus, at a rate or in lockstep."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from functools import partial

from schemas.codec import unpack
from schemas.errors import WireError
from schemas.keys import ALL_STATUS, CMD_VEL, OBJECTS
from schemas.messages import ServiceStatus, VelocityCommand
from services.bus import Bus, Latest, Queue
from services.recorder.config import ReplaySettings
from services.recorder.pacing import FRAME_KEY, RatePacer, frame_seq_of, lockstep_steps
from services.recorder.reader import RawMessage
from services.recorder.topics import KeyFilter

log = logging.getLogger("semnav.recorder")


def _is_key_library(payload: bytes) -> bool:
    """Whether a recorded ``mapper/objects`` payload is an ObjectLibrary/2 key library.

    A payload that is no ObjectLibrary/2 (another version, garbage) counts as one: it is
    replayed as recorded and judged by its receivers.
    """
    try:
        obj = unpack(payload)
    except WireError:
        return True
    return obj.get("schema") != "ObjectLibrary/2" or obj.get("key") is True


class Replayer:
    """Publishes recorded raw messages onto a bus.

    ``messages`` in file order (``read_raw``); only keys matching ``settings.keys`` are
    published, with their recorded bytes (headers included: a replayed frame keeps its
    ``seq`` and ``stamp``, so everything derived from it carries the original frame
    numbers). Lockstep waits, after each frame, for the controller's command with that
    ``frame_seq``.
    """

    def __init__(
        self, bus: Bus, settings: ReplaySettings, progress: Callable[[str], None] | None = None
    ) -> None:
        self.bus = bus
        self.settings = settings
        self.filter = KeyFilter(settings.keys, ())
        self._sinks: dict[str, Callable[[bytes], None]] = {}
        self._cmds: Queue[VelocityCommand] = bus.queue(CMD_VEL, maxlen=4096)
        self._status: Latest[ServiceStatus] = bus.latest(ALL_STATUS)
        self._received: dict[str, dict[str, int]] = {}
        self._progress = progress
        self.counts: dict[str, int] = {
            "published": 0,
            "frames": 0,
            "late_steps": 0,
            "resent": 0,
            "commands": 0,
            "skipped_before_key": 0,
        }
        self.last_answered = -1

    def _sink(self, key: str) -> Callable[[bytes], None]:
        s = self._sinks.get(key)
        if s is None:
            s = self._sinks[key] = self.bus.publisher_raw(key)
        return s

    def _publish(self, m: RawMessage) -> None:
        assert m.key is not None
        self._sink(m.key)(m.data)
        self.counts["published"] += 1

    def _take_status(self) -> None:
        st = self._status.take()
        while st is not None:
            self._received[st.service] = dict(st.counters)
            st = self._status.take()

    def received(self, key: str) -> int:
        """How many messages on ``key`` the services said (in their status) they got."""
        self._take_status()
        return sum(c.get(f"received.{key}", 0) for c in self._received.values())

    def wanted(self, messages: Iterable[RawMessage]) -> list[RawMessage]:
        """The messages of ``messages`` this replay publishes (keys it replays).

        ``mapper/objects`` starts at the file's first key library: the ObjectLibrary/2
        deltas recorded before it (a recording started mid-stream) refer to TSDFs the
        file does not hold, so no receiver could rebuild them (counted in
        ``skipped_before_key``).
        """
        out: list[RawMessage] = []
        keyed = False
        for m in messages:
            if m.key is None or not self.filter(m.key):
                continue
            if m.key == OBJECTS.suffix and not keyed:
                keyed = _is_key_library(m.data)
                if not keyed:
                    self.counts["skipped_before_key"] += 1
                    continue
            out.append(m)
        return out

    def run(
        self, messages: Iterable[RawMessage], stop: threading.Event | None = None
    ) -> dict[str, int]:
        """Replay; returns the counts (``published``, ``frames``, ``late_steps`` ...)."""
        stop = stop or threading.Event()
        todo = self.wanted(messages)
        self._await_routes({m.key for m in todo if m.key is not None}, stop)
        if self.settings.lockstep:
            self._lockstep(todo, stop)
        else:
            self._rate(todo, stop)
        return self.counts

    def _await_routes(self, keys: set[str], stop: threading.Event) -> None:
        """Declare a publisher per key and wait until each has a subscriber.

        Declare a publisher per key and wait until each has a subscriber (a message
        put before its route exists is lost), at most ``ready_timeout`` s in all.
        """
        for k in sorted(keys):
            self._sink(k)
        deadline = time.monotonic() + self.settings.ready_timeout
        waiting = set(keys)
        while waiting and not stop.is_set():
            waiting = {k for k in waiting if self.bus.has_subscribers(k) is False}
            if not waiting:
                return
            if time.monotonic() > deadline:
                log.warning(
                    "replay: nothing subscribes to %s; publishing anyway",
                    ", ".join(sorted(waiting)),
                )
                return
            stop.wait(0.05)

    def _rate(self, todo: list[RawMessage], stop: threading.Event) -> None:
        if not todo:
            return
        pacer = RatePacer(self.settings.rate, todo[0].log_time)
        start = time.monotonic()
        for m in todo:
            wait = start + pacer.due(m.log_time) - time.monotonic()
            if wait > 0 and stop.wait(wait):
                return
            self._publish(m)
            if m.key == FRAME_KEY:
                self.counts["frames"] += 1

    def _deliver_first(self, m: RawMessage, stop: threading.Event) -> None:
        """Publish a message until a service counts it (the first one of its key).

        Publish a message nothing has received yet until a service counts it (routes
        to a freshly started stack appear asynchronously).
        """
        assert m.key is not None
        deadline = time.monotonic() + self.settings.ready_timeout
        before = self.received(m.key)
        while not stop.is_set():
            self._publish(m)
            if self._wait(lambda: self.received(m.key or "") > before, 1.5, stop):
                return
            if time.monotonic() > deadline:
                log.warning(
                    "replay: no service counted %s after %.0f s", m.key, self.settings.ready_timeout
                )
                return
            self.counts["resent"] += 1

    def _wait(self, cond: Callable[[], bool], seconds: float, stop: threading.Event) -> bool:
        deadline = time.monotonic() + seconds
        while not cond():
            left = deadline - time.monotonic()
            if left <= 0 or stop.is_set():
                return False
            self.bus.wait(min(left, 0.05))
        return True

    def _answered(self, seq: int) -> bool:
        for c in self._cmds.drain():
            self.counts["commands"] += 1
            self.last_answered = max(self.last_answered, c.frame_seq)
        return self.last_answered >= seq

    def _lockstep(self, todo: list[RawMessage], stop: threading.Event) -> None:
        first_seen: set[str] = set()
        for step in lockstep_steps(todo):
            for m in step.before:
                if m.key not in first_seen:
                    first_seen.add(m.key or "")
                    self._deliver_first(m, stop)
                else:
                    self._publish(m)
            if step.frame is None or stop.is_set():
                continue
            seq = frame_seq_of(step.frame.data)
            if FRAME_KEY not in first_seen:
                first_seen.add(FRAME_KEY)
                got = self.received(FRAME_KEY)
                self._publish(step.frame)
                # the first frame again only if no service received it (a route not yet
                # there); a frame received twice would be processed twice
                while not self._wait(partial(self._answered, seq), 2.0, stop):
                    if stop.is_set() or self.received(FRAME_KEY) > got:
                        break
                    self._publish(step.frame)
                    self.counts["resent"] += 1
            else:
                self._publish(step.frame)
            self.counts["frames"] += 1
            if not self._wait(partial(self._answered, seq), self.settings.step_timeout, stop):
                self.counts["late_steps"] += 1
                log.warning(
                    "replay: no command for frame %d within %.1f s", seq, self.settings.step_timeout
                )
            if self._progress is not None and self.counts["frames"] % 20 == 0:
                self._progress(f"frame {seq}, {self.counts['frames']} replayed")
