"""The command line's settings: scenario defaults below options, `semnav up --scenario`."""

from __future__ import annotations

from pathlib import Path

from services.cli import build_parser
from services.foundation.scenario import load_scenario
from services.foundation.stack import load_stack
from services.perception.config import PerceptionSettings
from services.runner.commands import run_settings
from services.runner.stack import resolve_settings
from services.runner.up import scenario_sets
from services.runtime import build_settings
from services.supervisor.__main__ import apply_overrides
from services.supervisor.node import Supervisor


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
    items = scenario_sets("default", "narrow_gap", None)
    assert items[0].startswith("simulator.scenario=") and items[0].endswith("narrow_gap.toml")
    assert "controller.gamma_bar=0.03" in items
    stack = load_stack("default")
    apply_overrides(stack, [*items, "controller.gamma_bar=0.2"])  # the user's --set wins
    assert stack.service("controller").set["gamma_bar"] == 0.2
    cmd = Supervisor(stack).command(stack.service("perception"))
    values = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--set"]
    perception = build_settings(PerceptionSettings, None, values)
    assert [r.color for r in perception.color.table] == [(0.85, 0.20, 0.15), (0.15, 0.35, 0.85)]
    # without --scenario, the stack file's scenario (corridor) is the one
    items = scenario_sets("default", None, None)
    assert items[0].startswith("simulator.scenario=") and items[0].endswith("corridor.toml")
    assert all(not i.startswith("controller.") for i in items)  # corridor sets nothing there


def test_semnav_up_passes_a_class_table(tmp_path: Path) -> None:
    f = tmp_path / "office.toml"
    f.write_text('[classes.sofa]\nstationarity = "static"\ncolor = [0.5, 0.3, 0.2]\n')
    quoted = f'"{f.resolve()}"'
    readers = {f"{svc}.classes={quoted}" for svc in ("simulator", "perception", "dashboard")}
    assert readers <= set(scenario_sets("default", None, str(f)))
    stack = load_stack("default")
    apply_overrides(stack, scenario_sets("default", "corridor", str(f)))
    assert stack.service("perception").set["classes"] == str(f.resolve())
    assert stack.service("simulator").set["classes"] == str(f.resolve())
    assert stack.service("dashboard").set["classes"] == str(f.resolve())
