"""The scene families: each draws one scene from a numpy Generator (pure).

Every family puts the robot at its start facing +x and the goal ahead, inside a room of
walls (class ``wall``: likely-static structure to localise on). Furniture classes are
every non-wall class of the class table at call time, so a class a user adds can appear;
likely-static and likely-dynamic ones are told apart by the table's stationarity.

- ``aisle``: a corridor 3.0-4.5 m wide, 8-12 m long, 2-4 pieces of furniture along each
  wall;
- ``gap``: a likely-static and a likely-dynamic object 1.6-3.0 m apart (the static one
  on either side), mostly (70 %) with partitions from them to the walls so that the gap
  is the only way through;
- ``push``: 1-3 objects beside the path, each pushed once toward (ending 0.6 m from the
  centre line to 0.3 m beyond it) or away from it, shoved (0.2 s) or slowly (2-5 s), at a
  time when the robot (at most 0.6 m/s) is still at least 2 m short of it;
- ``clutter``: a room 6-9 m x 5-8 m with 5-15 objects anywhere at any heading, start
  and goal in opposite corners, 1.0-1.6 m from both walls there;
- ``dead_end``: concave furniture (``U``, ``L`` or ``closed_aisle``) across the straight
  line from start to goal, its opening toward the robot, the goal behind it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from schemas.classes import CLASS_TABLE
from services.scenes.model import Box, Event, Scene
from services.scenes.solvability import START_GOAL_CLEARANCE

FAMILIES = ("aisle", "gap", "push", "clutter", "dead_end")
"""Family names, in the order of their seed offsets.

Every family keeps start and goal at least ``START_GOAL_CLEARANCE`` from every object;
:func:`services.scenes.solvability.check_scene` rejects a draw that does not."""

WALL_THICKNESS = 0.1
WALL_HEIGHT = 1.0
ROBOT_SPEED = 0.6
"""An upper bound of the robot's speed along its path (limits 0.5 m/s per axis), m/s."""

Params = dict[str, Any]
Rng = np.random.Generator


def furniture_classes(stationarity: int | None = None) -> list[str]:
    """Non-wall classes of the class table (sorted), optionally of one stationarity."""
    return sorted(
        n
        for n, info in CLASS_TABLE.items()
        if n != "wall" and (stationarity is None or info.stationarity == stationarity)
    )


def _pick(rng: Rng, options: list[str], what: str) -> str:
    if not options:
        raise ValueError(f"the class table has no {what} class to draw from")
    return options[int(rng.integers(len(options)))]


def _color(rng: Rng) -> tuple[float, float, float]:
    c = rng.uniform(0.1, 0.95, 3)
    return (float(c[0]), float(c[1]), float(c[2]))


