"""Scene generation: determinism, names, loadability, solvability, rejection."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from schemas.classes import stationarity
from services.foundation.boxes import box_signed_distance
from services.foundation.scenario import load_scenario
from services.scenes.core import SceneGenerationError, generate_scene, write_scenes
from services.scenes.families import FAMILIES
from services.scenes.model import Box, Event, Scene, scene_toml
from services.scenes.solvability import (
    START_GOAL_CLEARANCE,
    UNSAFE_REACH,
    check_scene,
    free_mask,
    scene_grid,
    shortest_path_length,
)


def _room(x1: float, y: float) -> list[Box]:
    return [
        Box("wall_left", "wall", (x1 + 2, 0.1, 1.0), (x1 / 2, y + 0.05)),
        Box("wall_right", "wall", (x1 + 2, 0.1, 1.0), (x1 / 2, -y - 0.05)),
        Box("wall_back", "wall", (0.1, 2 * y, 1.0), (-1.55, 0.0)),
        Box("wall_front", "wall", (0.1, 2 * y, 1.0), (x1 + 1.55, 0.0)),
    ]


def _slot(width: float) -> Scene:
    """A room 4 m wide cut by a partition at x = 3 with one opening ``width`` m wide."""
    half = 2.0
    side = half - width / 2
    objs = [
        *_room(6.0, half),
        Box("p_left", "wall", (0.1, side, 1.0), (3.0, half - side / 2)),
        Box("p_right", "wall", (0.1, side, 1.0), (3.0, -half + side / 2)),
    ]
    return Scene("slot", (0.0, 0.0, 0.0), (6.0, 0.0), objs)


def test_same_seed_same_file_and_other_seed_other_file() -> None:
    for family in FAMILIES:
        a = scene_toml(generate_scene(family, 7, 2))
        assert a == scene_toml(generate_scene(family, 7, 2))
        assert a != scene_toml(generate_scene(family, 8, 2))
        assert a != scene_toml(generate_scene(family, 7, 3))


def test_files_named_loadable_and_carry_their_settings(tmp_path: Path) -> None:
    for family in FAMILIES:
        paths = write_scenes(family, 3, 5, tmp_path)
        assert [p.name for p in paths] == [f"{family}-5-{k}.toml" for k in range(3)]
        for k, p in enumerate(paths):
            sc = load_scenario(p)  # the simulator's own loader
            assert sc.name == f"{family}-5-{k}"
            text = p.read_text()
            assert f"# generator.family = {family}" in text
            assert "# generator.seed = 5" in text and f"# generator.index = {k}" in text
            assert tomllib.loads(text)["name"] == sc.name


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_solvable_at_many_seeds(family: str) -> None:
    for seed in range(15):
        scene = generate_scene(family, seed, seed % 4)
        check = check_scene(scene)
        assert check.ok, (scene.name, check.reason)
        sp = shortest_path_length(scene)
        assert sp is not None
        straight = math.dist(scene.start[:2], scene.goal)
        assert straight - 1e-6 <= sp <= 3.0 * straight
        # independent of the check: start (initially) and goal (always) lie beyond the
        # unsafe reach of every object, measured with the simulator's own geometry
        sx, sy = scene.start[:2]
        assert box_signed_distance(sx, sy, scene.footprints(0)).min() >= START_GOAL_CLEARANCE
        for k in range(len(scene.events) + 1):
            gx, gy = scene.goal
            assert box_signed_distance(gx, gy, scene.footprints(k)).min() >= START_GOAL_CLEARANCE


def test_start_and_goal_clearance_is_the_unsafe_reach_plus_margin() -> None:
    assert START_GOAL_CLEARANCE == pytest.approx(UNSAFE_REACH + 0.1) == pytest.approx(1.0)
    # the pilot's clutter-0-1 class: a start 0.61 m from a wall (inside its 0.9 m reach)
    near = _slot(1.5)
    near.start = (0.0, 2.0 - 0.61, 0.0)
    r = check_scene(near)
    assert not r.ok and r.reason == (
        "start too close to an object initially (clearance "
        "0.61 m, need 1.00: the unsafe reach + margin)"
    )
    assert check_scene(near, clear=0.5).ok  # the old rule (robot radius + margin) let it pass


def test_family_features() -> None:
    g = generate_scene("gap", 3, 0)
    static = [b for b in g.objects if b.name.startswith("static_")]
    dynamic = [b for b in g.objects if b.name.startswith("dynamic_")]
    assert len(static) == len(dynamic) == 1
    assert stationarity(static[0].class_name) == 1 and stationarity(dynamic[0].class_name) == 0
    faces = sorted([static[0].position[1], dynamic[0].position[1]])
    lo = next(b for b in (static[0], dynamic[0]) if b.position[1] == faces[0])
    hi = next(b for b in (static[0], dynamic[0]) if b.position[1] == faces[1])
    width = (hi.position[1] - hi.size[1] / 2) - (lo.position[1] + lo.size[1] / 2)
    assert 1.6 - 1e-3 <= width <= 3.0 + 1e-3
    assert width == pytest.approx(g.generator["gap_width"], abs=1e-3)
    sides = {generate_scene("gap", s, 0).generator["static_side"] for s in range(12)}
    assert sides == {"left", "right"}
    counts = [
        len([b for b in generate_scene("clutter", s, 0).objects if b.class_name != "wall"])
        for s in range(12)
    ]
    assert min(counts) >= 5 and max(counts) <= 15
    push = [generate_scene("push", s, 0) for s in range(12)]
    assert all(p.events for p in push)
    durations = {e.duration == 0.2 for p in push for e in p.events}
    assert durations == {True, False}  # some shoved, some slow
    shapes = {generate_scene("dead_end", s, 0).generator["shape"] for s in range(12)}
    assert shapes == {"U", "L", "closed_aisle"}


def test_dead_end_blocks_the_straight_line() -> None:
    for seed in range(6):
        s = generate_scene("dead_end", seed, 0)
        grid = scene_grid(s)
        free = free_mask(grid, s.radius)
        n = 200
        xs = np.linspace(s.start[0], s.goal[0], n)
        ys = np.linspace(s.start[1], s.goal[1], n)
        blocked = [not free[grid.cell(x, y)] for x, y in zip(xs, ys, strict=True)]
        assert any(blocked), s.name
        length = shortest_path_length(s)
        assert length is not None and length > math.dist(s.start[:2], s.goal) + 0.3


def test_known_unsolvable_configurations_rejected() -> None:
    # the passage must be at least the diameter (0.5 m) + 2 x 0.1 m
    assert check_scene(_slot(0.9)).ok
    narrow = check_scene(_slot(0.6))
    assert not narrow.ok and "no passage" in narrow.reason
    closed = _slot(0.9)
    closed.objects.append(Box("plug", "drawer_static", (0.4, 1.0, 0.7), (3.0, 0.0)))
    assert not check_scene(closed).ok
    on_goal = _slot(1.5)
    on_goal.objects.append(Box("c", "chair", (0.5, 0.5, 0.7), (6.0, 0.3)))
    r = check_scene(on_goal)
    assert not r.ok and r.reason.startswith("goal too close to an object initially")
    # solvable before the event, closed after it
    pushed = _slot(1.5)
    pushed.objects.append(Box("cart_0", "cart", (0.4, 1.6, 0.7), (3.5, 1.2)))
    assert check_scene(pushed).ok
    pushed.events.append(Event(2.0, "cart_0", (3.25, 0.0), 0.2))
    r = check_scene(pushed)
    assert not r.ok and "after event 0" in r.reason


def test_shortest_path_close_to_euclidean() -> None:
    s = _slot(1.5)
    assert shortest_path_length(s) == pytest.approx(6.0, abs=0.05)
    s.goal = (6.0, 1.5)  # through the opening at (3, 0): two straight legs
    expect = math.hypot(3.0, 0.0) + math.hypot(3.0, 1.5)
    assert shortest_path_length(s) == pytest.approx(expect, abs=0.15)


def test_bad_arguments_refused(tmp_path: Path) -> None:
    with pytest.raises(SceneGenerationError, match="unknown scene family 'maze'"):
        generate_scene("maze", 0, 0)
    with pytest.raises(SceneGenerationError, match="count"):
        write_scenes("gap", 0, 0, tmp_path)
    with pytest.raises(SceneGenerationError, match="seed"):
        generate_scene("gap", -1, 0)


def test_a_class_added_to_the_table_appears(monkeypatch: pytest.MonkeyPatch) -> None:
    from types import MappingProxyType

    import services.scenes.families as fam
    from schemas.classes import CLASS_TABLE, ClassInfo

    table = dict(CLASS_TABLE)
    table["shelf_on_wheels"] = ClassInfo(stationarity=0, default_color=(0.5, 0.5, 0.9))
    monkeypatch.setattr(fam, "CLASS_TABLE", MappingProxyType(table))
    seen = {b.class_name for s in range(10) for b in generate_scene("clutter", s, 0).objects}
    assert "shelf_on_wheels" in seen
    assert "shelf_on_wheels" in generate_scene("clutter", 0, 0).generator["classes"]


def test_semnav_scenes_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from services.cli import main

    assert (
        main(
            [
                "scenes",
                "--family",
                "dead_end",
                "--count",
                "2",
                "--seed",
                "4",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dead_end-4-0.toml", "dead_end-4-1.toml"]
    assert "dead_end-4-1.toml" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="unknown scene family 'maze'"):
        main(["scenes", "--family", "maze", "--out", str(tmp_path)])
