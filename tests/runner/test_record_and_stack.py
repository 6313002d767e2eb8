"""Run records to run.json numbers, CSVs and figures; the run's stack file."""

from __future__ import annotations

import csv
import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Literal

import numpy as np
import pytest
from pydantic import ValidationError

from services.foundation.errors import ScenarioError
from services.foundation.scenario import Scenario, load_scenario
from services.perception.config import PerceptionSettings
from services.runner.config import RUN_KEYS, RUN_OWNED, RunSets, RunSettings
from services.runner.faults import FaultSchedule
from services.runner.figures import GridSnapshot, consistency_plot, regions_over_time, top_down
from services.runner.outputs import write_outputs
from services.runner.record import (
    ObjectRow,
    PoseRow,
    RunRecord,
    latencies_ms,
    min_clearances,
    stage_ms,
    summary,
    write_csvs,
)
from services.runner.stack import build_stack, resolve_settings, service_settings, stack_toml
from services.runtime import SettingsError, build_settings
from services.supervisor.node import Supervisor
from tests.foundation.scene_text import SMALL_SCENE
from tests.runner.rows import command_row, hop_record, truth_row

BOX = (2.0, 1.0, 0.0, 0.5, 0.5)  # footprint [cx, cy, heading, sx, sy]


def run_stack_text(
    settings: RunSettings, available: set[str], scenario: Scenario | None = None
) -> str:
    """The stack file of a run of ``settings`` (its scenario unless ``scenario`` is given)
    with ``available`` services, written to ``settings.out``, router on port 17001 and the
    API on 17002."""
    scene = load_scenario(settings.scenario) if scenario is None else scenario
    return stack_toml(settings, scene, settings.out, 17001, 17002, available)


def straight_run() -> RunRecord:
    """The robot drives along y = 0 from x = 0 to x = 4 in 20 steps of 0.2 s."""
    rec = RunRecord(robot_radius=0.25, goal=(4.0, 0.0), start_wall=100.0, end_wall=104.0)
    for k in range(21):
        x = 0.2 * k
        rec.truth.append(
            truth_row(0.2 * k, k, 100.0 + 0.2 * k, x=x, clearance=0.0, boxes={"drawer": BOX})
        )
        rec.poses.append(PoseRow(t=0.2 * k, frame_seq=k, x=x + 0.03, y=0.04, theta=0.0))
        status = "slack" if k == 3 else "ok"
        wall = 100.0 + 0.2 * k + 0.015
        rec.commands.append(
            command_row(0.2 * k, k, wall, vx=1.0, status=status, solve_ms=1.0 + k, h=0.5)
        )
        rec.objects.append(
            ObjectRow(
                t=0.2 * k,
                id=7,
                class_name="drawer_static",
                stationarity=1,
                consistency=0.67 + 0.01 * k,
                x=2.0,
                y=1.0,
            )
        )
    rec.end_reason, rec.end_time = "goal_reached", 4.0
    return rec


def test_summary_numbers() -> None:
    rec = straight_run()
    s = summary(rec, {"scenario": "x"})
    assert s["reached_goal"] and s["time_to_goal"] == 4.0
    assert s["path_length"] == pytest.approx(4.0)
    # nearest approach: robot centre at (2, 0), box face at y = 0.75, radius 0.25
    assert s["min_clearance"]["drawer"] == pytest.approx(0.5)
    assert s["qp_status"] == {"ok": 20, "slack": 1}
    assert s["solve_ms"]["median"] == pytest.approx(11.0)
    assert s["latency_ms"]["median"] == pytest.approx(15.0, abs=1e-6)
    assert s["localisation_rmse"] == pytest.approx(0.05)
    assert s["loop_rate_hz"] == pytest.approx(20 / 4.0)  # 21 commands over 4.0 s


def test_qp_statuses_count_the_commands_that_answer_a_frame() -> None:
    """Zero commands before the first frame (the stack waits, for as long as start-up
    takes) are counted apart, so the statuses depend on the run only."""
    rec = straight_run()
    waiting = [dataclasses.replace(rec.commands[0], frame_seq=-1, status="stale_input")] * 3
    rec.commands = waiting + rec.commands
    s = summary(rec, {"scenario": "x"})
    assert s["qp_status"] == {"ok": 20, "slack": 1}
    assert s["commands_before_first_frame"] == 3
    assert s["commands"] == 24


