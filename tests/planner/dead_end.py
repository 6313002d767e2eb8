"""Dead-end scenes, generated: a U of shelving opening toward the robot, the goal straight
behind it, and a side passage between each arm of the U and a long wall.

All of it is likely-static shelving (class ``drawer_static``) and walls. The robot starts
on the U's axis, facing into it; a local controller pulled straight at the goal drives into
the U and stays there; only a global path around an arm reaches the goal.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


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

    def toml(self) -> str:
        t, w = self.thickness, self.inner_width
        x_mouth = self.mouth
        x_back = x_mouth + self.depth  # inner face of the back shelf
        arm_y = w / 2 + t / 2
        wall_y = w / 2 + t + self.passage + 0.05  # walls 0.1 thick
        x_goal = x_back + t + self.behind
        x0, x1 = -1.5, x_goal + 1.5
        objects = [
            (
                "shelf_back",
                "drawer_static",
                [t, w + 2 * t, self.height],
                [x_back + t / 2, 0.0],
                [0.55, 0.40, 0.25],
            ),
            (
                "shelf_left",
                "drawer_static",
                [self.depth, t, self.height],
                [x_mouth + self.depth / 2, arm_y],
                [0.50, 0.45, 0.30],
            ),
            (
                "shelf_right",
                "drawer_static",
                [self.depth, t, self.height],
                [x_mouth + self.depth / 2, -arm_y],
                [0.45, 0.35, 0.20],
            ),
            ("wall_left", "wall", [x1 - x0, 0.1, 1.0], [(x0 + x1) / 2, wall_y], None),
            ("wall_right", "wall", [x1 - x0, 0.1, 1.0], [(x0 + x1) / 2, -wall_y], None),
            ("wall_back", "wall", [0.1, 2 * wall_y, 1.0], [x0, 0.0], None),
            ("wall_front", "wall", [0.1, 2 * wall_y, 1.0], [x1, 0.0], None),
        ]
        lines = [
            f'name = "{self.name}"',
            "",
            "[robot]",
            "start = [0.0, 0.0, 0.0]",
            "radius = 0.25",
            "",
            "[goal]",
            f"position = [{x_goal:.3f}, 0.0]",
            "tolerance = 0.2",
        ]
        for name, cls, size, pos, color in objects:
            lines += [
                "",
                "[[objects]]",
                f'name = "{name}"',
                f'class = "{cls}"',
                f"size = [{size[0]:.3f}, {size[1]:.3f}, {size[2]:.3f}]",
                f"position = [{pos[0]:.3f}, {pos[1]:.3f}]",
            ]
            if color is not None:
                lines.append(f"color = [{color[0]}, {color[1]}, {color[2]}]")
        return "\n".join(lines) + "\n"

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
