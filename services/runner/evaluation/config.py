"""Typed settings of an evaluation, the paper's three controllers, the noise presets."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from services.foundation.constraints import GammaBar
from services.runner.config import (
    EPISODE_MODELS,
    ControllerKind,
    MapMode,
    PlannerMode,
    check_sets,
    refuse_owned,
)
from services.runtime import ServiceSets, SettingsError
from services.scenes import FAMILIES

CONTROLLERS: dict[str, tuple[MapMode, ControllerKind]] = {
    "object-aware": ("semantic", "cbf"),
    "naive": ("geometric", "cbf"),
    "classic": ("geometric", "state"),
}
"""The paper's controllers: name -> (``--map``, ``--controller``), with the global planner
(as ``semnav run`` runs them)."""

LOCAL_SUFFIX = "-local"
"""A controller name ending in this runs with ``--planner off`` (the paper's local-only
setting), e.g. ``object-aware-local``: paired with ``object-aware`` on the same scenes it
gives the planner's effect (McNemar, paired clearances)."""

ALL_CONTROLLERS: tuple[str, ...] = (*CONTROLLERS, *(c + LOCAL_SUFFIX for c in CONTROLLERS))
"""Every name ``--controllers`` takes."""


def controller_settings(name: str) -> tuple[MapMode, ControllerKind, PlannerMode]:
    """(``--map``, ``--controller``, ``--planner``) of a controller name."""
    base = name.removesuffix(LOCAL_SUFFIX)
    m, c = CONTROLLERS[base]
    return m, c, "off" if name.endswith(LOCAL_SUFFIX) else "on"


EVALUATION_OWNED: dict[tuple[str, str], str] = {
    ("controller", "gamma_bar"): "--gamma",
    ("controller", "controller"): "--controllers",
    ("cbf", "mode"): "--controllers",
    ("controller", "follow_path"): "--controllers (NAME-local runs without the planner)",
    ("simulator", "seed"): "--seed",
    ("simulator", "max_time"): "--time-limit-factor",
    ("simulator", "clock"): "the evaluation (its episodes run in lockstep)",
    ("controller", "clock"): "the evaluation (its episodes run in lockstep)",
    ("simulator", "scenario"): "the evaluation's scene draws (--families, --scenes-per-family)",
    ("simulator", "start_paused"): "the evaluation, which starts each episode's clock",
    ("mapper", "snapshot_path"): "the evaluation (each episode's map is in its folder)",
    ("mapper", "scenario"): "the evaluation, from each episode's scene",
    ("mapper", "resume_from"): "the evaluation (every episode starts with an empty map)",
}
"""Service settings an evaluation sets for every episode, with the option that does: an
evaluation's ``set`` of one is refused (the episodes' rows would name other settings than
their stacks ran)."""

NOISE_FILE = Path(__file__).resolve().parents[3] / "compose" / "noise.toml"
"""The presets of ``--noise`` (``compose/noise.toml``)."""

PresetSets = dict[str, dict[str, Any]]
"""service -> {dotted key: value}"""


def noise_presets(path: Path = NOISE_FILE) -> dict[str, PresetSets]:
    """Every preset of the noise file, each checked against the settings it sets.

    Raises:
        SettingsError: unreadable file, a service without a settings model here, or a key
            or value its model refuses (named).
    """
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SettingsError(f"noise presets {path}: {exc}") from None
    out: dict[str, PresetSets] = {}
    for name, services in data.items():
        if not isinstance(services, dict):
            raise SettingsError(f"noise presets {path}: [{name}] must be a table")
        for svc, values in services.items():
            if svc not in EPISODE_MODELS or not isinstance(values, dict):
                raise SettingsError(
                    f"noise presets {path}: [{name}].{svc}: not a table of "
                    f"one of {', '.join(EPISODE_MODELS)}"
                )
            nested: dict[str, Any] = {}
            for key, value in values.items():
                node = nested
                *parents, leaf = key.split(".")
                for p in parents:
                    node = node.setdefault(p, {})
                node[leaf] = value
            try:
                EPISODE_MODELS[svc].model_validate(nested, strict=True)
            except ValidationError as exc:
                first = exc.errors()[0]
                where = ".".join(str(p) for p in first["loc"])
                raise SettingsError(
                    f"noise presets {path}: [{name}].{svc}.{where}: {first['msg']}"
                ) from None
        out[name] = {svc: dict(v) for svc, v in services.items()}
    return out


