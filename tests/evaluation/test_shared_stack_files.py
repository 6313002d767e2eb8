"""Where a shared stack keeps its files: in the evaluation's out directory, one folder each.

No processes: the stack file a pool's stack would start is built and parsed.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from services.foundation.stack import parse_stack
from services.mapper.config import MapperSettings
from services.runner.evaluation import execute
from services.runner.evaluation.episodes import Episode
from services.runner.shared import SharedStack

SCENE = Path(__file__).resolve().parents[2] / "compose" / "scenarios" / "corridor.toml"


def _episode(out: Path) -> Episode:
    return Episode(
        episode=out.name, scene="corridor", scene_file=str(SCENE), family="gap",
        controller="object-aware", noise="nominal", seed=0, gamma=0.03, time_limit=40.0,
        shortest_path=8.0, optimal_time=16.0, out=str(out),
    )  # fmt: skip


def test_each_shared_stack_keeps_its_mapper_snapshot_in_its_own_folder_of_out(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    monkeypatch.setattr(SharedStack, "start", lambda self: None)
    ep = _episode(Path("eval") / "episodes" / "e0")  # relative, as --out may be
    pool = execute._pool([ep], reuse=True)
    assert pool is not None
    first = pool.for_episode(ep)
    pool.discard(first)  # an episode ended in error: the next one gets a fresh stack
    second = pool.for_episode(ep)

    # the worker's next task: a pool of its own, in the same process (or another thread)
    later = execute._pool([ep], reuse=True)
    assert later is not None
    third = later.for_episode(ep)

    stacks = cwd / "eval" / "stacks"
    folders = [s.directory.resolve() for s in (first, second, third)]
    assert len(set(folders)) == 3  # no stack writes over another's log or snapshot
    assert sorted(folders) == sorted(stacks.iterdir())
    assert all(f.name.startswith(f"{os.getpid()}-") for f in folders)
    for shared in (first, second, third):
        stack = parse_stack(shared.stack_text(), "shared stack", shared.directory)
        where = str(shared.directory.resolve() / "mapper_snapshot.msgpack")
        assert stack.service("mapper").set == {"snapshot_path": where}
        assert stack.service("simulator").set == {"start_paused": True}
        assert stack.service("perception").set == {}
        path = MapperSettings.model_validate(stack.service("mapper").set).snapshot_path
        assert path.is_absolute() and path.parent == shared.directory.resolve()


def test_a_stack_without_a_mapper_sets_no_snapshot(tmp_path: Path) -> None:
    shared = SharedStack(tmp_path / "s", ("simulator", "controller"), ready_timeout=5.0)
    stack = parse_stack(shared.stack_text(), "shared stack", shared.directory)
    assert [s.name for s in stack.services] == ["simulator", "controller"]
    assert shared.start_settings() == {"simulator": {"start_paused": True}}