def _u(rng: Rng, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


class _Builder:
    """Collects boxes with unique names."""

    def __init__(self) -> None:
        self.objects: list[Box] = []
        self._count: dict[str, int] = {}

    def add(
        self,
        class_name: str,
        size: tuple[float, float, float],
        position: tuple[float, float],
        heading: float = 0.0,
        color: tuple[float, float, float] | None = None,
        name: str | None = None,
    ) -> str:
        if name is None:
            k = self._count.get(class_name, 0)
            self._count[class_name] = k + 1
            name = f"{class_name}_{k}"
        self.objects.append(Box(name, class_name, size, position, heading, color))
        return name

    def room(self, x0: float, x1: float, y0: float, y1: float) -> None:
        """Four walls whose inner faces are at x0, x1, y0, y1."""
        t = WALL_THICKNESS
        w, h = x1 - x0 + 2 * t, y1 - y0 + 2 * t
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        self.add("wall", (w, t, WALL_HEIGHT), (cx, y1 + t / 2), name="wall_left")
        self.add("wall", (w, t, WALL_HEIGHT), (cx, y0 - t / 2), name="wall_right")
        self.add("wall", (t, h, WALL_HEIGHT), (x0 - t / 2, cy), name="wall_back")
        self.add("wall", (t, h, WALL_HEIGHT), (x1 + t / 2, cy), name="wall_front")


def _furniture_size(rng: Rng) -> tuple[float, float, float]:
    return (_u(rng, 0.4, 1.2), _u(rng, 0.4, 0.8), _u(rng, 0.5, 1.1))


def aisle(rng: Rng) -> tuple[Scene, Params]:
    """An ``aisle`` scene: a corridor with furniture on both sides."""
    length, width = _u(rng, 8.0, 12.0), _u(rng, 3.0, 4.5)
    goal_y = _u(rng, -0.5, 0.5)
    b = _Builder()
    b.room(-1.5, length + 1.5, -width / 2, width / 2)
    per_side: list[int] = []
    for side in (1.0, -1.0):
        n = int(rng.integers(2, 5))
        per_side.append(n)
        slots = np.sort(rng.choice(np.arange(int((length - 1.0) / 1.4)), size=n, replace=False))
        for slot in slots:
            sx, sy, sz = _furniture_size(rng)
            x = 1.0 + 1.4 * float(slot) + 0.7 + _u(rng, -0.1, 0.1)
            y = side * (width / 2 - _u(rng, 0.0, 0.2) - sy / 2)
            b.add(
                _pick(rng, furniture_classes(), "furniture"),
                (sx, sy, sz),
                (x, y),
                _u(rng, -0.15, 0.15),
                _color(rng),
            )
    scene = Scene("", (0.0, 0.0, 0.0), (length, goal_y), b.objects)
    return scene, {"length": length, "width": width, "furniture_per_side": per_side}


def gap(rng: Rng) -> tuple[Scene, Params]:
    """A ``gap`` scene: a passage between a likely-static and a likely-dynamic object."""
    length, half = _u(rng, 6.0, 8.0), _u(rng, 2.5, 3.5)
    width, centre = _u(rng, 1.6, 3.0), _u(rng, -0.4, 0.4)
    x_gap = _u(rng, 2.5, length - 2.5)
    static_side = "left" if rng.random() < 0.5 else "right"
    partition = bool(rng.random() < 0.7)
    b = _Builder()
    b.room(-1.5, length + 1.5, -half, half)
    sides = {"left": 1.0, "right": -1.0}
    for role, side in (
        ("static", static_side),
        ("dynamic", "right" if static_side == "left" else "left"),
    ):
        sx, sy, sz = _u(rng, 0.4, 0.9), _u(rng, 0.4, 0.9), _u(rng, 0.6, 1.1)
        s = sides[side]
        inner = centre + s * width / 2
        y = inner + s * sy / 2
        cls = _pick(rng, furniture_classes(1 if role == "static" else 0), f"likely-{role}")
        b.add(cls, (sx, sy, sz), (x_gap, y), 0.0, _color(rng), name=f"{role}_{cls}")
        if partition:
            outer = inner + s * sy
            span = half - abs(outer) + 0.02
            if span > 0.05:
                b.add(
                    "wall",
                    (WALL_THICKNESS, span, WALL_HEIGHT),
                    (x_gap, outer + s * span / 2 - s * 0.01),
                    name=f"partition_{side}",
                )
    start = (0.0, _u(rng, -0.5, 0.5), 0.0)
    scene = Scene("", start, (length, _u(rng, -0.5, 0.5)), b.objects)
    return scene, {
        "length": length,
        "half_width": half,
        "gap_width": width,
        "gap_centre": centre,
        "gap_x": x_gap,
        "static_side": static_side,
        "partition": partition,
    }


def push(rng: Rng) -> tuple[Scene, Params]:
    """A ``push`` scene: objects pushed toward or away from the path during the run."""
    length, half = _u(rng, 8.0, 11.0), _u(rng, 2.2, 3.0)
    b = _Builder()
    b.room(-1.5, length + 1.5, -half, half)
    n = int(rng.integers(1, 4))
    xs = (
        np.sort(
            rng.choice(
                np.arange(int((length - 4.5) / 1.5) + 1),
                size=min(n, int((length - 4.5) / 1.5) + 1),
                replace=False,
            )
        )
        * 1.5
        + 3.5
    )
    events: list[Event] = []
    pushes: list[str] = []
    for x in xs.tolist():
        side = 1.0 if rng.random() < 0.5 else -1.0
        toward = bool(rng.random() < 0.6)
        if toward:
            d0, d1 = _u(rng, 0.9, 1.5), _u(rng, -0.3, 0.6)
        else:
            d0 = _u(rng, 0.3, 0.7)
            d1 = d0 + _u(rng, 0.4, 0.9)
        sx, sy, sz = _u(rng, 0.4, 0.8), _u(rng, 0.4, 0.7), _u(rng, 0.6, 1.0)
        d0 = min(d0, half - sy - 0.05)
        d1 = min(d1, half - sy - 0.05)
        dynamic = bool(rng.random() < 0.75)
        cls = _pick(rng, furniture_classes(0 if dynamic else 1), "pushable")
        name = b.add(cls, (sx, sy, sz), (x, side * (d0 + sy / 2)), 0.0, _color(rng))
        shove = bool(rng.random() < 0.5)
        duration = 0.2 if shove else _u(rng, 2.0, 5.0)
        latest = max(0.5, (x - sx / 2 - 2.0) / ROBOT_SPEED)
        t = _u(rng, 0.5, latest)
        events.append(Event(t, name, (x + _u(rng, -0.2, 0.2), side * (d1 + sy / 2)), duration))
        pushes.append(f"{name}:{'toward' if toward else 'away'}:{'shove' if shove else 'slow'}")
    for _ in range(int(rng.integers(0, 3))):  # bystanders along the walls
        sx, sy, sz = _furniture_size(rng)
        side = 1.0 if rng.random() < 0.5 else -1.0
        b.add(
            _pick(rng, furniture_classes(), "furniture"),
            (sx, sy, sz),
            (_u(rng, 1.0, length - 1.0), side * (half - sy / 2 - 0.05)),
            0.0,
            _color(rng),
        )
    scene = Scene("", (0.0, 0.0, 0.0), (length, _u(rng, -0.3, 0.3)), b.objects, events)
    return scene, {"length": length, "half_width": half, "pushes": pushes}


def clutter(rng: Rng) -> tuple[Scene, Params]:
    """A ``clutter`` scene: a room with 5-15 objects."""
    w, h = _u(rng, 6.0, 9.0), _u(rng, 5.0, 8.0)
    n = int(rng.integers(5, 16))
    b = _Builder()
    b.room(0.0, w, 0.0, h)
    c0 = START_GOAL_CLEARANCE  # from the walls too: the camera has not seen those behind
    start = (_u(rng, c0, c0 + 0.6), _u(rng, c0, c0 + 0.6), 0.0)
    goal = (w - _u(rng, c0, c0 + 0.6), h - _u(rng, c0, c0 + 0.6))
    heading = math.atan2(goal[1] - start[1], goal[0] - start[0])
    placed = 0
    for _ in range(200):
        if placed == n:
            break
        sx, sy, sz = _furniture_size(rng)
        x, y = _u(rng, 0.3, w - 0.3), _u(rng, 0.3, h - 0.3)
        r = math.hypot(sx, sy) / 2
        if (
            min(math.hypot(x - start[0], y - start[1]), math.hypot(x - goal[0], y - goal[1]))
            < r + c0
        ):
            continue
        b.add(
            _pick(rng, furniture_classes(), "furniture"),
            (sx, sy, sz),
            (x, y),
            _u(rng, 0.0, math.pi),
            _color(rng),
        )
        placed += 1
    scene = Scene("", (start[0], start[1], heading), goal, b.objects)
    return scene, {"room": [w, h], "objects": placed}


def dead_end(rng: Rng) -> tuple[Scene, Params]:
    """A ``dead_end`` scene: concave furniture between start and goal."""
    shape = ("U", "L", "closed_aisle")[int(rng.integers(3))]
    half = _u(rng, 3.0, 4.0)
    inner = _u(rng, 1.0, 1.8)  # opening, along y
    depth = _u(rng, 2.5, 4.0) if shape == "closed_aisle" else _u(rng, 1.2, 2.0)
    t = _u(rng, 0.3, 0.5)  # thickness of the pieces
    x0 = _u(rng, 2.5, 3.5)  # mouth of the trap
    y0 = _u(rng, -0.3, 0.3)
    goal_x = x0 + depth + t + _u(rng, 1.5, 2.5)
    length = goal_x + 1.0
    b = _Builder()
    b.room(-1.5, length + 1.5, -half, half)
    classes = furniture_classes()

    def piece(size_x: float, size_y: float, cx: float, cy: float) -> None:
        b.add(
            _pick(rng, classes, "furniture"),
            (size_x, size_y, _u(rng, 0.6, 1.1)),
            (cx, cy),
            0.0,
            _color(rng),
        )

    piece(t, inner + 2 * t, x0 + depth + t / 2, y0)  # the closed end, across the line
    arm_sides = [1.0, -1.0] if shape != "L" else [1.0 if rng.random() < 0.5 else -1.0]
    for s in arm_sides:
        y = y0 + s * (inner / 2 + t / 2)
        n = 1 if shape != "closed_aisle" else int(rng.integers(2, 4))
        seg = depth / n
        for k in range(n):  # an aisle of several pieces, touching end to end
            piece(seg, t, x0 + seg * (k + 0.5), y)
    scene = Scene("", (0.0, 0.0, 0.0), (goal_x, y0 + _u(rng, -0.2, 0.2)), b.objects)
    return scene, {
        "shape": shape,
        "length": length,
        "half_width": half,
        "opening": inner,
        "depth": depth,
        "thickness": t,
        "mouth_x": x0,
        "offset_y": y0,
    }


GENERATORS: dict[str, Callable[[Rng], tuple[Scene, Params]]] = {
    "aisle": aisle,
    "gap": gap,
    "push": push,
    "clutter": clutter,
    "dead_end": dead_end,
}
