"""Lockstep: the pose that waits for its command, and the two waits it goes through.

The pose of frame n first waits for the grid of frame n (up to ``grid_wait`` s of wall
time from the pose's arrival), then, once that grid is in and a path is to be followed,
for the path of frame n (up to ``path_wait`` s from the grid's). Both follow the rule
of `services.runtime.lockstep` with latest-wins inputs: an input of frame n or later
answers. A newer pose supersedes the waiting one: its grid wait starts afresh, but a
path wait already running keeps its deadline (poses that keep coming while the planner
is down must not restart it each time, or none would ever be answered).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from services.controller.inputs import ReceivedPose
from services.runtime.lockstep import LockstepGate, Verdict


class PoseWait:
    """The pending pose (None: none) and its grid and path gates (wall time, s)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.pose: ReceivedPose | None = None
        self.grid = LockstepGate(clock, accept_newer=True)
        self.path = LockstepGate(clock, accept_newer=True)

    def start(self, pose: ReceivedPose, grid_wait: float) -> bool:
        """``pose`` now waits (for its grid first); True if it superseded a waiting pose."""
        superseded = self.pose is not None
        self.pose = pose
        self.grid.open(pose.msg.frame_seq, grid_wait, pose.received)
        self.path.supersede(pose.msg.frame_seq)
        return superseded

    def take(self) -> ReceivedPose | None:
        """The waiting pose, which waits no more."""
        pose, self.pose = self.pose, None
        self.grid.close()
        self.path.close()
        return pose

    @property
    def deadline(self) -> float:
        """When the current wait (the path's once it began, else the grid's) is over."""
        return self.path.deadline if self.path.is_open else self.grid.deadline

    def grid_verdict(self, newest: int | None, now: float) -> Verdict:
        """The grid wait, given the frame_seq of the newest grid held (None: none)."""
        return self.grid.verdict(newest, now)

    def path_verdict(self, newest: int | None, path_wait: float, now: float) -> Verdict:
        """The path wait (begun now, if not yet), given the newest path's frame_seq."""
        if not self.path.is_open and self.pose is not None:
            self.path.open(self.pose.msg.frame_seq, path_wait, now)
        return self.path.verdict(newest, now)


class StaleTimer:
    """When the stale-pose stop is due (monotonic wall time, s).

    ``pose_timeout`` after the later of the last pose's receipt and the command that
    answered it; then every ``dt`` until a pose arrives.
    """

    def __init__(self, now: float) -> None:
        self.fresh_since = now
        self.next_stop: float | None = None

    def pose_arrived(self, now: float) -> None:
        """A pose arrived: no stale stop is due until it goes stale."""
        self.fresh_since = now
        self.next_stop = None

    def answered(self, now: float) -> None:
        """A command answered the pose in hand: it counts as fresh from now."""
        self.fresh_since = now

    def due(self, pose_timeout: float) -> float:
        """When the next stale-pose stop goes out."""
        if self.next_stop is not None:
            return self.next_stop
        return self.fresh_since + pose_timeout

    def stopped(self, now: float, dt: float) -> float:
        """A stale-pose stop went out at ``now``; the next one is due ``dt`` s later."""
        self.next_stop = now + dt
        return self.next_stop
