"""``--resume-map`` of ``semnav run`` and ``semnav up`` (issue 17): a map of another
scenario is refused before anything starts, naming both; a map of the same scenario is
passed to the mapper; without the option the mapper only learns the scenario it maps."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from schemas.snapshot import SnapshotHeader, SnapshotHeaderError
from services.cli import main
from services.foundation.scenario import load_scenario
from services.mapper.integration import ObjectMap
from services.mapper.persistence import save_atomic
from services.runner.config import RunSettings
from services.runner.run import Run
from services.runner.stack import map_identity
from services.runner.up import UpError, plan_up


def snapshot_of(path: Path, scenario: str) -> Path:
    lib = ObjectMap()
    header = SnapshotHeader(
        scenario=map_identity(load_scenario(scenario)),
        run_id="earlier",
        frame_seq=41,
        stamp=8.2,
        frame_count=42,
        journal_seq=0,
        objects=0,
    )
    return save_atomic(lib, path, header)


def test_run_refuses_a_map_of_another_scenario_before_starting(tmp_path: Path) -> None:
    snap = snapshot_of(tmp_path / "corridor.msgpack", "corridor")
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        main(["run", "narrow_gap", "--out", str(out), "--resume-map", str(snap)])
    text = str(exc.value)
    assert map_identity(load_scenario("corridor")) in text
    assert map_identity(load_scenario("narrow_gap")) in text and str(snap) in text
    assert not out.exists()  # nothing started, nothing written
    with pytest.raises(SystemExit, match="cannot read the snapshot"):
        main(["run", "corridor", "--out", str(out), "--resume-map", str(tmp_path / "none")])


def test_run_accepts_a_map_of_its_scenario(tmp_path: Path) -> None:
    snap = snapshot_of(tmp_path / "corridor.msgpack", "corridor")
    run = Run(RunSettings(scenario="corridor", out=tmp_path / "out", resume_map=snap))
    run.check_resume()  # no error


def mapper_items_of(**options: Any) -> list[str]:
    """The mapper's items of ``semnav up`` for ``options`` (of :func:`plan_up`)."""
    own = ("mapper.scenario=", "mapper.resume_from=")
    return [i for i in plan_up("default", **options).sets if i.startswith(own)]


def test_up_tells_the_mapper_its_scenario_and_checks_a_resume(tmp_path: Path) -> None:
    corridor = map_identity(load_scenario("corridor"))
    assert mapper_items_of() == [f"mapper.scenario={json.dumps(corridor)}"]
    narrow = map_identity(load_scenario("narrow_gap"))
    sets = ["simulator.scenario=narrow_gap"]
    assert mapper_items_of(sets=sets) == [f"mapper.scenario={json.dumps(narrow)}"]
    # --resume-map without FILE: the stack's own mapper snapshot
    snap = snapshot_of(tmp_path / "default.snapshot", "corridor")
    own = [f"mapper.snapshot_path={snap}"]
    assert mapper_items_of(sets=own, resume="") == [
        f"mapper.scenario={json.dumps(corridor)}",
        f"mapper.resume_from={json.dumps(str(snap))}",
    ]
    with pytest.raises(UpError) as exc:
        mapper_items_of(sets=[*own, *sets], resume="")
    assert corridor in str(exc.value) and narrow in str(exc.value)
    assert str(exc.value).startswith("--resume-map: ")


def test_a_run_refused_before_its_stack_starts_closes_its_api_client(tmp_path: Path) -> None:
    snap = snapshot_of(tmp_path / "corridor.msgpack", "corridor")
    run = Run(RunSettings(scenario="narrow_gap", out=tmp_path / "out", resume_map=snap))
    with pytest.raises(SnapshotHeaderError, match="refusing to resume"):
        run.execute()
    assert run.supervisor._http.is_closed
    assert run.stack is None  # nothing was started