def test_stage_breakdown_spans_each_hop_of_the_loop() -> None:
    """Stages run from each input's publication to the output's: command n-1 -> frame n ->
    pose n -> library n -> grid n -> command n; frames missing a stamp are skipped."""
    rec = hop_record(5, command_after=0.027, no_library=3)  # frame 3 counts for no stage
    st = stage_ms(rec)
    want = {"simulator": 23.0, "perception": 8.0, "mapper": 12.0, "cbf": 4.0, "controller": 3.0}
    for name, ms in want.items():
        assert st[name]["median"] == pytest.approx(ms, abs=1e-6), name
    # frames 1, 2 and 4 have every stamp and a command before them (frame 0 has none)
    rec.libraries.clear()
    assert stage_ms(rec)["mapper"]["median"] is None
    assert summary(rec, {"clock": "lockstep"})["stage_ms"] is not None
    assert summary(rec, {"clock": "realtime"})["stage_ms"] is None  # no frame pairing there


def test_clearance_to_a_rotated_box_and_latency_pairing() -> None:
    rec = RunRecord(robot_radius=0.25, goal=(0.0, 0.0))
    rec.truth.append(
        truth_row(0.0, 5, 10.0, clearance=0.0, boxes={"b": (2.0, 0.0, math.pi / 4, 1.0, 1.0)})
    )
    assert min_clearances(rec)["b"] == pytest.approx(2.0 - math.sqrt(0.5) - 0.25)
    rec.commands.append(command_row(0.0, 5, 10.25))
    rec.commands.append(command_row(0.0, 9, 11.0))  # no frame 9: skipped
    assert latencies_ms(rec) == [pytest.approx(250.0)]


