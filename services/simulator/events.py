"""The scenario's scripted object moves: when each starts, and where the object is.

Times are simulation seconds; positions world-frame metres, headings rad. A move runs
kinematically: linear interpolation of the centre from where the object was when the
move began to ``move_to``, and of the heading along the shorter way.
"""

from __future__ import annotations

from dataclasses import dataclass

from services.foundation.scenario import EventSpec, Scenario
from services.foundation.se2 import wrap_angle
from services.simulator.errors import SimulatorError

T_EPS = 1e-9
"""Tolerance on accumulated simulation time when comparing with event times, s."""


@dataclass
class ScriptedMove:
    """One scripted move of object :attr:`index` and its progress."""

    spec: EventSpec
    index: int
    """the object's index in the scenario"""
    time: float
    """when the move starts, s (the spec's time, or earlier if triggered)"""
    start: tuple[float, float, float] | None = None
    """the object's x, y (m) and heading (rad) when the move began; None before"""
    done: bool = False

    def due(self, t: float) -> bool:
        """Whether the move is running (or must finish) at time ``t`` (s)."""
        return not self.done and t >= self.time - T_EPS

    def pose_at(self, t: float) -> tuple[float, float, float]:
        """The object's x, y (m) and heading (rad) at ``t``; marks the move done at its end.

        Raises:
            SimulatorError: the move has not begun (``start`` is unset).
        """
        if self.start is None:
            raise SimulatorError(f"event: the move of object {self.index} has not begun")
        spec = self.spec
        x0, y0, h0 = self.start
        h1 = h0 if spec.heading is None else spec.heading
        if t >= self.time + spec.duration - T_EPS:
            progress = 1.0
            self.done = True
        else:
            progress = (t - self.time) / spec.duration
        return (
            x0 + progress * (spec.move_to[0] - x0),
            y0 + progress * (spec.move_to[1] - y0),
            h1 if self.done else h0 + progress * wrap_angle(h1 - h0),
        )


def schedule(scenario: Scenario) -> list[ScriptedMove]:
    """The scenario's scripted moves in order of their scripted time."""
    return [
        ScriptedMove(ev, scenario.object_index(ev.object), ev.time)
        for ev in sorted(scenario.events, key=lambda e: e.time)
    ]


def trigger(moves: list[ScriptedMove], index: int | None, now: float) -> int:
    """Make move ``index`` (default: the next not yet started) start at ``now`` (s).

    Returns:
        The index of the triggered move.

    Raises:
        SimulatorError: no such move, or it has already started.
    """
    pending = [i for i, ev in enumerate(moves) if ev.start is None]
    if index is None:
        if not pending:
            raise SimulatorError("event: every scripted event has already started")
        index = min(pending, key=lambda i: moves[i].time)
    if not 0 <= index < len(moves):
        raise SimulatorError(f"event: no event {index} (scenario has {len(moves)})")
    if index not in pending:
        raise SimulatorError(f"event: event {index} has already started")
    moves[index].time = now
    return index