def noise_sets(name: str, path: Path = NOISE_FILE) -> PresetSets:
    """The per-service settings of preset ``name``; refuses an unknown one by name."""
    presets = noise_presets(path)
    if name not in presets:
        raise SettingsError(
            f"unknown noise preset {name!r} (presets in {path.name}: {', '.join(presets)})"
        )
    return presets[name]


def _csv_list(value: Any, known: tuple[str, ...] | list[str], what: str) -> list[str]:
    items = [v.strip() for v in value.split(",")] if isinstance(value, str) else list(value)
    if not items or any(not v for v in items):
        raise ValueError(f"empty {what} in {value!r}")
    bad = [v for v in items if v not in known]
    if bad:
        raise ValueError(f"unknown {what} {', '.join(map(repr, bad))} (known: {', '.join(known)})")
    if len(set(items)) != len(items):
        raise ValueError(f"a {what} is listed twice in {value!r}")
    return items


class EvaluationSettings(BaseModel):
    """What ``semnav evaluate`` takes."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    families: list[str] = Field(default_factory=lambda: list(FAMILIES))
    scenes_per_family: int = Field(2, ge=1, le=10_000)
    seed: int = Field(0, ge=0)
    """seeds the scenes and every episode's noise"""
    controllers: list[str] = Field(default_factory=lambda: list(CONTROLLERS))
    noise: list[str] = Field(default_factory=lambda: ["nominal", "high"])
    gamma: GammaBar = 0.03
    """gamma_bar of every controller (the paper's real-world value)"""
    workers: int = Field(1, ge=1, le=512)
    """Dask worker processes (LocalCluster)"""
    scheduler: str | None = None
    """tcp://HOST:PORT of an existing Dask scheduler; None = a LocalCluster on 127.0.0.1"""
    out: Path = Path("runs/evaluation")
    resume: bool = False
    time_limit_factor: float = Field(4.0, ge=1.0, le=100.0)
    """an episode's time limit, in multiples of the shortest path's time"""
    time_limit_min: float = Field(20.0, gt=0.0, le=3600.0)
    """s, at least"""
    nominal_speed: float = Field(0.5, gt=0.0, le=5.0)
    """m/s of the optimal time"""
    batch_size: int = Field(0, ge=0, le=10_000)
    """episodes per Dask task (0 = split evenly, at least 2 tasks per worker)"""
    retries: int = Field(2, ge=0, le=20)
    """Dask retries of a task whose worker was lost"""
    dashboard: bool = False
    """the Dask dashboard on 127.0.0.1"""
    record: Literal["none", "failures", "all"] = "none"
    """write each episode's run.mcap (the wire, docs/recording.md): for the failed episodes only, or
    for all"""
    figures: Literal["failures", "all"] = "failures"
    """draw each episode's top_down.png: for the episodes that did not reach their goal only,
    or for all (drawing is most of an episode's bookkeeping; ``command`` redraws one)"""
    fresh_stacks: bool = False
    """start a stack for every episode instead of resetting one per task over the wire (same
    results, slower; for comparison)"""
    set: ServiceSets = Field(default_factory=dict)
    """per-service settings of every episode (``--set SERVICE.KEY=VALUE``), over the noise
    preset's and the evaluation's own waits; checked against each service's settings model"""

    @field_validator("families", mode="before")
    @classmethod
    def _families(cls, v: Any) -> list[str]:
        return _csv_list(v, FAMILIES, "family")

    @field_validator("controllers", mode="before")
    @classmethod
    def _controllers(cls, v: Any) -> list[str]:
        return _csv_list(v, list(ALL_CONTROLLERS), "controller")

    @field_validator("noise", mode="before")
    @classmethod
    def _noise(cls, v: Any) -> list[str]:
        return _csv_list(v, list(noise_presets()), "noise preset")

    @field_validator("set")
    @classmethod
    def _sets(cls, v: ServiceSets) -> ServiceSets:
        refuse_owned(v, EVALUATION_OWNED)
        return check_sets(v)

    @field_validator("scheduler")
    @classmethod
    def _scheduler(cls, v: str | None) -> str | None:
        if v is not None and not re.fullmatch(r"(tcp|tls)://[^\s/:]+:\d{1,5}", v):
            raise ValueError(f"expected tcp://HOST:PORT or tls://HOST:PORT, got {v!r}")
        return v
