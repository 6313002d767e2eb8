"""Replay pacing and the lockstep plan of a recording (pure).

* ``--rate R``: message i is due ``(log_time_i - log_time_0) / R`` after the replay's
  start (R = 1.0 is the original timing, 2.0 twice as fast).
* ``--lockstep``: the recording is cut into steps, one per frame: every replayed message
  received before the frame (goal, settings ...) goes out first, then the frame; the
  next step starts when the controller answered that frame (a VelocityCommand with its
  ``frame_seq``), as the simulator's lockstep clock does.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

from schemas.codec import unpack
from schemas.errors import WireError
from services.recorder.reader import RawMessage

FRAME_KEY = "sim/frame"


@dataclass(frozen=True)
class RatePacer:
    """When each message is due, in seconds after the start of the replay."""

    rate: float
    first_log_ns: int

    def __post_init__(self) -> None:
        if not self.rate > 0.0:
            raise ValueError(f"rate: {self.rate} is not > 0")

    def due(self, log_ns: int) -> float:
        """Wall seconds after the first message at which the one logged at ``log_ns`` is due."""
        return max(log_ns - self.first_log_ns, 0) / 1e9 / self.rate


@dataclass
class Step:
    """One lockstep step: messages to publish first, then the frame.

    One lockstep step: messages to publish first, then the frame (None at the end:
    what came after the last frame).
    """

    before: list[RawMessage] = field(default_factory=list)
    frame: RawMessage | None = None
    frame_seq: int = -1


def header(payload: bytes) -> dict[str, object]:
    """The header fields of a wire payload (``seq``, ``stamp``, ``frame_seq``, ...)."""
    obj = unpack(payload)
    return {k: obj.get(k) for k in ("schema", "seq", "stamp", "frame_seq", "wall_time", "source")}


def frame_seq_of(payload: bytes) -> int:
    """A Frame/1 payload's ``seq`` (its frame number); WireError if it has none."""
    seq = header(payload).get("seq")
    if not isinstance(seq, int) or isinstance(seq, bool):
        raise WireError("seq", f"frame without an integer seq ({seq!r})")
    return seq


def lockstep_steps(messages: Iterable[RawMessage]) -> Iterator[Step]:
    """Group messages (in file order) into steps, one per frame."""
    step = Step()
    for m in messages:
        if m.key == FRAME_KEY:
            step.frame, step.frame_seq = m, frame_seq_of(m.data)
            yield step
            step = Step()
        else:
            step.before.append(m)
    if step.before:
        yield step
