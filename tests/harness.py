"""What the node tests' harnesses share: a node's loop in a thread on a fake hub.

A harness subclasses :class:`NodeThread`: it makes ``hub`` (a FakeHub), the test's own
FakeBus sessions with their queues and publishers, the node's FakeBus ``bus`` and the
node, then calls ``NodeThread.__init__`` with the node's ``run(stop)``. As a context
manager it starts the loop and, on exit, calls :meth:`close` (by default: stop the loop
and join it; a harness that owns more overrides it).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Protocol, Self, TypeVar

from services.bus import FakeBus, FakeHub
from tests.util import wait_for


class NodeThread:
    """A node's ``run(stop)`` loop in a daemon thread (``thread``, stopped by ``stop``)."""

    hub: FakeHub
    bus: FakeBus
    """the node's own session (its status: :meth:`counter`, :meth:`state`)"""

    def __init__(self, run: Callable[[threading.Event], object]) -> None:
        self.stop = threading.Event()
        self.thread = threading.Thread(target=run, args=(self.stop,), daemon=True)

    def __enter__(self) -> Self:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stop_thread(self, timeout: float = 10.0) -> bool:
        """Set ``stop``, join the loop for up to ``timeout`` s; True when it has ended."""
        self.stop.set()
        self.thread.join(timeout)
        return not self.thread.is_alive()

    def close(self) -> None:
        self.stop_thread()

    def counter(self, name: str) -> int:
        """One of the node's status counters."""
        return self.bus.status.get(name)

    def state(self) -> str:
        """The node's status state."""
        return self.bus.status.state


class _FrameMessage(Protocol):
    @property
    def frame_seq(self) -> int: ...


M = TypeVar("M", bound=_FrameMessage)


class _Takes(Protocol[M]):
    def take(self) -> M | None: ...


def next_for_frame(queue: _Takes[M], frame_seq: int | None, timeout: float, what: str) -> M:
    """The next message of ``queue`` for frame ``frame_seq`` (any frame when None),
    skipping (and dropping) the others; AssertionError naming ``what`` after ``timeout``
    s."""

    def next_one() -> M | None:
        while (m := queue.take()) is not None:
            if frame_seq is None or m.frame_seq == frame_seq:
                return m
        return None

    return wait_for(next_one, timeout, what)
