"""Key expressions of the contract, under a configurable namespace (default ``semnav``)."""

from __future__ import annotations

from dataclasses import dataclass

from schemas.messages import (
    CbfGrid,
    Frame,
    Goal,
    GroundTruth,
    Message,
    ObjectLibrary,
    Observations,
    Path,
    Plan,
    PoseEstimate,
    ServiceStatus,
    SettingsUpdate,
    SimControl,
    SimEvent,
    VelocityCommand,
)

DEFAULT_NAMESPACE = "semnav"

TOPICS: dict[str, type[Message]] = {
    "sim/frame": Frame,
    "sim/truth": GroundTruth,
    "sim/events": SimEvent,
    "perception/observations": Observations,
    "perception/pose": PoseEstimate,
    "mapper/objects": ObjectLibrary,
    "cbf/grid": CbfGrid,
    "controller/cmd_vel": VelocityCommand,
    "controller/plan": Plan,
    "planner/path": Path,
    "goal": Goal,
    "sim/control": SimControl,
}
"""Key suffix -> the one schema published on it."""

LATCHED: frozenset[str] = frozenset({"goal"})
"""Latched topics: state that is published on change only, so a subscriber that starts
late (a restarted controller, a dashboard opened later) gets the newest message that is
still held by a live publisher (the bus's publishers of these keys keep their last
message; its subscribers ask for it when they start, and keep the newest by
``wall_time``: a message older than one already delivered is dropped)."""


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

    def status(self, service: str) -> str:
        """Key of a service's 1 Hz ServiceStatus."""
        return f"{self.namespace}/status/{service}"

    def settings(self, service: str) -> str:
        """Key of live SettingsUpdate messages for a service."""
        return f"{self.namespace}/settings/{service}"

    def alive(self, service: str) -> str:
        """Key of a service's liveliness token."""
        return f"{self.namespace}/alive/{service}"

    @property
    def all_status(self) -> str:
        return f"{self.namespace}/status/*"

    @property
    def all_alive(self) -> str:
        return f"{self.namespace}/alive/*"

    frame = property(lambda self: self.key("sim/frame"))
    truth = property(lambda self: self.key("sim/truth"))
    events = property(lambda self: self.key("sim/events"))
    observations = property(lambda self: self.key("perception/observations"))
    pose = property(lambda self: self.key("perception/pose"))
    objects = property(lambda self: self.key("mapper/objects"))
    grid = property(lambda self: self.key("cbf/grid"))
    cmd_vel = property(lambda self: self.key("controller/cmd_vel"))
    plan = property(lambda self: self.key("controller/plan"))
    path = property(lambda self: self.key("planner/path"))
    goal = property(lambda self: self.key("goal"))
    sim_control = property(lambda self: self.key("sim/control"))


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
