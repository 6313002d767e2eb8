"""What one run records from the bus: truth, commands, poses, libraries, grids, paths.

:class:`RunCapture` subscribes to the keys a run needs and turns their messages into the
rows of a :class:`~services.runner.record.RunRecord` (and the kept CBF grids of the
figures); it knows how a run ends as far as the bus shows it (the simulator's
``scenario_end``, frames starting again, the progress rule's ``stuck``).
"""

from __future__ import annotations

import time
from dataclasses import fields
from typing import Any, TypeVar

from pydantic import BaseModel

from schemas.keys import CBF_GRID, CMD_VEL, PATH, POSE, SIM_EVENTS, SIM_TRUTH
from schemas.messages import CbfGrid, ObjectLibrary
from services.bus import Bus, Queue
from services.bus.library import subscribe_library
from services.runner.figures import GridSnapshot
from services.runner.progress import RunJudge
from services.runner.record import (
    CommandRow,
    LibraryRow,
    ObjectRow,
    PoseRow,
    RunRecord,
    TruthRow,
)

SNAPSHOT_EVERY = 1.0  # s of simulation time between kept CBF grids
GRID_TAIL = 16
"""newest grids held back, so that the end of a run can keep the grid of its last frame"""


R = TypeVar("R", TruthRow, CommandRow, PoseRow, LibraryRow)


def _cut_tail(rows: list[R], last: int) -> list[R]:
    """``rows`` without the trailing rows of frames after ``last``.

    ``rows`` without the trailing ones of frames after ``last`` (only the tail: after
    a restarted simulator, earlier rows may carry larger frame numbers).
    """
    i = len(rows)
    while i > 0 and rows[i - 1].frame_seq > last:
        i -= 1
    return rows[:i]


Row = TypeVar("Row", TruthRow, CommandRow, PoseRow, LibraryRow, ObjectRow)


def _row(cls: type[Row], msg: BaseModel, **given: Any) -> Row:
    """The record row ``cls`` of ``msg`` (a wire message, or one object of a library).

    Each field is the one ``given``, else the message's field of the same name (``t``:
    its ``stamp``, simulation time s); the values are the message's own, not copies.
    """
    rest = [f.name for f in fields(cls) if f.name not in given]
    return cls(**given, **{n: getattr(msg, "stamp" if n == "t" else n) for n in rest})


def _changed(before: dict[int, float] | None, after: dict[int, float] | None) -> bool:
    """Did an object appear, vanish or change its E[v] by more than 0.03?"""
    if before is None or after is None:
        return before is not after
    if before.keys() != after.keys():
        return True
    return any(abs(after[i] - before[i]) > 0.03 for i in after)


