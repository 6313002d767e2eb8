"""The stack's start goal: served latched until a newer goal supersedes it, then withdrawn.

``semnav up`` hands the supervisor the scenario's goal. Its latched publisher serves that
goal to every service that starts later (a restarted controller or planner), which is
what a stack just started needs. Once someone sends a newer goal (a click on the
dashboard, a client), serving the start goal any longer is wrong: should the newer goal's
sender go away, a controller restarted after that would get the start goal back and drive
to a goal the user replaced. So the supervisor withdraws its publisher (and with it the
kept message) as soon as it sees a newer goal. A service that starts after the newer
goal's sender has gone gets no goal and waits for one (``no_goal``), rather than a
superseded one.
"""

from __future__ import annotations

import logging

from schemas.keys import GOAL
from schemas.messages import Goal
from services.bus import Bus, Latest, Publisher, latched_order

log = logging.getLogger("semnav.supervisor")


class StartGoal:
    """The start goal on ``bus``: sent at construction, withdrawn by :meth:`check`.

    Subscribes to ``goal`` (latched) before it sends, so it sees its own goal and every
    later one; the mailbox only hands over goals newer than those it already holds.
    """

    def __init__(self, bus: Bus, goal: Goal) -> None:
        self._goals: Latest[Goal] = bus.latest(GOAL)
        self._pub: Publisher[Goal] | None = bus.publisher(GOAL)
        self.sent = self._pub.put(goal)
        """The start goal as it went out (header stamped)."""
        self.superseded_by: Goal | None = None
        """The goal that made it withdraw (None while it is served)."""

    @property
    def served(self) -> bool:
        """Whether a service starting now can still get the start goal from it."""
        return self._pub is not None

    def check(self) -> bool:
        """Withdraw the start goal if a newer goal is on the wire; True when it just did.

        Called from the supervisor's loop, never from a bus callback.
        """
        if self._pub is None:
            return False
        newest = self._goals.peek()
        if newest is None or latched_order(newest) <= latched_order(self.sent):
            return False
        self._pub.close()
        self._pub = None
        self.superseded_by = newest
        log.info(
            "goal (%.2f, %.2f) from %s supersedes the start goal; no longer serving it",
            newest.x,
            newest.y,
            newest.source,
        )
        return True
