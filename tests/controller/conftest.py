"""Analytic barriers shared by the controller tests."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest


@dataclass(frozen=True)
class LinearBarrier:
    """h(p) = a . p + c: a half-plane barrier with the constant gradient a."""

    a: tuple[float, float]
    c: float

    def value_and_gradient(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = np.asarray(self.a, dtype=np.float64)
        return xy @ a + self.c, np.tile(a, (xy.shape[0], 1))


@pytest.fixture
def linear_barrier() -> Callable[[tuple[float, float], float], LinearBarrier]:
    """Factory of half-plane barriers h(p) = a . p + c."""
    return LinearBarrier
