"""The scene's bodies in PyBullet: the floor and one box per object, with their footprints.

World frame x, y on the floor, z up (m); headings in rad counter-clockwise from +x. Every
object is an oriented box standing on the floor; the robot has no body (the camera never
sees it), collisions are computed in 2D against :attr:`Scene.boxes`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from services.foundation.arrays import FloatArray
from services.foundation.scenario import Scenario

FLOOR_HALF = 50.0
"""Half side of the floor slab, m."""
FLOOR_COLOR = (0.45, 0.45, 0.47)


@dataclass(frozen=True)
class Body:
    """One object's PyBullet body and box size [sx, sy, sz] (m, in the box's frame)."""

    uid: int
    size: tuple[float, float, float]


def yaw_quaternion(heading: float) -> tuple[float, float, float, float]:
    """PyBullet quaternion (x, y, z, w) of a rotation by ``heading`` (rad) about z."""
    return (0.0, 0.0, math.sin(heading / 2.0), math.cos(heading / 2.0))


class Scene:
    """The floor and the scenario's objects as static visual bodies in one client.

    Args:
        client: the PyBullet client id.
        scenario: the validated scene; object i is instance id i.
    """

    def __init__(self, client: int, scenario: Scenario) -> None:
        self._client = client
        self.boxes: FloatArray = np.zeros((len(scenario.objects), 5))
        """float64 (N,5): each object's footprint [cx, cy, heading, sx, sy] (m, rad)."""
        self.bodies: list[Body] = []
        half = (FLOOR_HALF, FLOOR_HALF, 0.01)
        floor_vis = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=half, rgbaColor=[*FLOOR_COLOR, 1.0], physicsClientId=client
        )
        floor_uid = pb.createMultiBody(
            baseMass=0.0,
            baseVisualShapeIndex=floor_vis,
            basePosition=[0.0, 0.0, -0.01],
            physicsClientId=client,
        )
        for i, obj in enumerate(scenario.objects):
            sx, sy, sz = obj.size
            vis = pb.createVisualShape(
                pb.GEOM_BOX,
                halfExtents=[sx / 2.0, sy / 2.0, sz / 2.0],
                rgbaColor=[*scenario.rgb(obj), 1.0],
                physicsClientId=client,
            )
            uid = pb.createMultiBody(
                baseMass=0.0,
                baseVisualShapeIndex=vis,
                basePosition=[obj.position[0], obj.position[1], sz / 2.0],
                baseOrientation=yaw_quaternion(obj.heading),
                physicsClientId=client,
            )
            self.boxes[i] = [obj.position[0], obj.position[1], obj.heading, sx, sy]
            self.bodies.append(Body(uid, obj.size))
        max_uid = max([floor_uid, *(b.uid for b in self.bodies)])
        # segmentation value -> instance id, offset by one so that -1 (nothing) is index 0
        self._seg_lut = np.full(max_uid + 2, -1, dtype=np.int32)
        for i, body in enumerate(self.bodies):
            self._seg_lut[body.uid + 1] = i

    def footprint(self, index: int) -> tuple[float, float, float]:
        """Object ``index``'s centre x, y (m) and heading (rad) now."""
        row = self.boxes[index]
        return (float(row[0]), float(row[1]), float(row[2]))

    def position(self, index: int) -> tuple[float, float, float]:
        """Object ``index``'s box centre [x, y, z] now, m (z = half its height)."""
        row = self.boxes[index]
        return (float(row[0]), float(row[1]), self.bodies[index].size[2] / 2.0)

    def place(self, index: int, x: float, y: float, heading: float) -> None:
        """Move object ``index`` to centre (x, y) (m) and ``heading`` (rad), kinematically."""
        row = self.boxes[index]
        row[0], row[1], row[2] = x, y, heading
        body = self.bodies[index]
        pb.resetBasePositionAndOrientation(
            body.uid,
            [float(row[0]), float(row[1]), body.size[2] / 2.0],
            yaw_quaternion(float(row[2])),
            physicsClientId=self._client,
        )

    def instances(self, seg: NDArray[np.int32]) -> NDArray[np.int32]:
        """The instance mask (object index, -1 = floor / nothing) of a segmentation image."""
        out: NDArray[np.int32] = self._seg_lut[seg + 1]
        return out