def test_csvs_and_figures(tmp_path: Path) -> None:
    rec = straight_run()
    write_csvs(rec, tmp_path)
    rows = list(csv.DictReader((tmp_path / "trajectory.csv").read_text().splitlines()))
    assert len(rows) == 21 and rows[3]["status"] == "slack"
    assert float(rows[10]["x"]) == pytest.approx(2.0) and float(rows[10]["est_y"]) == 0.04
    objs = list(csv.DictReader((tmp_path / "objects.csv").read_text().splitlines()))
    assert len(objs) == 21 and objs[-1]["class"] == "drawer_static"
    ys, xs = np.mgrid[-1.0:3.0:0.05, -1.0:5.0:0.05]
    h = np.minimum(3.0 * (np.hypot(xs - 2.0, ys - 1.0) - 0.4) - 0.75, 1.8).astype(np.float32)
    grid = GridSnapshot(
        t=1.0, origin=(-1.0, -1.0), resolution=0.05, h=h, cutoff=1.8, mode="semantic"
    )
    top_down(rec, grid, tmp_path / "top.png", "test")
    regions_over_time(rec, [grid, grid], tmp_path / "regions.png", "test")
    consistency_plot(rec, tmp_path / "cons.png", "test")
    for name in ("top.png", "regions.png", "cons.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


@pytest.mark.parametrize(
    ("figures", "end_reason", "drawn"),
    [
        ("all", "goal_reached", {"top_down.png", "consistency.png"}),
        ("top_down", "goal_reached", {"top_down.png"}),
        ("failures", "goal_reached", set()),
        ("failures", "stuck", {"top_down.png"}),
        ("failures", "collision", {"top_down.png"}),
    ],
)
def test_figures_setting_decides_what_is_drawn(
    tmp_path: Path,
    figures: Literal["all", "top_down", "failures"],
    end_reason: str,
    drawn: set[str],
) -> None:
    rec = straight_run()
    rec.end_reason = end_reason
    settings = RunSettings(scenario="s", figures=figures, out=tmp_path)
    result = write_outputs(tmp_path, "s", settings, [], rec, FaultSchedule([]), 0, [], [], None)
    assert result["end_reason"] == end_reason
    assert {p.name for p in tmp_path.glob("*.png")} == drawn
    assert (tmp_path / "run.json").is_file() and (tmp_path / "trajectory.csv").is_file()


def test_run_stack_chains_the_loop_and_carries_the_settings(tmp_path: Path) -> None:
    settings = RunSettings(
        scenario="narrow_gap",
        map="geometric",
        controller="state",
        gamma=0.03,
        seed=4,
        max_time=20.0,
        out=tmp_path,
        set={"perception": {"segmenter": "color"}},
    )
    text = run_stack_text(settings, {"simulator", "perception", "cbf", "controller", "dashboard"})
    stack = build_stack(text, tmp_path)
    order = [s.name for s in stack.start_order()]
    assert order == ["simulator", "perception", "cbf", "controller"]  # no mapper, no dashboard
    assert stack.service("cbf").depends_on == ["perception"]
    sim = stack.service("simulator").set
    assert sim["seed"] == 4 and sim["start_paused"] is True and sim["max_time"] == 20.0
    assert Path(str(sim["scenario"])).name == "narrow_gap.toml"
    assert stack.service("cbf").set == {"mode": "geometric"}
    assert stack.service("controller").set["gamma_bar"] == 0.03
    perception = stack.service("perception").set
    assert perception["segmenter"] == "color"
    # the scene's own object colours are the colour segmenter's references
    assert perception["color.table"] == [
        {"color": [0.85, 0.20, 0.15], "class_name": "drawer_wheeled"},
        {"color": [0.15, 0.35, 0.85], "class_name": "drawer_static"},
    ]
    assert tomllib.loads(text)["router"]["listen"] == ["tcp/127.0.0.1:17001"]


def test_a_scenarios_settings_are_defaults_below_the_command_line(tmp_path: Path) -> None:
    scenario = load_scenario("narrow_gap")  # [settings.controller] gamma_bar = 0.03
    plain = resolve_settings(RunSettings(scenario="narrow_gap", out=tmp_path), scenario)
    assert plain.gamma == 0.03
    given = resolve_settings(RunSettings(scenario="narrow_gap", gamma=0.1, out=tmp_path), scenario)
    assert given.gamma == 0.1
    ctl = service_settings(plain, scenario, tmp_path)["controller"]
    assert ctl["gamma_bar"] == 0.03
    over = RunSettings(scenario="narrow_gap", out=tmp_path, set={"controller": {"gamma_bar": 0.5}})
    assert (
        service_settings(resolve_settings(over, scenario), scenario, tmp_path)["controller"][
            "gamma_bar"
        ]
        == 0.5
    )
    # a scene without settings keeps the run's defaults
    corridor = load_scenario("corridor")
    assert resolve_settings(RunSettings(scenario="corridor", out=tmp_path), corridor).gamma == 0.1


def test_a_set_of_a_run_fields_setting_is_that_field_so_run_json_records_it(
    tmp_path: Path,
) -> None:
    """``--set controller.gamma_bar=0.5`` wins over ``--gamma`` and the scenario, as every
    ``--set`` does, and is the run's ``gamma``: run.json (the resolved settings) records the
    value the controller ran, not the option's (it recorded 0.1 and ran 0.5)."""
    scenario = load_scenario("narrow_gap")  # [settings.controller] gamma_bar = 0.03
    sets: RunSets = {
        "controller": {"gamma_bar": 0.5, "controller": "state"},
        "simulator": {"seed": 7, "max_time": 12.0, "clock": "realtime"},
        "cbf": {"mode": "geometric"},
    }
    over = RunSettings(scenario="narrow_gap", gamma=0.1, seed=2, out=tmp_path, set=sets)
    r = resolve_settings(over, scenario)
    assert (r.gamma, r.controller, r.seed, r.max_time, r.clock, r.map) == (
        0.5,
        "state",
        7,
        12.0,
        "realtime",
        "geometric",
    )
    ran = service_settings(over, scenario, tmp_path)
    assert (ran["controller"]["gamma_bar"], ran["controller"]["clock"]) == (0.5, "realtime")
    assert (ran["simulator"]["seed"], ran["cbf"]["mode"]) == (7, "geometric")
    # a value the run field refuses is named as the user wrote it
    bad = RunSettings(scenario="narrow_gap", out=tmp_path, set={"controller": {"gamma_bar": 5.0}})
    with pytest.raises(SettingsError, match=r"^--set controller\.gamma_bar: Input should be less"):
        resolve_settings(bad, scenario)


def test_a_set_of_what_the_run_itself_sets_is_refused(tmp_path: Path) -> None:
    """``--set simulator.scenario=B`` on a run of A ran B and judged it against A's goal and
    objects; every setting the run's machinery owns is refused, naming what sets it."""
    with pytest.raises(ValidationError, match=r"simulator\.scenario is set by the run's scen"):
        RunSettings(scenario="corridor", out=tmp_path, set={"simulator": {"scenario": "x"}})
    for (svc, key), owner in RUN_OWNED.items():
        with pytest.raises(ValidationError) as exc:
            RunSettings(scenario="corridor", out=tmp_path, set={svc: {key: 1}})
        assert f"{svc}.{key} is set by {owner}" in str(exc.value)
    # what the machinery sets covers every setting the run adds to the scenario's
    corridor = load_scenario("corridor")
    ran = service_settings(RunSettings(scenario="corridor", out=tmp_path), corridor, tmp_path)
    scene = corridor.service_settings()
    given = {(svc, k) for svc, values in ran.items() for k in values if k not in scene[svc]}
    assert given - set(RUN_KEYS.values()) <= set(RUN_OWNED)


def test_every_run_field_a_scenario_may_default_and_a_bad_one_names_its_field(
    tmp_path: Path,
) -> None:
    f = tmp_path / "scene.toml"
    base = (
        SMALL_SCENE + '[settings.simulator]\nseed = 7\nclock = "realtime"\nmax_time = 30.0\n'
        '[settings.cbf]\nmode = "geometric"\n[settings.controller]\ncontroller = "state"\n'
        "horizon = 12\n"
    )
    f.write_text(base)
    scenario = load_scenario(f)
    r = resolve_settings(RunSettings(scenario=str(f), out=tmp_path, seed=2), scenario)
    assert (r.seed, r.clock, r.max_time, r.map, r.controller) == (
        2,
        "realtime",
        30.0,
        "geometric",
        "state",
    )
    sets = service_settings(r, scenario, tmp_path)
    assert sets["controller"]["horizon"] == 12 and sets["controller"]["clock"] == "realtime"
    assert sets["simulator"]["seed"] == 2
    f.write_text(SMALL_SCENE + "[settings.controller]\ngamma_bar = 5.0\n")
    with pytest.raises(
        ScenarioError,
        match=r"settings.controller.gamma_bar: Input should be "
        r"less than or equal to 1",
    ):
        resolve_settings(RunSettings(scenario=str(f), out=tmp_path), load_scenario(f))


def test_a_user_class_table_reaches_simulator_and_perception(tmp_path: Path) -> None:
    classes = tmp_path / "office.toml"
    classes.write_text('[classes.sofa]\nstationarity = "static"\ncolor = [0.5, 0.3, 0.2]\n')
    f = tmp_path / "office_scene.toml"
    sofa = 'class = "sofa"\ncolor = [0.5, 0.2, 0.6]'  # its own colour: a row of color.table
    f.write_text(
        SMALL_SCENE.replace('class = "cart"', sofa) + '[settings]\nclasses = "office.toml"\n'
    )
    scenario = load_scenario(f)
    assert scenario.classes.stationarity("sofa") == 1
    settings = resolve_settings(RunSettings(scenario=str(f), out=tmp_path), scenario)
    text = run_stack_text(
        settings, {"simulator", "perception", "mapper", "cbf", "controller"}, scenario
    )
    stack = build_stack(text, tmp_path)
    for svc in ("simulator", "perception"):
        assert stack.service(svc).set["classes"] == str(classes.resolve())
    # what the supervisor puts on the command line, perception reads back
    cmd = Supervisor(stack).command(stack.service("perception"))
    items = [cmd[i + 1] for i, a in enumerate(cmd) if a == "--set"]
    ps = build_settings(PerceptionSettings, None, items)
    assert ps.class_table.stationarity("sofa") == 1
    assert [r.class_name for r in ps.color.table] == ["sofa"]


def test_stage_breakdown_has_a_planner_stage_when_paths_were_recorded() -> None:
    rec = hop_record(4, command_after=0.034, path_after=0.030)
    st = stage_ms(rec)
    assert st["planner"]["median"] == pytest.approx(6.0, abs=1e-6)
    assert st["controller"]["median"] == pytest.approx(4.0, abs=1e-6)
    rec.path_walls.clear()
    st = stage_ms(rec)
    assert "planner" not in st and st["controller"]["median"] == pytest.approx(10.0, abs=1e-6)


def test_run_stack_has_the_planner_unless_it_is_off(tmp_path: Path) -> None:
    everything = {"simulator", "perception", "mapper", "cbf", "planner", "controller"}
    on = build_stack(
        run_stack_text(RunSettings(scenario="narrow_gap", out=tmp_path), everything), tmp_path
    )
    assert [s.name for s in on.start_order()] == [
        "simulator",
        "perception",
        "mapper",
        "cbf",
        "planner",
        "controller",
    ]
    assert on.service("controller").depends_on == ["planner"]
    assert on.service("controller").set["follow_path"] is True
    off_settings = RunSettings(scenario="narrow_gap", out=tmp_path, planner="off")
    off = build_stack(run_stack_text(off_settings, everything), tmp_path)
    assert "planner" not in [s.name for s in off.start_order()]
    assert off.service("controller").depends_on == ["cbf"]
    assert off.service("controller").set["follow_path"] is False