class RunCapture:
    """Subscribes to what a run needs and turns messages into record rows."""

    def __init__(self, bus: Bus, rec: RunRecord, judge: RunJudge | None = None) -> None:
        self.bus = bus
        self.rec = rec
        self.judge = judge
        self._status_of: dict[int, str] = {}  # frame_seq -> status of the command answering it
        self._cmd_frame = -1  # newest frame_seq answered by a command
        self.truth = bus.queue(SIM_TRUTH, maxlen=100_000)
        self.cmds = bus.queue(CMD_VEL, maxlen=100_000)
        self.poses = bus.queue(POSE, maxlen=100_000)
        self.events = bus.queue(SIM_EVENTS, maxlen=10_000)
        self.libraries: Queue[ObjectLibrary] = Queue(10_000, bus.wakeup)
        self._library_inbox = subscribe_library(bus, self.libraries)
        self.library: ObjectLibrary | None = None
        self.grid = bus.queue(CBF_GRID, maxlen=10_000)
        self.path = bus.queue(PATH, maxlen=100_000)
        self._planned: tuple[float, str, str] | None = None
        self._consistency: dict[int, dict[int, float]] = {}  # frame_seq -> {id: E[v]}
        self._library_frame = -1  # newest frame_seq of a library recorded
        self._grid_backlog: list[CbfGrid] = []  # grids waiting for their frame's library
        self._grid_tail: list[GridSnapshot] = []  # the newest GRID_TAIL grids
        self.grids: list[GridSnapshot] = []
        self.last_status = "-"
        self.end_frame: int | None = None
        self.restarted: str | None = None
        """Why the simulator is known to have restarted (its frames started again)."""

    @property
    def last_grid(self) -> GridSnapshot | None:
        """The newest grid recorded (after :meth:`finish`: the grid of the run's last frame)."""
        return self._grid_tail[-1] if self._grid_tail else None

    def dropped(self) -> int:
        """Messages the recorder's queues dropped (a record that lost data: must be 0).

        A library that could not be rebuilt from the ObjectLibrary/2 stream counts too.
        """
        return self._library_inbox.unbuilt + sum(
            q.dropped
            for q in (
                self.truth,
                self.cmds,
                self.poses,
                self.events,
                self.libraries,
                self.grid,
                self.path,
            )
        )

    def poll(self) -> str | None:
        """Move new messages into the record; returns why the run ended, if it did."""
        rec = self.rec
        end: str | None = None
        for t in self.truth.drain():
            if self.restarted is not None:
                continue  # a restarted simulator's world is not this run's
            if rec.truth and t.frame_seq <= rec.truth[-1].frame_seq:
                self.restarted = (
                    f"the simulator's frames started again (frame {t.frame_seq} "
                    f"at t = {t.stamp:.1f} s after frame "
                    f"{rec.truth[-1].frame_seq} at t = {rec.truth[-1].t:.1f} s)"
                )
                continue
            rec.truth.append(
                _row(
                    TruthRow,
                    t,
                    x=t.robot.x,
                    y=t.robot.y,
                    theta=t.robot.theta,
                    boxes={
                        o.name: (o.position[0], o.position[1], o.heading, o.size[0], o.size[1])
                        for o in t.objects
                    },
                )
            )
        for c in self.cmds.drain():
            rec.commands.append(_row(CommandRow, c))
            self.last_status = c.status
            if c.frame_seq >= 0:
                self._status_of.setdefault(c.frame_seq, c.status)
                self._cmd_frame = max(self._cmd_frame, c.frame_seq)
        for p in self.poses.drain():
            rec.poses.append(_row(PoseRow, p))
        for lib in self.libraries.drain():  # every library: a restored one is followed fast
            rec.libraries.append(
                _row(
                    LibraryRow,
                    lib,
                    ids=tuple(o.id for o in lib.objects),
                    objects={o.id: (o.n_observations, o.consistency) for o in lib.objects},
                )
            )
            rec.objects += [
                _row(ObjectRow, o, t=lib.stamp, x=o.position[0], y=o.position[1])
                for o in lib.objects
            ]
            self.library = lib
            self._library_frame = max(self._library_frame, lib.frame_seq)
            self._consistency[lib.frame_seq] = {o.id: o.consistency for o in lib.objects}
        # every grid, each with the library of its own frame, so which grids are kept
        # depends only on the run, not on when this loop happened to poll: the library and
        # the grid of a frame come on separate subscriptions, so a grid whose library is
        # not in yet waits for it (unless a later frame's library is in: its own is lost)
        grids, self._grid_backlog = self._grid_backlog + self.grid.drain(), []
        for k, g in enumerate(grids):
            rec.grid_walls.setdefault(g.frame_seq, g.wall_time)
            if g.frame_seq not in self._consistency and self._library_frame < g.frame_seq:
                self._grid_backlog = grids[k:]
                break
            self._keep_grid(g)
        for seq in [
            k for k in self._consistency if k < (rec.truth[-1].frame_seq - 50 if rec.truth else 0)
        ]:
            del self._consistency[seq]
        for path in self.path.drain():
            rec.path_walls.setdefault(path.frame_seq, path.wall_time)
            rec.path_status[path.status] = rec.path_status.get(path.status, 0) + 1
            key = (path.planned_stamp, path.status, path.reason)
            if key != self._planned:  # a new plan (or a new answer without one)
                self._planned = key
                rec.paths.append(
                    {
                        "t": path.planned_stamp,
                        "status": path.status,
                        "reason": path.reason,
                        "length": path.length,
                        "cost": path.cost,
                        "library_seq": path.library_seq,
                        "waypoints": path.waypoints.tolist(),
                    }
                )
        for e in self.events.drain():
            rec.events.append(
                {"t": e.stamp, "kind": e.kind, "object": e.object_name, "reason": e.reason}
            )
            if e.kind == "scenario_end":
                end = e.reason or "ended"
                rec.end_time = e.stamp
                self.end_frame = e.frame_seq
        if end is None and self._judge_frames(final=False):
            assert self.judge is not None and self.judge.stuck_at is not None
            stuck_t, stuck_frame, _ = self.judge.stuck_at
            end, rec.end_time, self.end_frame = "stuck", stuck_t, stuck_frame - 1
        return end

    def _keep_grid(self, g: CbfGrid) -> None:
        """Record grid ``g`` as the newest; keep it for the figures if it is new enough.

        New enough: a second of simulation time after the last kept one, or the
        consistencies of its frame's library moved on.
        """
        cons = self._consistency.get(g.frame_seq)
        if cons is None:  # its frame's library never came: the newest before it stands in
            earlier = [k for k in self._consistency if k < g.frame_seq]
            if earlier:
                cons = self._consistency[max(earlier)]
            elif self.library is not None:
                cons = {o.id: o.consistency for o in self.library.objects}
        snap = GridSnapshot(
            t=g.stamp,
            origin=(g.origin[0], g.origin[1]),
            resolution=g.resolution,
            h=g.h.copy(),
            cutoff=g.params.cutoff,
            mode=g.mode,
            object_id=g.object_id.copy(),
            consistency=cons,
            frame_seq=g.frame_seq,
        )
        self._grid_tail = [*self._grid_tail[-(GRID_TAIL - 1) :], snap]
        if (
            not self.grids
            or snap.t >= self.grids[-1].t + SNAPSHOT_EVERY
            or _changed(self.grids[-1].consistency, snap.consistency)
        ):
            self.grids.append(snap)

    def _judge_frames(self, final: bool) -> bool:
        """Feed the judge the truth rows whose command has had time to arrive.

        Feed the judge every truth row whose preceding command has had time to arrive
        (a command answering its frame or a later one was recorded, or five more frames
        came); all of them when ``final``. True once the run is stuck.
        """
        judge, truth = self.judge, self.rec.truth
        if judge is None:
            return False
        stuck = judge.stuck_at is not None
        while judge.fed < len(truth) and not stuck:
            row = truth[judge.fed]
            if not (final or self._cmd_frame >= row.frame_seq or len(truth) > judge.fed + 5):
                break
            stuck = judge.feed(
                row.t,
                row.frame_seq,
                row.x,
                row.y,
                row.theta,
                self._status_of.get(row.frame_seq - 1),
            )
        return stuck

    def finish(self, timeout: float = 5.0) -> None:
        """Cut every stream at the truth of the step that ended the scenario.

        After a scenario end: wait for the truth of the step that ended it (frame
        ``end_frame + 1``; the simulator steps on after the end) and cut every stream
        there, so that the record of a run does not depend on when polling stopped.
        """
        if self.end_frame is None:
            return
        last = self.end_frame + 1
        deadline = time.monotonic() + timeout

        def have(rows: list[TruthRow] | list[CommandRow] | list[LibraryRow]) -> bool:
            return any(r.frame_seq >= last for r in rows[-3:])

        # the truth of that frame, and (if the controller is up) the command answering it;
        # with a mapper, its library too (a command can overtake the library it derives from)
        mapped = bool(self.rec.libraries)
        gridded = bool(self._grid_tail or self._grid_backlog)

        def have_grid() -> bool:
            return any(g.frame_seq >= last for g in self._grid_tail) or any(
                g.frame_seq >= last for g in self._grid_backlog
            )

        while not (
            have(self.rec.truth)
            and have(self.rec.commands)
            and (not mapped or have(self.rec.libraries))
            and (not gridded or have_grid())
        ):
            if time.monotonic() > deadline:
                if not have(self.rec.truth):
                    return
                break
            self.bus.wait(0.05)
            self.poll()
        for g in self._grid_backlog:  # their libraries will not come now
            if g.frame_seq <= last:
                self._keep_grid(g)
        self._grid_backlog = []
        # the grids, too, end at that frame: the last one is the grid of the last frame
        self.grids = [g for g in self.grids if g.frame_seq <= last]
        self._grid_tail = [g for g in self._grid_tail if g.frame_seq <= last]
        rec = self.rec
        rec.truth = _cut_tail(rec.truth, last)
        rec.commands = _cut_tail(rec.commands, last)
        rec.poses = _cut_tail(rec.poses, last)
        # the libraries (and their objects) too: the mapper answers frames after the end
        # for as long as polling goes on, which depends on the machine's load
        rec.libraries = _cut_tail(rec.libraries, last)
        if rec.truth:
            end = rec.truth[-1].t
            i = len(rec.objects)
            while i > 0 and rec.objects[i - 1].t > end:
                i -= 1
            rec.objects = rec.objects[:i]

    def judge_rest(self) -> None:
        """After the end: the judge sees every kept truth row (for the final verdict)."""
        if self.judge is not None and self.judge.stuck_at is None:
            self.judge.fed = min(self.judge.fed, len(self.rec.truth))
            self._judge_frames(final=True)
