"""Dead-end scenes, generated: a U of shelving opening toward the robot, the goal straight
behind it, and a side passage between each arm of the U and a long wall.

All of it is likely-static shelving (class ``drawer_static``) and walls. The robot starts
on the U's axis, facing into it; a local controller pulled straight at the goal drives into
the U and stays there; only a global path around an arm reaches the goal.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from services.scenes import Box, Scene, scene_toml

BROWN, TAN, DARK = (0.55, 0.40, 0.25), (0.50, 0.45, 0.30), (0.45, 0.35, 0.20)
"""The shelves' colours (RGB, 0..1)."""


@dataclass(frozen=True)
class DeadEnd:
    """Parameters of one U scene (metres)."""

    name: str
    inner_width: float = 3.0
    """Between the arms' inner faces."""
    depth: float = 2.0
    """Length of the arms, from the U's mouth to the back shelf's inner face."""
    thickness: float = 0.4
    """Of every shelf."""
    passage: float = 1.9
    """Between an arm's outer face and the side wall."""
    mouth: float = 3.0
    """From the robot's start to the U's mouth."""
    behind: float = 2.5
    """From the back shelf's outer face to the goal."""
    height: float = 1.2

    def scene(self) -> Scene:
        """The U, its side passages and the room's four walls, robot at the origin."""
        t, w = self.thickness, self.inner_width
        x_mouth = self.mouth
        x_back = x_mouth + self.depth  # inner face of the back shelf
        x_arm = x_mouth + self.depth / 2
        arm_y = w / 2 + t / 2
        wall_y = w / 2 + t + self.passage + 0.05  # walls 0.1 thick
        x_goal = x_back + t + self.behind
        x0, x1 = -1.5, x_goal + 1.5
        shelf, arm = (t, w + 2 * t, self.height), (self.depth, t, self.height)
        long_wall, end_wall = (x1 - x0, 0.1, 1.0), (0.1, 2 * wall_y, 1.0)
        objects = [
            Box("shelf_back", "drawer_static", shelf, (x_back + t / 2, 0.0), color=BROWN),
            Box("shelf_left", "drawer_static", arm, (x_arm, arm_y), color=TAN),
            Box("shelf_right", "drawer_static", arm, (x_arm, -arm_y), color=DARK),
            Box("wall_left", "wall", long_wall, ((x0 + x1) / 2, wall_y)),
            Box("wall_right", "wall", long_wall, ((x0 + x1) / 2, -wall_y)),
            Box("wall_back", "wall", end_wall, (x0, 0.0)),
            Box("wall_front", "wall", end_wall, (x1, 0.0)),
        ]
        return Scene(self.name, (0.0, 0.0, 0.0), (x_goal, 0.0), objects)

    def toml(self) -> str:
        """The scenario file of :meth:`scene`."""
        return scene_toml(self.scene())

    def write(self, directory: Path) -> Path:
        path = directory / f"{self.name}.toml"
        path.write_text(self.toml())
        return path


VARIANTS = (
    DeadEnd("dead_end_a"),
    DeadEnd("dead_end_b", inner_width=2.6, depth=2.4, mouth=2.5, behind=2.0),
    DeadEnd("dead_end_c", inner_width=3.4, depth=1.6, thickness=0.5, passage=2.0, mouth=3.5),
)
"""Three U scenes: the default, a narrower deeper one closer to the robot, a wide shallow
one with thicker shelves."""
