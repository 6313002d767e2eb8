"""The lockstep rule: answer frame n, or time out.

In ``clock = "lockstep"`` the simulation advances one frame at a time. The simulator
publishes frame n and does not step the world until the answer to frame n arrives:
the VelocityCommand whose ``frame_seq`` is n. Every stage between them answers frame
n with a message whose header carries ``frame_seq = n`` (perception's pose, the
mapper's library, the cbf's grid, the planner's path), so whoever waits for frame n
recognises its answer by that number alone, never by wall time.

A wait is bounded: it has a deadline (a timeout after it began, wall time). Past the
deadline the waiter stops waiting and acts as if the stage that did not answer is
down: the simulator applies zero velocity (``late_steps``); the controller answers
the pose with a zero ``stale_input`` command when the frame's grid did not come, or
follows the goal when the frame's path did not come. Nothing waits forever, and
nothing uses an older answer as if it were the answer to frame n.

An answer is either *exact* (only ``frame_seq == n`` answers, any other is stale: the
simulator, whose commands are queued) or *newer-accepting* (``frame_seq >= n``
answers: latest-wins inputs such as the grid may skip frames, and a grid of a later
frame holds frame n's data).

:class:`LockstepGate` is that rule for one waiter, one frame at a time. It computes
nothing from the clock but the deadline and what remains of it; ``now`` can be given
to every call (the controller passes the one ``now`` of its cycle), else the injected
clock is read.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Literal

__all__ = ["LockstepGate", "Verdict"]

Verdict = Literal["answered", "timed_out", "waiting"]


class LockstepGate:
    """Waits for the answer to one frame at a time, until a deadline (wall time, s)."""

    def __init__(
        self, clock: Callable[[], float] = time.monotonic, *, accept_newer: bool = False
    ) -> None:
        """A closed gate.

        clock: monotonic wall time, s (a fake clock in tests).
        accept_newer: a ``frame_seq`` above the awaited frame answers too (latest-wins
        inputs); otherwise only the awaited frame's own does.
        """
        self.clock = clock
        self.accept_newer = accept_newer
        self.frame: int | None = None
        """The frame awaited, None when the gate is closed (nothing awaited)."""
        self.deadline = 0.0
        """Wall time (s, of ``clock``) after which the wait for ``frame`` is over."""

    @property
    def is_open(self) -> bool:
        """Whether a frame is awaited."""
        return self.frame is not None

    def open(self, frame: int, timeout: float, now: float | None = None) -> None:
        """Await ``frame`` for ``timeout`` s from ``now`` (default: the clock's now).

        Opening again (a newer frame supersedes the awaited one) restarts the wait.
        """
        self.frame = frame
        self.deadline = (self.clock() if now is None else now) + timeout

    def supersede(self, frame: int) -> None:
        """Await ``frame`` instead, within the deadline already running (if open).

        For a stage that may be down: frames that keep coming must not restart the wait
        for it each time, or a stage that never answers would hold every frame forever.
        """
        if self.frame is not None:
            self.frame = frame

    def close(self) -> None:
        """Stop awaiting (the frame was answered, or its wait is given up)."""
        self.frame = None

    def answers(self, frame_seq: int | None) -> bool:
        """Whether an input of ``frame_seq`` (None: no input) answers the awaited frame."""
        if self.frame is None or frame_seq is None:
            return False
        return frame_seq >= self.frame if self.accept_newer else frame_seq == self.frame

    def remaining(self, now: float | None = None) -> float:
        """Seconds left until the deadline (<= 0 once it passed; 0 if closed)."""
        if self.frame is None:
            return 0.0
        return self.deadline - (self.clock() if now is None else now)

    def expired(self, now: float | None = None) -> bool:
        """Whether the wait for the awaited frame is over (False if closed)."""
        return self.frame is not None and self.remaining(now) <= 0.0

    def verdict(self, newest: int | None, now: float | None = None) -> Verdict:
        """Where the wait stands, given the ``frame_seq`` of the newest input held.

        ``answered`` if it answers the awaited frame (even past the deadline: an answer
        in hand is used), else ``timed_out`` past the deadline, else ``waiting``. The
        gate stays open; the caller closes it when it acts on the verdict.
        """
        if self.answers(newest):
            return "answered"
        return "timed_out" if self.expired(now) else "waiting"
