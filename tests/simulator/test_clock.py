"""The realtime schedule on concrete numbers (s): no wall clock, no sleeps."""

from __future__ import annotations

import pytest

from services.simulator.clock import next_deadline

PERIOD = 0.25  # 4 Hz, exact in binary so the deadlines compare exactly


def steps_due(deadline: float, now: float) -> int:
    """How many steps a loop reading ``now`` takes before its next deadline is ahead."""
    due = 0
    while True:
        deadline, _ = next_deadline(deadline, PERIOD, now)
        if deadline > now:
            return due
        due += 1


@pytest.mark.parametrize("now", [9.9, 10.0, 10.2, 10.25])
def test_on_schedule_the_next_deadline_is_one_period_on(now: float) -> None:
    assert next_deadline(10.0, PERIOD, now) == (10.25, 0)


def test_on_schedule_the_deadlines_are_those_of_adding_the_period() -> None:
    period = 0.2  # not exact in binary: the same additions, the same floats
    deadline = expected = 3.7
    for _ in range(1000):
        deadline, skipped = next_deadline(deadline, period, deadline + 0.1)
        expected += period
        assert (deadline, skipped) == (expected, 0)


def test_late_by_less_than_a_period_steps_at_once_on_the_schedule() -> None:
    assert next_deadline(10.0, PERIOD, 10.4) == (10.25, 0)
    assert next_deadline(10.25, PERIOD, 10.4) == (10.5, 0)


def test_late_by_one_period_skips_one_tick() -> None:
    assert next_deadline(10.0, PERIOD, 10.5) == (10.5, 1)


def test_a_five_second_stall_drops_the_missed_ticks() -> None:
    # last step due at 10.0, the loop next looks at 15.1: ticks 10.25 .. 14.75 are dropped
    assert next_deadline(10.0, PERIOD, 15.1) == (15.0, 19)
    assert next_deadline(15.0, PERIOD, 15.1) == (15.25, 0)


def test_after_a_stall_one_step_is_due_not_a_burst() -> None:
    assert steps_due(10.0, 15.1) == 1  # adding the period every step gave 20
    assert steps_due(10.0, 10.2) == 0
    assert steps_due(10.0, 10.3) == 1


@pytest.mark.parametrize("now", [10.5, 10.6, 11.0, 12.3, 1e4 + 0.1])
def test_a_late_deadline_is_on_the_schedule_within_a_period_before_now(now: float) -> None:
    deadline, skipped = next_deadline(10.0, PERIOD, now)
    assert skipped >= 1
    assert deadline == 10.25 + skipped * PERIOD
    assert now - PERIOD < deadline <= now
