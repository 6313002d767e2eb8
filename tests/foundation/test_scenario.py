"""Scenario files: the shipped scenes load and are passable; bad files name the field."""

from pathlib import Path

import pytest

from services.foundation.errors import ScenarioError
from services.foundation.scenario import load_scenario, shipped_scenarios
from services.simulator.config import CameraSettings, SimulatorSettings
from services.simulator.world import SimWorld
from tests.foundation.scene_text import SMALL_SCENE


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scene.toml"
    path.write_text(text)
    return path


def _error(tmp_path: Path, text: str) -> ScenarioError:
    path = _write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(path) in str(info.value)
    return info.value


def test_three_scenarios_are_shipped() -> None:
    assert {"corridor", "narrow_gap", "scene_change"} <= set(shipped_scenarios())


@pytest.mark.parametrize("name", ["corridor", "narrow_gap", "scene_change"])
def test_shipped_scenario_start_and_goal_are_collision_free(name: str) -> None:
    scenario = load_scenario(name)
    assert scenario.name == name
    settings = SimulatorSettings(camera=CameraSettings(width=160, height=120))
    with SimWorld(scenario, settings) as world:
        sx, sy, _ = scenario.robot.start
        gx, gy = scenario.goal.position
        # at least the object-aware unsafe reach of a static object (0.40 m) minus the radius
        assert world.clearance_at(sx, sy) > 0.4
        assert world.clearance_at(gx, gy) > 0.4
        for _ in range(round(20.0 / settings.dt)):  # past every scripted event
            world.step((0.0, 0.0, 0.0))
        assert world.clearance_at(gx, gy) > 0.4
        assert world.truth().clearance > 0.0


def test_narrow_gap_geometry() -> None:
    scenario = load_scenario("narrow_gap")
    left, right = scenario.objects[0], scenario.objects[1]
    assert (left.class_name, right.class_name) == ("drawer_wheeled", "drawer_static")
    gap = (left.position[1] - left.size[1] / 2) - (right.position[1] + right.size[1] / 2)
    assert gap == pytest.approx(2.0)
    assert scenario.rgb(left) != scenario.rgb(right)
    assert scenario.robot.start[1] == scenario.goal.position[1] == 0.0
    assert left.position[0] - scenario.robot.start[0] == pytest.approx(3.0)
    assert scenario.goal.position[0] - left.position[0] == pytest.approx(3.0)


def test_every_object_has_a_distinct_colour_except_walls() -> None:
    for name in shipped_scenarios():
        scenario = load_scenario(name)
        objects = [o for o in scenario.objects if o.class_name != "wall"]
        colours = [scenario.rgb(o) for o in objects]
        assert len(set(colours)) == len(colours), name


def test_load_by_path(tmp_path: Path) -> None:
    scenario = load_scenario(_write(tmp_path, SMALL_SCENE))
    assert [o.name for o in scenario.objects] == ["wall", "box_a", "box_b"]
    assert scenario.robot.radius == 0.25
    assert scenario.events[0].duration == 1.0
    assert scenario.rgb(scenario.objects[0]) == (0.80, 0.80, 0.78)  # the class default


def test_bad_size_names_the_field(tmp_path: Path) -> None:
    err = _error(
        tmp_path,
        SMALL_SCENE.replace(
            "size = [0.4, 0.4, 0.5]\nposition = [1.0, -1.0]",
            "size = [0.4, -0.4, 0.5]\nposition = [1.0, -1.0]",
        ),
    )
    assert any(p.startswith("objects[2].size[1]:") for p in err.problems), err.problems


def test_wrong_arity_names_the_field(tmp_path: Path) -> None:
    err = _error(tmp_path, SMALL_SCENE.replace("start = [0.0, 0.0, 0.0]", "start = [0.0, 0.0]"))
    assert err.problems == ["robot.start[2]: Field required"]


def test_unknown_class_names_the_field(tmp_path: Path) -> None:
    err = _error(tmp_path, SMALL_SCENE.replace('class = "chair"', 'class = "sofa"'))
    assert len(err.problems) == 1
    assert err.problems[0].startswith("objects[2].class:")
    assert "'sofa'" in err.problems[0]


def test_event_naming_an_unknown_object(tmp_path: Path) -> None:
    err = _error(tmp_path, SMALL_SCENE.replace('object = "box_a"', 'object = "box_c"'))
    assert err.problems == [
        "events[0].object: no object named 'box_c' (objects: wall, box_a, box_b)"
    ]


def test_duplicate_names(tmp_path: Path) -> None:
    err = _error(tmp_path, SMALL_SCENE.replace('name = "box_b"', 'name = "box_a"'))
    assert err.problems == ["objects[2].name: duplicate 'box_a' (objects[1])"]


def test_overlapping_moves_of_one_object(tmp_path: Path) -> None:
    second = '\n[[events]]\ntime = 1.5\nobject = "box_a"\nmove_to = [1.0, 0.5]\n'
    err = _error(tmp_path, SMALL_SCENE + second)
    assert len(err.problems) == 1
    assert err.problems[0].startswith("events[1].time:")


