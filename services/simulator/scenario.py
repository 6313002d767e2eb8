"""Scenario files: a TOML description of one indoor scene, validated into pydantic models.

Format (see ARCHITECTURE.md, "Scenarios"); units are SI, poses in the world frame
(x, y in metres, angles in radians counter-clockwise from +x)::

    name = "corridor"

    [robot]
    start = [0.0, 0.0, 0.0]     # x, y, theta
    radius = 0.25               # m (a 0.5 m diameter disk)

    [goal]
    position = [8.0, 0.0]       # x, y
    heading = 0.0               # optional, rad
    tolerance = 0.2             # m; heading_tolerance (rad) applies when heading is given

    [[objects]]
    name = "drawer"
    class = "drawer_static"     # a class of schemas.classes.CLASS_TABLE
    size = [0.5, 0.5, 0.75]     # sx, sy, sz in the box's own frame, m
    position = [4.0, 1.0]       # footprint centre; the box stands on the floor
    heading = 0.0               # yaw, rad
    color = [0.2, 0.4, 0.85]    # r, g, b in [0, 1]; optional (class default)

    [[events]]
    time = 6.0                  # s, when the push starts
    object = "drawer"
    move_to = [4.0, 0.5]        # new footprint centre
    heading = 0.0               # optional new yaw (else kept)
    duration = 1.0              # s, linear interpolation from the pose at `time`

Walls are objects of class ``wall``. Colours are floats in [0, 1] (not 0-255).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from schemas.classes import CLASS_TABLE, UnknownClassError, default_color
from services.simulator.errors import ScenarioError

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "compose" / "scenarios"
"""Where shipped scenarios live: ``<repo>/compose/scenarios/<name>.toml``."""

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
Unit = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


class RobotSpec(_Strict):
    """The robot's start pose and footprint."""

    start: tuple[Finite, Finite, Finite] = Field(description="[x, y, theta]: m, m, rad")
    radius: Positive = Field(0.25, description="footprint disk radius, m")


class GoalSpec(_Strict):
    """Where the robot should go; reaching it ends the scenario."""

    position: tuple[Finite, Finite] = Field(description="[x, y], m")
    heading: Finite | None = Field(None, description="required final yaw, rad (optional)")
    tolerance: Positive = Field(0.2, description="position tolerance, m")
    heading_tolerance: Positive = Field(0.2, description="yaw tolerance when heading is set, rad")


class ObjectSpec(_Strict):
    """One box-shaped object standing on the floor."""

    name: str = Field(min_length=1, max_length=64, description="unique within the scenario")
    class_name: str = Field(alias="class", description="a class of the class table")
    size: tuple[Positive, Positive, Positive] = Field(description="[sx, sy, sz], m")
    position: tuple[Finite, Finite] = Field(description="footprint centre [x, y], m")
    heading: Finite = Field(0.0, description="yaw, rad")
    color: tuple[Unit, Unit, Unit] | None = Field(
        None, description="[r, g, b] in [0, 1]; None = the class's default colour"
    )

    @field_validator("class_name")
    @classmethod
    def _known_class(cls, value: str) -> str:
        if value not in CLASS_TABLE:
            raise ValueError(str(UnknownClassError(value)))
        return value

    @property
    def rgb(self) -> tuple[float, float, float]:
        """The colour to render: the given one or the class default."""
        return self.color if self.color is not None else default_color(self.class_name)


class EventSpec(_Strict):
    """A scripted push: ``object`` moves from its pose at ``time`` to ``move_to``."""

    time: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = Field(
        description="start of the move, s"
    )
    object: str = Field(min_length=1, description="name of the object to move")
    move_to: tuple[Finite, Finite] = Field(description="new footprint centre [x, y], m")
    heading: Finite | None = Field(None, description="new yaw, rad (None = keep)")
    duration: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = Field(
        1.0, description="s; linear interpolation, 0 = jump"
    )


class Scenario(_Strict):
    """A whole scene: robot, goal, objects and scripted events."""

    name: str = Field(min_length=1, max_length=64)
    robot: RobotSpec
    goal: GoalSpec
    objects: list[ObjectSpec] = Field(min_length=1)
    events: list[EventSpec] = Field(default_factory=list)

    @model_validator(mode="after")
    def _cross_references(self) -> Scenario:
        problems: list[str] = []
        seen: dict[str, int] = {}
        for i, obj in enumerate(self.objects):
            if obj.name in seen:
                first = seen[obj.name]
                problems.append(f"objects[{i}].name: duplicate {obj.name!r} (objects[{first}])")
            else:
                seen[obj.name] = i
        last_end: dict[str, tuple[int, float]] = {}
        for j in sorted(range(len(self.events)), key=lambda k: self.events[k].time):
            ev = self.events[j]
            if ev.object not in seen:
                problems.append(
                    f"events[{j}].object: no object named {ev.object!r} "
                    f"(objects: {', '.join(seen)})"
                )
                continue
            if ev.object in last_end and ev.time < last_end[ev.object][1]:
                k = last_end[ev.object][0]
                problems.append(
                    f"events[{j}].time: {ev.time} s starts before events[{k}] "
                    f"(same object {ev.object!r}) ends at {last_end[ev.object][1]} s"
                )
            last_end[ev.object] = (j, ev.time + ev.duration)
        if problems:
            raise ValueError("\n  ".join(problems))
        return self

    def object_index(self, name: str) -> int:
        """Index (= instance id) of the object called ``name``."""
        for i, obj in enumerate(self.objects):
            if obj.name == name:
                return i
        raise KeyError(name)


def _format_errors(err: ValidationError) -> list[str]:
    out: list[str] = []
    for e in err.errors():
        path = ""
        for part in e["loc"]:
            path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
        msg = str(e["msg"]).removeprefix("Value error, ")
        out.append(f"{path}: {msg}" if path else msg)
    return out


def scenario_path(name_or_path: str | Path) -> Path:
    """Resolve a shipped scenario name (``"corridor"``) or any path to a TOML file."""
    text = str(name_or_path)
    if isinstance(name_or_path, Path) or text.endswith(".toml") or "/" in text or "\\" in text:
        return Path(name_or_path)
    return SCENARIO_DIR / f"{text}.toml"


def shipped_scenarios() -> list[str]:
    """Names of the scenarios shipped in ``compose/scenarios/``."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def parse_scenario(data: dict[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate an already-parsed TOML table; raises :class:`ScenarioError` naming the field."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(source, _format_errors(err)) from None


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by shipped name (``compose/scenarios/<name>.toml``) or by path.

    Raises:
        ScenarioError: the file is missing, is not valid TOML, or fails validation; the
            message names the file and every offending field (e.g. ``objects[2].size``).
    """
    path = scenario_path(name_or_path)
    if not path.is_file():
        hint = f" (shipped: {', '.join(shipped_scenarios())})"
        raise ScenarioError(str(path), [f"no such file{hint}"])
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ScenarioError(str(path), [f"not valid TOML: {err}"]) from None
    return parse_scenario(data, str(path))
