"""The object library at a subscriber's bus edge: ObjectLibrary/2 in, full libraries out.

:class:`LibraryInbox` is the mailbox a subscription of ``mapper/objects`` decodes into:
it feeds every ObjectLibrary/2 to a :class:`schemas.library.LibraryAssembler` as it
arrives (in the transport's thread: the assembler only looks TSDFs up, it computes
nothing) and hands each rebuilt full ObjectLibrary/1 to the service's own mailbox
(latest-wins or a queue), so the service sees exactly what ObjectLibrary/1 gave it.
Every message is fed, also those a latest-wins mailbox then drops, so no delta is
skipped.

A delta it cannot rebuild (the subscriber started after the key library, lost a
message, or the mapper restarted) is not handed over: it is counted
(``library_gaps``, and ``library_stale`` for a message older than one handed over) and
answered with a LibraryRequest/1 on ``mapper/library_request``, at most one per
``REQUEST_EVERY`` seconds (counted in ``library_requests``), so the mapper's next
library is a key library. The reason goes to ``last_error`` and is logged once per kind.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

from schemas.keys import LIBRARY_REQUEST, OBJECTS
from schemas.library import LibraryAssembler, LibraryGapError, LibraryStreamError, StaleLibraryError
from schemas.messages import LibraryRequest, ObjectLibrary, ObjectLibraryDelta
from services.bus.mailbox import Mailbox
from services.bus.status import LogOnce

if TYPE_CHECKING:
    from services.bus.core import Bus

log = logging.getLogger("semnav.bus")
_log_once = LogOnce(log, 16)

REQUEST_EVERY = 0.25
"""s of wall time: the shortest interval between two key-library requests of one inbox."""


class LibraryInbox(Mailbox[ObjectLibraryDelta]):
    """Rebuilds full libraries as they arrive and hands them to ``out``."""

    def __init__(self, bus: Bus, out: Mailbox[ObjectLibrary]) -> None:
        super().__init__(None)
        self._bus = bus
        self.out = out
        self.assembler = LibraryAssembler()
        self._requests = bus.publisher(LIBRARY_REQUEST)
        self._last_request = -float("inf")
        self.unbuilt = 0
        """Messages not handed over (gaps and stale ones)."""

    def _put(self, item: ObjectLibraryDelta) -> None:
        try:
            library = self.assembler.feed(item)
        except StaleLibraryError as exc:
            self._report("library_stale", exc)
            return
        except LibraryGapError as exc:
            self._report("library_gaps", exc)
            self.request(str(exc))
            return
        self.out.put(library)

    def _report(self, counter: str, exc: LibraryStreamError) -> None:
        status = self._bus.status
        self.unbuilt += 1
        status.count(counter)
        status.last_error = f"mapper/objects: {exc}"[:500]
        _log_once(logging.INFO, f"{self._bus.service}: {exc.kind}", f"{self._bus.service}: {exc}")

    def request(self, reason: str) -> None:
        """Ask the mapper for a key library (rate-limited to one per ``REQUEST_EVERY``)."""
        now = time.monotonic()
        if now - self._last_request < REQUEST_EVERY:
            return
        self._last_request = now
        self._bus.status.count("library_requests")
        self._requests.put(LibraryRequest(reason=reason[:256]))


def subscribe_library(bus: Bus, out: Mailbox[ObjectLibrary]) -> LibraryInbox:
    """Subscribe ``bus`` to ``mapper/objects``, full libraries into ``out``."""
    inbox = LibraryInbox(bus, out)
    bus.subscribe(OBJECTS, inbox)
    return inbox
