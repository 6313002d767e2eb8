"""Seeded scene generation (a foundation: pure functions, no bus, no service imports).

``generate_scene(family, seed, index)`` draws one scenario of a family, checks it solvable
on a grid and redraws it deterministically when it is not; ``write_scenes`` writes the
TOML files ``semnav scenes`` produces. See :mod:`services.scenes.families`.

The names below are the package's public API (what the runner's evaluation uses). They
are loaded on first use, so that importing :mod:`services.scenes.commands` (``semnav
--help``) does not load numpy and scipy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from services.scenes.core import SceneGenerationError, generate_scene, write_scenes
    from services.scenes.families import FAMILIES
    from services.scenes.model import Box, Event, Scene, scene_toml
    from services.scenes.solvability import shortest_path_length

_EXPORTS = {
    "FAMILIES": "families",
    "Box": "model",
    "Event": "model",
    "Scene": "model",
    "SceneGenerationError": "core",
    "generate_scene": "core",
    "scene_toml": "model",
    "shortest_path_length": "solvability",
    "write_scenes": "core",
}

__all__ = [
    "FAMILIES",
    "Box",
    "Event",
    "Scene",
    "SceneGenerationError",
    "generate_scene",
    "scene_toml",
    "shortest_path_length",
    "write_scenes",
]


def __getattr__(name: str) -> Any:
    """The public name ``name``, imported from its module on first use."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{module}"), name)
