"""Exact disk-to-oriented-box clearance."""

import math

import numpy as np
import pytest

from services.foundation.boxes import box_signed_distance, disk_clearance
from services.foundation.se2 import wrap_angle


def _rot(heading: float, x: float, y: float) -> tuple[float, float]:
    c, s = math.cos(heading), math.sin(heading)
    return c * x - s * y, s * x + c * y


def test_signed_distance_outside_corner_of_a_rotated_box() -> None:
    heading = math.radians(30.0)
    box = np.array([[2.0, -1.0, heading, 1.0, 0.6]])
    # box-local point beyond the (+x, +y) corner by (0.3, 0.4): distance 0.5
    dx, dy = _rot(heading, 0.5 + 0.3, 0.3 + 0.4)
    assert box_signed_distance(2.0 + dx, -1.0 + dy, box)[0] == pytest.approx(0.5, abs=1e-12)


def test_signed_distance_beside_a_face_and_inside() -> None:
    heading = -1.1
    box = np.array([[0.5, 0.5, heading, 2.0, 1.0]])
    dx, dy = _rot(heading, 0.2, 0.5 + 0.7)  # 0.7 beyond the +y face
    assert box_signed_distance(0.5 + dx, 0.5 + dy, box)[0] == pytest.approx(0.7, abs=1e-12)
    dx, dy = _rot(heading, 0.3, 0.1)  # inside: 0.7 to the x faces, 0.4 to the y faces
    assert box_signed_distance(0.5 + dx, 0.5 + dy, box)[0] == pytest.approx(-0.4, abs=1e-12)


def test_disk_clearance_picks_the_nearest_box() -> None:
    boxes = np.array([[3.0, 0.0, 0.0, 0.2, 4.0], [0.0, 2.0, math.pi / 4, 1.0, 1.0]])
    clearance, index = disk_clearance(0.0, 0.0, 0.25, boxes)
    # box 1 is a diamond whose lowest corner is at y = 2 - sqrt(0.5)
    assert index == 1
    assert clearance == pytest.approx(2.0 - math.sqrt(0.5) - 0.25, abs=1e-12)
    assert disk_clearance(2.75, 0.0, 0.25, boxes) == pytest.approx((-0.1, 0), abs=1e-12)
    assert disk_clearance(0.0, 0.0, 0.25, np.zeros((0, 5))) == (math.inf, -1)


def test_wrap_angle() -> None:
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-math.pi) == pytest.approx(-math.pi)
    assert wrap_angle(0.25) == 0.25
