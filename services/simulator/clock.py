"""The realtime clock's schedule: when the next step is due, and which ticks are dropped.

Times are monotonic wall-clock seconds. Pure: the caller reads the clock and sleeps.
"""

from __future__ import annotations

import math


def next_deadline(deadline: float, period: float, now: float) -> tuple[float, int]:
    """The deadline of the step after the one due at ``deadline``, and the ticks skipped.

    On schedule the next step is due one ``period`` (s, > 0) after ``deadline`` (s).
    When ``now`` (s) is a period or more past that (a stall, an overrun) the missed
    ticks are dropped, not made up with back-to-back steps: the deadline moves to the
    latest tick of the schedule that is not after ``now``, so one step is due at once,
    with the newest command, and the steps after it keep the schedule's phase.

    Returns:
        The new deadline (s) and the number of ticks skipped (0 on schedule).
    """
    due = deadline + period
    late = now - due
    if late < period:
        return due, 0
    skipped = math.floor(late / period)
    return due + skipped * period, skipped
