"""Key expressions of the contract, under a configurable namespace (default ``semnav``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from schemas.messages import (
    CbfGrid,
    Frame,
    Goal,
    GroundTruth,
    LibraryRequest,
    Message,
    ObjectLibraryDelta,
    Observations,
    Path,
    Plan,
    PoseEstimate,
    Reset,
    ServiceStatus,
    SettingsUpdate,
    SimControl,
    SimEvent,
    VelocityCommand,
)

DEFAULT_NAMESPACE = "semnav"

M = TypeVar("M", bound=Message)


@dataclass(frozen=True)
class Topic(Generic[M]):
    """A key suffix (under the namespace) and the one message type published on it.

    ``bus.publisher(topic)`` and ``bus.latest(topic)`` take a Topic, so a key cannot be
    paired with the wrong model: the constants below are the contract's topics.
    """

    suffix: str
    model: type[M]
    latched: bool = False
    """Published on change only; a late subscriber gets the newest held message."""


SIM_FRAME = Topic("sim/frame", Frame)
SIM_TRUTH = Topic("sim/truth", GroundTruth)
SIM_EVENTS = Topic("sim/events", SimEvent)
SIM_CONTROL = Topic("sim/control", SimControl)
OBSERVATIONS = Topic("perception/observations", Observations)
POSE = Topic("perception/pose", PoseEstimate)
OBJECTS = Topic("mapper/objects", ObjectLibraryDelta)
"""ObjectLibrary/2: rebuild full libraries with :class:`schemas.library.LibraryAssembler`."""
LIBRARY_REQUEST = Topic("mapper/library_request", LibraryRequest)
"""Asks the mapper for a key library on its next publication (a receiver that cannot
rebuild the library from the deltas it has)."""
CBF_GRID = Topic("cbf/grid", CbfGrid)
CMD_VEL = Topic("controller/cmd_vel", VelocityCommand)
PLAN = Topic("controller/plan", Plan)
PATH = Topic("planner/path", Path)
GOAL = Topic("goal", Goal, latched=True)
RESET = Topic("reset", Reset)

CONTRACT: tuple[Topic[Any], ...] = (
    SIM_FRAME,
    SIM_TRUTH,
    SIM_EVENTS,
    OBSERVATIONS,
    POSE,
    OBJECTS,
    LIBRARY_REQUEST,
    CBF_GRID,
    CMD_VEL,
    PLAN,
    PATH,
    GOAL,
    SIM_CONTROL,
    RESET,
)
"""Every data topic of the contract (docs/wire.md)."""

TOPICS: dict[str, type[Message]] = {t.suffix: t.model for t in CONTRACT}
"""Key suffix -> the one schema published on it."""

LATCHED: frozenset[str] = frozenset(t.suffix for t in CONTRACT if t.latched)
"""Latched topics: state that is published on change only, so a subscriber that starts
late (a restarted controller, a dashboard opened later) gets the newest message that is
still held by a live publisher (the bus's publishers of these keys keep their last
message; its subscribers ask for it when they start, and keep the newest by
``wall_time``: a message older than one already delivered is dropped)."""

ALL_STATUS = Topic("status/*", ServiceStatus)
"""Every service's ServiceStatus (a wildcard subscription)."""

DELAY_SUFFIX = "diag/delay"
"""``<ns>/diag/delay/<service>``: SettingsUpdate messages that delay a service's output
(fault injection, docs/faults.md)."""
MAX_DELAY_MS = 60_000
"""Largest per-message output delay a delay request may ask for, ms."""
MAX_DELAY_SECONDS = 3600.0
"""Longest a delay request may last, s."""


def status_topic(service: str) -> Topic[ServiceStatus]:
    """The 1 Hz ServiceStatus of one service."""
    return Topic(f"status/{service}", ServiceStatus)


def settings_topic(service: str) -> Topic[SettingsUpdate]:
    """Live SettingsUpdate messages for one service."""
    return Topic(f"settings/{service}", SettingsUpdate)


def delay_topic(service: str) -> Topic[SettingsUpdate]:
    """Output-delay fault injection for one service (:data:`DELAY_SUFFIX`)."""
    return Topic(f"{DELAY_SUFFIX}/{service}", SettingsUpdate)


@dataclass(frozen=True)
class Keys:
    """Concrete key expressions for one namespace."""

    namespace: str = DEFAULT_NAMESPACE

    def __post_init__(self) -> None:
        ns = self.namespace
        if not ns or any(c in ns for c in "*$?#") or ns.startswith("/") or ns.endswith("/"):
            raise ValueError(f"namespace {ns!r} is not a valid key prefix")

    def key(self, suffix: str) -> str:
        """Full key for a topic suffix, e.g. ``key("sim/frame") == "semnav/sim/frame"``."""
        return f"{self.namespace}/{suffix}"

    def alive(self, service: str) -> str:
        """Key of a service's liveliness token."""
        return f"{self.namespace}/alive/{service}"


def schema_for(suffix: str) -> type[Message]:
    """The model of a topic suffix (``status/<service>`` gives ServiceStatus)."""
    if suffix.startswith("status/"):
        return ServiceStatus
    if suffix.startswith("settings/"):
        return SettingsUpdate
    try:
        return TOPICS[suffix]
    except KeyError:
        raise KeyError(f"no topic {suffix!r} in the contract") from None
