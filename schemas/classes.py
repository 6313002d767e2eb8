"""The class table: every object class of the scenes, its stationarity and default colour.

Stationarity follows MATH.md section 1: ``1`` = likely-static (the class rarely moves,
e.g. walls and flat-base drawers), ``0`` = likely-dynamic (it is built to move, e.g.
wheeled drawers, chairs, carts). Perception attaches it to every segment; the mapper's
consistency filter and the object-aware CBF consume it.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal

Stationarity = Literal[0, 1]
"""1 = likely-static, 0 = likely-dynamic."""

RGB = tuple[float, float, float]
"""A colour, each channel in [0, 1]."""


@dataclass(frozen=True)
class ClassInfo:
    """One row of the class table."""

    stationarity: Stationarity
    """1 likely-static, 0 likely-dynamic."""
    default_color: RGB
    """Colour (r, g, b in [0, 1]) of an object of this class whose scenario gives none."""


class UnknownClassError(KeyError):
    """A class name that the class table does not list."""

    def __init__(self, class_name: str) -> None:
        super().__init__(class_name)
        self.class_name = class_name

    def __str__(self) -> str:
        known = ", ".join(sorted(CLASS_TABLE))
        return f"unknown object class {self.class_name!r} (known classes: {known})"


CLASS_TABLE: MappingProxyType[str, ClassInfo] = MappingProxyType(
    {
        "wall": ClassInfo(stationarity=1, default_color=(0.80, 0.80, 0.78)),
        "drawer_static": ClassInfo(stationarity=1, default_color=(0.20, 0.40, 0.85)),
        "drawer_wheeled": ClassInfo(stationarity=0, default_color=(0.85, 0.25, 0.15)),
        "chair": ClassInfo(stationarity=0, default_color=(0.30, 0.65, 0.30)),
        "cart": ClassInfo(stationarity=0, default_color=(0.90, 0.70, 0.15)),
    }
)
"""Class name -> :class:`ClassInfo`; read-only."""


def class_info(class_name: str) -> ClassInfo:
    """The table row of ``class_name``; raises :class:`UnknownClassError` if it has none."""
    try:
        return CLASS_TABLE[class_name]
    except KeyError:
        raise UnknownClassError(class_name) from None


def stationarity(class_name: str) -> Stationarity:
    """Stationarity of ``class_name``: 1 likely-static, 0 likely-dynamic.

    Raises:
        UnknownClassError: (a ``KeyError``) when the class is not in :data:`CLASS_TABLE`.
    """
    return class_info(class_name).stationarity


def default_color(class_name: str) -> RGB:
    """Default colour (r, g, b in [0, 1]) of ``class_name``; raises :class:`UnknownClassError`."""
    return class_info(class_name).default_color
