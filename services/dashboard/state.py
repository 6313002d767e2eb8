"""The dashboard's state model: the newest message of every stream, derived histories.

Pure; no viser, no bus.

The node's loop moves messages from the bus mailboxes into :meth:`DashboardState.ingest`;
the view reads the state and compares :attr:`DashboardState.versions` with what it drew
last, so each layer is rebuilt only when its stream changed.
"""

from __future__ import annotations

import collections
from typing import TypeVar

from schemas.keys import TOPICS
from schemas.messages import (
    Frame,
    GroundTruth,
    Message,
    ObjectLibrary,
    PoseEstimate,
    ServiceStatus,
    SimEvent,
    VelocityCommand,
)
from services.dashboard.config import DashboardSettings
from services.dashboard.health import HealthTable
from services.dashboard.history import SeriesHistory, TrajectoryBuffer

M = TypeVar("M", bound=Message)

EVENT_STREAM = "sim/events"
STATUS_STREAM = "status/*"

LIBRARY_STREAM = "mapper/objects"

STATE_STREAMS: dict[str, type[Message]] = {
    suffix: ObjectLibrary if suffix == LIBRARY_STREAM else model
    for suffix, model in TOPICS.items()
    # events are queued; control and key-library requests are ours
    if suffix not in (EVENT_STREAM, "sim/control", "mapper/library_request")
}
"""Latest-wins streams the dashboard shows (the contract's topics): suffix -> model.

``mapper/objects`` holds full libraries (ObjectLibrary/1), rebuilt from the mapper's
ObjectLibrary/2 at the bus edge (:meth:`services.bus.Bus.latest_library`)."""


def object_key(object_id: int, class_name: str) -> str:
    """Series label of a mapped object in the consistency plot."""
    return f"#{object_id} {class_name}"


class DashboardState:
    """Everything the dashboard shows, updated one message at a time."""

    def __init__(self, settings: DashboardSettings) -> None:
        self.settings = settings
        self.latest: dict[str, Message] = {}
        self.versions: collections.Counter[str] = collections.Counter()
        """Messages ingested per stream suffix (a view redraws when this moves)."""
        n, step = settings.trajectory_length, settings.trajectory_min_step
        self.truth_path = TrajectoryBuffer(n, step)
        self.estimate_path = TrajectoryBuffer(n, step)
        self.odometry_path = TrajectoryBuffer(n, step)
        self.consistency = SeriesHistory(settings.plot_window)
        self.clearance = SeriesHistory(settings.plot_window)
        self.solve_ms: collections.deque[float] = collections.deque(maxlen=100)
        self.command_status: collections.Counter[str] = collections.Counter()
        """Statuses of the commands that answer a frame (as run.json counts them)."""
        self.waiting_commands = 0
        """Commands sent before the first frame (the stack waiting for its clock)."""
        self.events: collections.deque[SimEvent] = collections.deque(maxlen=20)
        self.health = HealthTable(settings.expected_services, settings.status_timeout)

    def get(self, suffix: str, model: type[M]) -> M | None:
        """The newest message on ``suffix`` (None before the first)."""
        msg = self.latest.get(suffix)
        return msg if isinstance(msg, model) else None

    def ingest(self, suffix: str, msg: Message, now: float) -> None:
        """Take one message from stream ``suffix`` (``now``: monotonic s, for health)."""
        if isinstance(msg, ServiceStatus):
            self.health.update_status(msg, now)
            self.versions[STATUS_STREAM] += 1
            return
        if isinstance(msg, SimEvent):
            self.events.append(msg)
            self.versions[EVENT_STREAM] += 1
            return
        self.latest[suffix] = msg
        self.versions[suffix] += 1
        if isinstance(msg, GroundTruth):
            self.truth_path.append(msg.stamp, msg.robot.x, msg.robot.y)
            self.clearance.add("clearance", msg.stamp, msg.clearance)
        elif isinstance(msg, PoseEstimate):
            self.estimate_path.append(msg.stamp, msg.x, msg.y)
        elif isinstance(msg, Frame):
            self.odometry_path.append(msg.stamp, msg.odometry.x, msg.odometry.y)
        elif isinstance(msg, ObjectLibrary):
            for o in msg.objects:
                self.consistency.add(object_key(o.id, o.class_name), msg.stamp, o.consistency)
        elif isinstance(msg, VelocityCommand):
            self.solve_ms.append(msg.solve_ms)
            if msg.frame_seq >= 0:
                self.command_status[msg.status] += 1
            else:
                self.waiting_commands += 1

    def set_alive(self, services: set[str]) -> None:
        """The services holding a liveliness token now."""
        self.health.set_alive(services)

    def robot_pose(self) -> tuple[float, float, float, str] | None:
        """Best known robot pose ``(x, y, theta, source)``, m and rad, world frame.

        Truth, else estimate, else odometry; None before any.
        """
        truth = self.get("sim/truth", GroundTruth)
        if truth is not None:
            return truth.robot.x, truth.robot.y, truth.robot.theta, "truth"
        est = self.get("perception/pose", PoseEstimate)
        if est is not None:
            return est.x, est.y, est.theta, "estimate"
        frame = self.get("sim/frame", Frame)
        if frame is not None:
            o = frame.odometry
            return o.x, o.y, o.theta, "odometry"
        return None
