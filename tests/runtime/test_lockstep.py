"""The lockstep gate on a fake clock: which frame answers, when the wait is over."""

from __future__ import annotations

import pytest

from services.runtime.lockstep import LockstepGate


class FakeClock:
    """Monotonic time that moves only when told (s)."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def opened(
    frame: int, timeout: float, accept_newer: bool = False
) -> tuple[FakeClock, LockstepGate]:
    """A gate opened for ``frame`` at 0 s on its fake clock, to wait ``timeout`` s."""
    clock = FakeClock(0.0)
    gate = LockstepGate(clock, accept_newer=accept_newer)
    gate.open(frame, timeout)
    return clock, gate


def test_a_closed_gate_awaits_nothing() -> None:
    gate = LockstepGate(FakeClock())
    assert not gate.is_open and gate.frame is None
    assert not gate.answers(0) and not gate.expired()
    assert gate.remaining() == 0.0
    assert gate.verdict(5) == "waiting"


def test_exact_gate_takes_only_the_awaited_frame() -> None:
    gate = LockstepGate(FakeClock())
    gate.open(7, 0.5)
    assert gate.is_open and gate.frame == 7
    assert gate.answers(7)
    assert not gate.answers(6)  # a late answer to an earlier frame is stale
    assert not gate.answers(8)  # not a frame this gate published
    assert not gate.answers(None)


def test_newer_accepting_gate_takes_the_frame_or_a_later_one() -> None:
    gate = LockstepGate(FakeClock(), accept_newer=True)
    gate.open(7, 0.5)
    assert gate.answers(7) and gate.answers(9)
    assert not gate.answers(6) and not gate.answers(None)


def test_deadline_is_timeout_after_opening_on_the_injected_clock() -> None:
    clock = FakeClock(10.0)
    gate = LockstepGate(clock)
    gate.open(3, 0.25)
    assert gate.deadline == pytest.approx(10.25)
    clock.t = 10.1
    assert gate.remaining() == pytest.approx(0.15)
    assert not gate.expired() and gate.verdict(2) == "waiting"
    clock.t = 10.25
    assert gate.remaining() == pytest.approx(0.0) and gate.expired()
    assert gate.verdict(2) == "timed_out"
    assert gate.verdict(None) == "timed_out"


def test_an_answer_in_hand_wins_over_the_deadline() -> None:
    clock, gate = opened(1, 0.1)
    clock.t = 5.0
    assert gate.verdict(1) == "answered"


def test_given_now_is_used_instead_of_the_clock() -> None:
    clock = FakeClock(1000.0)  # never read when now is given
    gate = LockstepGate(clock, accept_newer=True)
    gate.open(4, 2.0, now=1.0)
    assert gate.deadline == 3.0
    assert gate.remaining(now=2.5) == 0.5
    assert gate.verdict(3, now=2.9) == "waiting"
    assert gate.verdict(3, now=3.0) == "timed_out"
    assert gate.verdict(4, now=3.0) == "answered"


def test_reopening_for_a_newer_frame_restarts_the_wait() -> None:
    clock, gate = opened(1, 1.0)
    clock.t = 0.9
    gate.open(2, 1.0)
    assert gate.frame == 2 and gate.deadline == pytest.approx(1.9)
    assert not gate.answers(1)
    clock.t = 1.5
    assert gate.verdict(None) == "waiting"


def test_closing_ends_the_wait() -> None:
    clock, gate = opened(1, 0.1)
    clock.t = 1.0
    gate.close()
    assert not gate.is_open and not gate.expired() and not gate.answers(1)


def test_superseding_keeps_the_running_deadline() -> None:
    clock, gate = opened(1, 1.0, accept_newer=True)
    clock.t = 0.6
    gate.supersede(2)
    assert gate.frame == 2 and gate.deadline == 1.0
    assert not gate.answers(1) and gate.answers(2)
    clock.t = 1.0
    assert gate.verdict(1) == "timed_out"


def test_superseding_a_closed_gate_opens_nothing() -> None:
    gate = LockstepGate(FakeClock())
    gate.supersede(3)
    assert not gate.is_open and gate.frame is None
