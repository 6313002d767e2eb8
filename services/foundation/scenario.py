"""Scenario files: a TOML description of one indoor scene, validated into pydantic models.

Format (docs/architecture.md, "Scenarios"); units are SI, poses in the world frame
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

    [settings]                  # optional: this scene's settings defaults
    classes = "my_classes.toml" # a class table file (schemas/classes.py), relative to here

    [settings.controller]       # per service, as its --set keys (nested tables allowed)
    gamma_bar = 0.03

Walls are objects of class ``wall``. Colours are floats in [0, 1] (not 0-255). Object
classes must be in the class table in use: the shipped one, or the file that
``settings.classes`` (or the caller, e.g. ``semnav run --classes``) names.

Settings defaults: ``semnav run`` and ``semnav up --scenario`` pass a scenario's
``[settings.<service>]`` values to the service, above the service's own defaults (and the
stack file's ``set``) and below anything given on the command line.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from schemas.classes import (
    SHIPPED,
    ClassTable,
    ClassTableError,
    Colour,
    UnknownClassError,
    load_class_table,
)
from services.foundation.constraints import Finite, NonNegative, Positive
from services.foundation.errors import ScenarioError
from services.foundation.registry import SERVICES

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "compose" / "scenarios"
"""Where shipped scenarios live: ``<repo>/compose/scenarios/<name>.toml``."""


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
    color: Colour | None = Field(
        None, description="[r, g, b] in [0, 1]; None = the class's default colour"
    )

    @field_validator("class_name")
    @classmethod
    def _known_class(cls, value: str, info: ValidationInfo) -> str:
        table = _table(info)
        if value not in table:
            raise ValueError(str(UnknownClassError(value, table)))
        return value


class EventSpec(_Strict):
    """A scripted push: ``object`` moves from its pose at ``time`` to ``move_to``."""

    time: NonNegative = Field(description="start of the move, s")
    object: str = Field(min_length=1, description="name of the object to move")
    move_to: tuple[Finite, Finite] = Field(description="new footprint centre [x, y], m")
    heading: Finite | None = Field(None, description="new yaw, rad (None = keep)")
    duration: NonNegative = Field(1.0, description="s; linear interpolation, 0 = jump")


Setting = str | int | float | bool | list[Any]


def _table(info: ValidationInfo) -> ClassTable:
    ctx = info.context
    table = ctx.get("classes") if isinstance(ctx, dict) else None
    return table if isinstance(table, ClassTable) else SHIPPED


def _flatten(prefix: str, value: Any, out: dict[str, Setting]) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    else:
        out[prefix] = value


class ScenarioSettings(_Strict):
    """``[settings]``: a scene's settings defaults (module docstring)."""

    classes: str | None = Field(
        None, min_length=1, description="class table file, relative to the scenario file"
    )
    simulator: dict[str, Any] = Field(default_factory=dict)
    perception: dict[str, Any] = Field(default_factory=dict)
    mapper: dict[str, Any] = Field(default_factory=dict)
    cbf: dict[str, Any] = Field(default_factory=dict)
    planner: dict[str, Any] = Field(default_factory=dict)
    controller: dict[str, Any] = Field(default_factory=dict)
    dashboard: dict[str, Any] = Field(default_factory=dict)

    @field_validator("simulator")
    @classmethod
    def _not_the_world(cls, value: dict[str, Any]) -> dict[str, Any]:
        if "scenario" in value:
            raise ValueError("scenario: a scenario cannot name another scenario")
        return value

    def service(self, name: str) -> dict[str, Setting]:
        """The dotted-key defaults of one service (nested tables flattened)."""
        out: dict[str, Setting] = {}
        _flatten("", getattr(self, name), out)
        return out


class Scenario(_Strict):
    """A whole scene: robot, goal, objects and scripted events."""

    name: str = Field(min_length=1, max_length=64)
    robot: RobotSpec
    goal: GoalSpec
    objects: list[ObjectSpec] = Field(min_length=1)
    events: list[EventSpec] = Field(default_factory=list)
    settings: ScenarioSettings = Field(default_factory=ScenarioSettings)
    _classes: ClassTable = PrivateAttr(default=SHIPPED)

    @property
    def classes(self) -> ClassTable:
        """The class table the objects were validated against."""
        return self._classes

    def rgb(self, obj: ObjectSpec) -> tuple[float, float, float]:
        """The colour to render ``obj``: its own or its class's default."""
        return obj.color if obj.color is not None else self._classes.default_color(obj.class_name)

    def service_settings(self) -> dict[str, dict[str, Setting]]:
        """Per-service settings this scene implies, as dotted ``--set`` keys.

        Per-service settings this scene implies, as dotted ``--set`` keys: its
        ``[settings.<service>]`` defaults; the class table file (absolute) for the
        services that read classes (simulator, perception, and the dashboard, which checks
        a scenario to load against it), when it is not the shipped one; and perception's
        ``color.table`` with every custom object colour of the scene (the colour
        segmenter's references come from the user's data, never from code).
        """
        out = {svc: self.settings.service(svc) for svc in SERVICES}
        if self._classes.path is not None:
            for svc in ("simulator", "perception", "dashboard"):
                out[svc]["classes"] = str(self._classes.path)
        rows: list[dict[str, Any]] = []
        for obj in self.objects:
            if obj.color is None:
                continue
            row = {"color": list(obj.color), "class_name": obj.class_name}
            if row not in rows:
                rows.append(row)
        if rows and "color.table" not in out["perception"]:
            out["perception"]["color.table"] = rows
        return out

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


def parse_scenario(
    data: dict[str, Any],
    source: str = "<scenario>",
    classes: ClassTable | None = None,
    base_dir: Path | None = None,
) -> Scenario:
    """Validate an already-parsed TOML table; raises :class:`ScenarioError` naming the field.

    ``classes``: the class table to check the objects against; None = the file its
    ``settings.classes`` names (relative to ``base_dir``), else the shipped table.
    """
    if classes is None:
        raw = data.get("settings", {})
        ref = raw.get("classes") if isinstance(raw, dict) else None
        classes = SHIPPED
        if isinstance(ref, str) and ref:
            path = Path(ref) if base_dir is None else base_dir / ref
            try:
                classes = load_class_table(path)
            except ClassTableError as err:
                raise ScenarioError(source, [f"settings.classes: {err}"]) from None
    try:
        scenario = Scenario.model_validate(data, context={"classes": classes})
    except ValidationError as err:
        raise ScenarioError(source, _format_errors(err)) from None
    scenario._classes = classes
    return scenario


def load_scenario(name_or_path: str | Path, classes: ClassTable | None = None) -> Scenario:
    """Load a scenario by shipped name (``compose/scenarios/<name>.toml``) or by path.

    ``classes``: the class table in use (a service's ``classes`` setting); None = the one
    the scenario's ``settings.classes`` names, else the shipped table.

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
    return parse_scenario(data, str(path), classes, path.parent)
