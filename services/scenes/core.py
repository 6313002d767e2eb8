"""Seeded generation with the solvability check, and the files of ``semnav scenes``.

A scene is a pure function of (family, seed, index): attempt a = 0, 1, ... draws from
``numpy.random.default_rng([seed, family number, index, a])`` until a draw passes
:func:`services.scenes.solvability.check_scene`; the file records the attempt and why the
earlier ones failed.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from services.scenes.families import FAMILIES, GENERATORS, furniture_classes
from services.scenes.model import Scene, round_scene, scene_toml
from services.scenes.solvability import MARGIN, RESOLUTION, START_GOAL_CLEARANCE, check_scene

MAX_ATTEMPTS = 200


class SceneGenerationError(ValueError):
    """Unknown family, bad count or seed, or no solvable draw within MAX_ATTEMPTS."""


def scene_name(family: str, seed: int, index: int) -> str:
    """``<family>-<seed>-<index>``: the scenario's name and file stem."""
    return f"{family}-{seed}-{index}"


def check_family(family: str) -> str:
    """``family`` if it is one of the generator families, else SceneGenerationError."""
    if family not in GENERATORS:
        raise SceneGenerationError(
            f"unknown scene family {family!r} (families: {', '.join(FAMILIES)})"
        )
    return family


def generate_scene(family: str, seed: int, index: int) -> Scene:
    """The ``index``-th scene of ``family`` for ``seed``: the first solvable draw.

    Raises:
        SceneGenerationError: unknown family, negative seed or index, or no solvable
            draw in MAX_ATTEMPTS attempts.
    """
    check_family(family)
    if seed < 0 or index < 0:
        raise SceneGenerationError(f"seed and index must be >= 0, got {seed} and {index}")
    rejected: list[str] = []
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([seed, FAMILIES.index(family), index, attempt])
        drawn, params = GENERATORS[family](rng)
        name = scene_name(family, seed, index)
        scene = round_scene(replace(drawn, name=name))
        result = check_scene(scene)
        if not result.ok:
            rejected.append(result.reason)
            continue
        assert result.shortest_path is not None
        scene.generator = {
            "family": family,
            "seed": seed,
            "index": index,
            "attempt": attempt,
            "rejected_attempts": len(rejected),
            **({"first_rejection": rejected[0]} if rejected else {}),
            "classes": furniture_classes(),
            "check_margin": MARGIN,
            "check_start_goal_clearance": START_GOAL_CLEARANCE,
            "check_resolution": RESOLUTION,
            "shortest_path": result.shortest_path,
            **params,
        }
        return scene
    raise SceneGenerationError(
        f"{family} seed {seed} index {index}: no solvable scene in {MAX_ATTEMPTS} attempts "
        f"(first rejection: {rejected[0]})"
    )


def write_scenes(family: str, count: int, seed: int, out: Path) -> list[Path]:
    """Write ``count`` scenes of ``family`` as ``out/<family>-<seed>-<k>.toml``."""
    check_family(family)
    if count < 1:
        raise SceneGenerationError(f"count must be >= 1, got {count}")
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(count):
        scene = generate_scene(family, seed, k)
        path = out / f"{scene.name}.toml"
        tmp = path.with_suffix(".toml.tmp")
        tmp.write_text(scene_toml(scene), encoding="utf-8")
        tmp.replace(path)
        paths.append(path)
    return paths
