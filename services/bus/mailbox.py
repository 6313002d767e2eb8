"""Where subscription callbacks hand decoded messages to a service's own loop.

A callback only decodes and calls :meth:`Mailbox.put`; the loop takes messages out.
``Latest`` keeps only the newest message (state streams: pose, grid, goal);
``Queue`` keeps every message up to a bound (streams where each one matters), dropping
the oldest and counting the drop when the loop falls behind.
"""

from __future__ import annotations

import abc
import collections
import threading
from typing import Generic, TypeVar

T = TypeVar("T")


class Wakeup:
    """One event a service loop waits on; every mailbox of a bus sets it on put."""

    def __init__(self) -> None:
        self._event = threading.Event()

    def set(self) -> None:
        """Wake every waiter."""
        self._event.set()

    def wait(self, timeout: float | None) -> bool:
        """Wait until any mailbox received something (or timeout); True if woken.

        The event is cleared before returning, so the caller must then look at every
        mailbox it cares about: anything put before the clear is already there.
        """
        woke = self._event.wait(timeout)
        self._event.clear()
        return woke


class Mailbox(abc.ABC, Generic[T]):
    """Base of the two hand-over policies; thread-safe."""

    def __init__(self, wakeup: Wakeup | None = None) -> None:
        self._lock = threading.Lock()
        self._wakeup = wakeup
        self.received = 0
        self.dropped = 0

    def put(self, item: T) -> None:
        """Hand over one item (from the transport's thread)."""
        with self._lock:
            self.received += 1
            self._put(item)
        if self._wakeup is not None:
            self._wakeup.set()

    @abc.abstractmethod
    def _put(self, item: T) -> None:
        """Store one item (called with the lock held)."""


class Latest(Mailbox[T]):
    """Latest wins: ``take`` returns the newest unseen message, ``peek`` the newest."""

    def __init__(self, wakeup: Wakeup | None = None) -> None:
        super().__init__(wakeup)
        self._item: T | None = None
        self._fresh = False

    def _put(self, item: T) -> None:
        if self._fresh:
            self.dropped += 1
        self._item = item
        self._fresh = True

    def take(self) -> T | None:
        """The newest message if it has not been taken yet, else None."""
        with self._lock:
            if not self._fresh:
                return None
            self._fresh = False
            return self._item

    def peek(self) -> T | None:
        """The newest message, taken or not (None before the first)."""
        with self._lock:
            return self._item


class Queue(Mailbox[T]):
    """FIFO up to ``maxlen``; the oldest is dropped (and counted) when full."""

    def __init__(self, maxlen: int = 64, wakeup: Wakeup | None = None) -> None:
        super().__init__(wakeup)
        self._items: collections.deque[T] = collections.deque()
        self._maxlen = maxlen

    def _put(self, item: T) -> None:
        if len(self._items) >= self._maxlen:
            self._items.popleft()
            self.dropped += 1
        self._items.append(item)

    def take(self) -> T | None:
        """The oldest message, or None when empty."""
        with self._lock:
            return self._items.popleft() if self._items else None

    def drain(self) -> list[T]:
        """Every queued message, oldest first."""
        with self._lock:
            items = list(self._items)
            self._items.clear()
            return items

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)
