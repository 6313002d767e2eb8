"""The command line's settings: scenario defaults below options, `semnav up --scenario`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from schemas.messages import Goal
from services.cli import build_parser, main
from services.foundation.scenario import load_scenario
from services.foundation.stack import Stack, load_stack
from services.perception.config import PerceptionSettings
from services.runner.checks import check_service_settings
from services.runner.commands import run_settings
from services.runner.config import RUN_MODELS, SetsError, check_sets
from services.runner.run import Run
from services.runner.stack import resolve_settings
from services.runner.up import plan_up
from services.runtime import build_settings
from services.supervisor.node import Supervisor
from tests.foundation.scene_text import SMALL_SCENE


def test_semnav_run_sets_only_what_the_command_line_gives(tmp_path: Path) -> None:
    args = build_parser().parse_args(["run", "narrow_gap", "--out", str(tmp_path)])
    settings = run_settings(args)
    assert settings.model_fields_set == {"scenario", "out", "dashboard", "set"}
    # so the scenario's gamma_bar 0.03 applies, and --gamma wins over it
    assert resolve_settings(settings, load_scenario("narrow_gap")).gamma == 0.03
    args = build_parser().parse_args(
        [
            "run",
            "narrow_gap",
            "--gamma",
            "0.3",
            "--seed",
            "5",
            "--set",
            "perception.segmenter=color",
            "--set",
            "controller.horizon=12",
        ]
    )
    settings = resolve_settings(run_settings(args), load_scenario("narrow_gap"))
    assert (settings.gamma, settings.seed) == (0.3, 5)
    assert settings.set == {"perception": {"segmenter": "color"}, "controller": {"horizon": 12}}
    assert settings.out == Path("runs/narrow_gap")


def test_semnav_up_passes_the_scenarios_settings_to_the_stack() -> None:
    plan = plan_up("default", scenario="narrow_gap", sets=["controller.gamma_bar=0.2"])
    items, stack = plan.sets, plan.stack
    assert items[0].startswith("simulator.scenario=") and items[0].endswith("narrow_gap.toml")
    assert items.index("controller.gamma_bar=0.03") < items.index("controller.gamma_bar=0.2")
    assert stack.service("controller").set["gamma_bar"] == 0.2  # the user's --set wins
    assert load_stack("default").service("controller").set.get("gamma_bar") is None
    cmd = Supervisor(stack).command(stack.service("perception"))
    values = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--set"]
    perception = build_settings(PerceptionSettings, None, values)
    assert [r.color for r in perception.color.table] == [(0.85, 0.20, 0.15), (0.15, 0.35, 0.85)]
    # without --scenario, the stack file's scenario (corridor) is the one
    items = plan_up("default").sets
    assert items[0].startswith("simulator.scenario=") and items[0].endswith("corridor.toml")
    assert all(not i.startswith("controller.") for i in items)  # corridor sets nothing there


def test_semnav_up_passes_a_class_table(tmp_path: Path) -> None:
    f = tmp_path / "office.toml"
    f.write_text('[classes.sofa]\nstationarity = "static"\ncolor = [0.5, 0.3, 0.2]\n')
    quoted = f'"{f.resolve()}"'
    readers = {f"{svc}.classes={quoted}" for svc in ("simulator", "perception", "dashboard")}
    assert readers <= set(plan_up("default", classes=str(f)).sets)
    stack = plan_up("default", scenario="corridor", classes=str(f)).stack
    assert stack.service("perception").set["classes"] == str(f.resolve())
    assert stack.service("simulator").set["classes"] == str(f.resolve())
    assert stack.service("dashboard").set["classes"] == str(f.resolve())


@pytest.mark.parametrize(
    ("item", "reason"),
    [
        ("controller.nosuch=1", "--set controller.nosuch: Extra inputs are not permitted"),
        (
            "controller.horizon=0",
            "--set controller.horizon: Input should be greater than or equal to 1",
        ),
        (
            "controller.gamma_bar=abc",
            "--set controller.gamma_bar: Input should be a valid number, unable to parse string "
            "as a number",
        ),
        (
            "perception.segmenter=colr",
            "--set perception.segmenter: Input should be 'ground_truth' or 'color'",
        ),
        (
            "nosuchsvc.x=1",
            "--set nosuchsvc: not a service of the stack (simulator, perception, mapper, cbf, "
            "planner, controller, dashboard)",
        ),
        # the dashboard is not in this run's stack, but a setting the user gives is still checked
        ("dashboard.port=0", "--set dashboard.port: Input should be greater than or equal to 1"),
    ],
)
def test_semnav_run_refuses_a_bad_set_before_anything_starts(
    item: str, reason: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(Run, "execute", _no_run)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        main(["run", "corridor", "--set", item, "--out", str(out)])
    assert exc.value.code == f"semnav run: {reason}"  # exit status 1
    assert not out.exists()


def test_semnav_run_names_the_scenario_files_setting_it_refuses(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(Run, "execute", _no_run)
    f = tmp_path / "typo.toml"
    f.write_text(
        SMALL_SCENE
        + "[settings.controller]\ngama_bar = 0.03\n[settings.mapper]\nvoxel_size = 0.0\n"
    )
    with pytest.raises(SystemExit) as exc:
        main(["run", str(f), "--out", str(tmp_path / "out")])
    assert exc.value.code == (
        f"semnav run: {f}: settings.mapper.voxel_size: Input should be greater than 0; "
        f"{f}: settings.controller.gama_bar: Extra inputs are not permitted"
    )
    # a --set of the same key wins over the scenario's, so the error is the --set's
    with pytest.raises(SystemExit) as exc:
        main(["run", str(f), "--out", str(tmp_path / "out"), "--set", "controller.gama_bar=1"])
    assert "--set controller.gama_bar: Extra inputs are not permitted" in str(exc.value.code)


def test_the_run_check_takes_the_settings_the_services_receive(tmp_path: Path) -> None:
    """A colour row of a user class is valid with the scenario's class table, which the check
    sees because it checks the merged settings (perception alone would refuse "sofa")."""
    classes = tmp_path / "office.toml"
    classes.write_text('[classes.sofa]\nstationarity = "static"\ncolor = [0.5, 0.3, 0.2]\n')
    f = tmp_path / "office_scene.toml"
    sofa = 'class = "sofa"\ncolor = [0.5, 0.2, 0.6]'
    f.write_text(
        SMALL_SCENE.replace('class = "cart"', sofa) + '[settings]\nclasses = "office.toml"\n'
    )
    args = build_parser().parse_args(
        ["run", str(f), "--out", str(tmp_path / "out"), "--set", "perception.segmenter=color"]
    )
    run = Run(run_settings(args))
    check_service_settings(run.settings, run.scenario, run.out)  # no error
    with pytest.raises(
        SetsError, match=r"^perception: color\.table\[0\]\.class_name: unknown object class 'sofa'"
    ):
        check_sets(
            {"perception": {"color.table": [{"color": [0.5, 0.2, 0.6], "class_name": "sofa"}]}},
            RUN_MODELS,
        )
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("option", "reason"),
    [
        (["--gamma", "-1"], "gamma: Input should be greater than 0"),
        (["--max-time", "0"], "max_time: Input should be greater than 0"),
        (["--seed", "-1"], "seed: Input should be greater than or equal to 0"),
    ],
)
def test_semnav_run_names_a_bad_option_in_one_line(
    option: list[str], reason: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(Run, "execute", _no_run)
    with pytest.raises(SystemExit) as exc:
        main(["run", "corridor", "--out", str(tmp_path / "out"), *option])
    assert exc.value.code == f"semnav run: {reason}"


def _no_run(self: Run) -> dict[str, Any]:
    raise AssertionError("the run started")


def test_semnav_up_refuses_a_setting_a_service_would_refuse_before_starting(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import services.runner.up as up

    def no_supervisor(stack: Stack, goal: Goal | None) -> int:
        raise AssertionError(f"the supervisor was started: {stack.name}")

    monkeypatch.setattr(up, "serve", no_supervisor)
    assert main(["up", "--no-goal", "--set", "controller.nosuch=1"]) == 2
    assert (
        capsys.readouterr().err == "semnav up: controller.nosuch: Extra inputs are not permitted\n"
    )
    f = tmp_path / "typo.toml"
    f.write_text(SMALL_SCENE + "[settings.controller]\ngama_bar = 0.03\n")
    assert main(["up", "--no-goal", "--scenario", str(f)]) == 2
    assert "controller.gama_bar: Extra inputs are not permitted" in capsys.readouterr().err
    # what the default stack and a shipped scenario give every service is taken
    assert up.refusal(up.plan_up("default", scenario="narrow_gap").stack) is None
    assert up.refusal(up.plan_up("default").stack) is None