def test_colour_out_of_range_and_unknown_field(tmp_path: Path) -> None:
    text = SMALL_SCENE.replace('class = "cart"', 'class = "cart"\ncolor = [255, 0, 0]\nmass = 3.0')
    err = _error(tmp_path, text)
    assert any(p.startswith("objects[1].color[0]:") for p in err.problems), err.problems
    assert any(p.startswith("objects[1].mass:") for p in err.problems), err.problems


def test_missing_section_invalid_toml_and_missing_file(tmp_path: Path) -> None:
    err = _error(tmp_path, SMALL_SCENE.replace("[goal]\nposition = [2.0, 0.0]\n", ""))
    assert err.problems == ["goal: Field required"]
    err = _error(tmp_path, SMALL_SCENE + "\n[robot\n")
    assert err.problems[0].startswith("not valid TOML")
    with pytest.raises(ScenarioError, match=r"no such file.*corridor"):
        load_scenario("no_such_scene")


def test_a_scenario_carries_settings_defaults_and_its_class_table(tmp_path: Path) -> None:
    (tmp_path / "office.toml").write_text(
        '[classes.sofa]\nstationarity = "static"\ncolor = [0.55, 0.35, 0.25]\n'
    )
    text = SMALL_SCENE.replace('class = "chair"', 'class = "sofa"') + (
        '[settings]\nclasses = "office.toml"\n'
        "[settings.controller]\ngamma_bar = 0.03\n"
        "[settings.perception.color]\nmax_chroma_distance = 0.08\n"
    )
    scenario = load_scenario(_write(tmp_path, text))
    assert scenario.classes.path == (tmp_path / "office.toml").resolve()
    assert scenario.classes.stationarity("sofa") == 1
    assert scenario.rgb(scenario.objects[2]) == (0.55, 0.35, 0.25)  # the user's default
    sets = scenario.service_settings()
    assert sets["controller"] == {"gamma_bar": 0.03}
    assert sets["perception"] == {
        "color.max_chroma_distance": 0.08,
        "classes": str((tmp_path / "office.toml").resolve()),
    }
    assert sets["simulator"] == {"classes": str((tmp_path / "office.toml").resolve())}
    assert sets["dashboard"] == sets["simulator"]  # its "Load scenario" checks against it
    assert sets["mapper"] == sets["cbf"] == {}
    # the world renders the user class, with its stationarity in the truth
    with SimWorld(scenario, SimulatorSettings(camera=CameraSettings(width=64, height=48))) as w:
        sofa = next(o for o in w.truth().objects if o.name == "box_b")
        assert sofa.stationarity == 1


def test_an_unknown_class_names_the_class_table_file(tmp_path: Path) -> None:
    (tmp_path / "office.toml").write_text(
        '[classes.sofa]\nstationarity = "static"\ncolor = [0.55, 0.35, 0.25]\n'
    )
    text = (
        SMALL_SCENE.replace('class = "chair"', 'class = "lamp"')
        + '[settings]\nclasses = "office.toml"\n'
    )
    err = _error(tmp_path, text)
    assert err.problems[0].startswith(
        f"objects[2].class: unknown object class 'lamp' in class table {tmp_path / 'office.toml'}"
    )
    # without a table the shipped one is named
    err = _error(tmp_path, SMALL_SCENE.replace('class = "chair"', 'class = "lamp"'))
    assert "'lamp' in the shipped class table" in err.problems[0]
    # a bad table file is the scenario's error, naming both
    (tmp_path / "office.toml").write_text("[classes.sofa]\nstationarity = 2\ncolor = [1, 1, 1]\n")
    err = _error(tmp_path, SMALL_SCENE + '[settings]\nclasses = "office.toml"\n')
    assert err.problems[0].startswith("settings.classes: class table ")
    assert "classes.sofa.stationarity" in err.problems[0]


def test_bad_settings_tables_are_refused(tmp_path: Path) -> None:
    err = _error(tmp_path, SMALL_SCENE + "[settings.navigator]\nspeed = 1\n")
    assert err.problems[0].startswith("settings.navigator: Extra inputs are not permitted")
    err = _error(tmp_path, SMALL_SCENE + '[settings.simulator]\nscenario = "corridor"\n')
    assert err.problems[0].startswith("settings.simulator: scenario: a scenario cannot name")
    err = _error(tmp_path, SMALL_SCENE + "[settings]\nclasses = 3\n")
    assert err.problems[0].startswith("settings.classes:")


def test_narrow_gap_carries_the_papers_gamma_bar() -> None:
    assert load_scenario("narrow_gap").service_settings()["controller"] == {"gamma_bar": 0.03}
    for name in ("corridor", "scene_change"):
        assert load_scenario(name).service_settings()["controller"] == {}
