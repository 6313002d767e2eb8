"""Episodes: the plan of an evaluation, running one, and its row of episodes.csv.

An episode is (scene, controller, noise preset, seed); its row is computed only from the
files the run wrote (``run.json``, ``trajectory.csv``) and the scene file, so that it
does not depend on the worker, the order or the machine, and a test can recompute it.
"""

from __future__ import annotations

import csv
import json
import math
import shlex
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from schemas.classes import stationarity
from services.foundation.scenario import Scenario, load_scenario
from services.runner.config import RunSettings
from services.runner.evaluation.config import (
    EvaluationSettings,
    controller_settings,
    noise_sets,
)
from services.runtime import ServiceSets, toml_value
from services.scenes import Box, Event, Scene, shortest_path_length

STUCK_WINDOW = 10.0
"""s of simulation time over which a robot that moved less than STUCK_DISTANCE is stuck"""
STUCK_DISTANCE = 0.25
"""m of net displacement"""

PATH_MEASURES = (
    "time_to_goal",
    "path_length",
    "path_efficiency",
    "min_clearance_static",
    "min_clearance_dynamic",
    "min_clearance_wall",
)
"""Columns of what an episode's path measured (empty where it has no value)."""
FALLBACK_STEPS = ("slack_steps", "fallback_steps", "recover_steps", "stale_steps")
"""Columns counting the steps the controller spent in each of its fallbacks."""
COLUMNS = (
    "episode",
    "scene",
    "family",
    "controller",
    "noise",
    "seed",
    "end_reason",
    "reached_goal",
    "collisions",
    *PATH_MEASURES,
    *FALLBACK_STEPS,
    "steps",
    "score",
    "shortest_path",
    "optimal_time",
    "time_limit",
    "sim_time",
    "stuck_time",
    "final_distance_to_goal",
    "runner_end_reason",
    "error",
    "wall_time",
    "run_wall_time",
    "overhead",
    "worker",
    "command",
)
"""Columns of episodes.csv, in order."""
WALL_COLUMNS = ("wall_time", "run_wall_time", "overhead", "worker")
"""Columns that depend on the machine and its load (everything else is the episode's)."""
END_REASONS = ("goal_reached", "collision", "timeout", "stuck", "error")
PATIENT_LOCKSTEP: dict[str, dict[str, str | int | float | bool]] = {
    "simulator": {"lockstep_timeout": 30.0},
    "controller": {
        "grid_wait": 30.0,
        "path_wait": 30.0,
        "pose_timeout": 30.0,
        "grid_timeout": 60.0,
    },
}
"""Wall-time waits of an episode, s: the defaults (the simulator waits 2 s for a command,
the controller 1 s for a frame's grid and then 0.5 s for its path, 0.5 s for a pose
before its timer sends a zero command, a grid older than 3 s is stale) turn a stage
slowed by a loaded machine into a zero step or an extra command, so the record would
depend on the load; with these it depends on the episode only (a dead stage still ends
it: the run's wall_timeout)."""


@dataclass(frozen=True)
class Episode:
    """One (scene, controller, noise, seed); paths are strings (it travels to workers)."""

    episode: str
    scene: str
    scene_file: str
    family: str
    controller: str
    noise: str
    seed: int
    gamma: float
    time_limit: float
    shortest_path: float
    optimal_time: float
    out: str
    """the episode's folder"""
    record: str = "none"
    """``none``, ``failures`` (keep run.mcap only if the episode failed) or ``all``"""
    figures: str = "failures"
    """``failures`` (draw top_down.png only if the episode failed) or ``all``"""
    sets: ServiceSets = field(default_factory=dict)
    """the evaluation's ``set``: per-service settings over the noise preset's and
    :data:`PATIENT_LOCKSTEP`"""

    def identity(self) -> dict[str, Any]:
        """The columns that name the episode (the first of its row)."""
        return {
            "episode": self.episode,
            "scene": self.scene,
            "family": self.family,
            "controller": self.controller,
            "noise": self.noise,
            "seed": self.seed,
        }

    def run_settings(self) -> RunSettings:
        """The RunSettings of this episode's run (controller, noise preset, scene, seed)."""
        m, c, planner = controller_settings(self.controller)
        sets = noise_sets(self.noise)
        for extra in (PATIENT_LOCKSTEP, self.sets):
            for svc, values in extra.items():
                sets.setdefault(svc, {}).update(values)
        return RunSettings(
            scenario=self.scene_file,
            map=m,
            controller=c,
            gamma=self.gamma,
            planner=planner,
            seed=self.seed,
            max_time=self.time_limit,
            out=Path(self.out),
            set=sets,
            record=self.record != "none",
            figures="failures" if self.figures == "failures" else "top_down",
            wall_timeout=max(300.0, 20.0 * self.time_limit),
        )

    def command(self) -> str:
        """The ``semnav run`` line that reproduces this episode alone."""
        m, c, planner = controller_settings(self.controller)
        sets = [
            a
            for extra in (PATIENT_LOCKSTEP, self.sets)
            for svc, values in extra.items()
            for k, v in values.items()
            for a in ("--set", f"{svc}.{k}={toml_value(v)}")
        ]
        return shlex.join(
            [
                "semnav",
                "run",
                self.scene_file,
                "--map",
                m,
                "--controller",
                c,
                "--planner",
                planner,
                "--gamma",
                repr(self.gamma),
                "--noise",
                self.noise,
                "--seed",
                str(self.seed),
                "--max-time",
                repr(self.time_limit),
                *sets,
                "--out",
                self.out,
            ]
        )


def scene_of(sc: Scenario) -> Scene:
    """The scenes module's plain data of a loaded scenario (for its shortest path)."""
    objs = [Box(o.name, o.class_name, o.size, o.position, o.heading, o.color) for o in sc.objects]
    evs = [Event(e.time, e.object, e.move_to, e.duration) for e in sc.events]
    return Scene(
        sc.name, sc.robot.start, sc.goal.position, objs, evs, sc.robot.radius, sc.goal.tolerance
    )


def plan(settings: EvaluationSettings, scene_files: dict[str, list[Path]]) -> list[Episode]:
    """Every episode, in a fixed order: family, scene, controller, noise."""
    episodes: list[Episode] = []
    for family in settings.families:
        for path in scene_files[family]:
            sc = load_scenario(path)
            sp = shortest_path_length(scene_of(sc))
            if sp is None:
                raise ValueError(f"{path}: no feasible path (not a generated scene?)")
            t_opt = sp / settings.nominal_speed
            limit = round(max(settings.time_limit_min, settings.time_limit_factor * t_opt), 1)
            for controller in settings.controllers:
                for noise in settings.noise:
                    name = f"{sc.name}-{controller}-{noise}-s{settings.seed}"
                    episodes.append(
                        Episode(
                            episode=name,
                            scene=sc.name,
                            scene_file=str(path.resolve()),
                            family=family,
                            controller=controller,
                            noise=noise,
                            seed=settings.seed,
                            gamma=settings.gamma,
                            time_limit=limit,
                            shortest_path=round(sp, 4),
                            optimal_time=round(t_opt, 3),
                            out=str((settings.out / "episodes" / name).resolve()),
                            record=settings.record,
                            figures=settings.figures,
                            sets=settings.set,
                        )
                    )
    return episodes


def read_trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(t (K,), xy (K, 2)) of trajectory.csv's true path."""
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    t = np.array([float(r["time"]) for r in rows])
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows]).reshape(-1, 2)
    return t, xy


def stuck_time(
    t: np.ndarray, xy: np.ndarray, window: float = STUCK_WINDOW, distance: float = STUCK_DISTANCE
) -> float | None:
    """First time (s) the robot had moved less than ``distance`` m in ``window`` s.

    First time (s) at which the robot had moved less than ``distance`` m (net) over the
    last ``window`` s; None if it never did. The runner's own ``stuck`` end (when it has
    one) ends the episode there; this is the same rule applied to a finished record.
    """
    if t.size < 2 or t[-1] - t[0] < window:
        return None
    j = 0
    for i in range(t.size):
        if t[i] - t[0] < window - 1e-9:
            continue
        while t[i] - t[j + 1] >= window - 1e-9:
            j += 1
        if float(np.linalg.norm(xy[i] - xy[j])) < distance:
            return float(t[i])
    return None


def _fmt(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.4f}"
    if isinstance(v, bool):
        return int(v)
    return v


def episode_row(ep: Episode) -> dict[str, Any]:
    """The row of ``ep`` from its folder's run.json and trajectory.csv (pure on files)."""
    out = Path(ep.out)
    result = json.loads((out / "run.json").read_text())
    t, xy = read_trajectory(out / "trajectory.csv")
    sc = load_scenario(ep.scene_file)
    runner_end = str(result["end_reason"])
    stuck: float | None = None
    if runner_end in ("goal_reached", "collision", "timeout", "stuck"):
        end = runner_end
        if runner_end == "timeout":
            stuck = stuck_time(t, xy)
            if stuck is not None:
                end = "stuck"
        elif runner_end == "stuck":
            stuck = float(result.get("sim_time", t[-1] if t.size else 0.0))
    else:  # e.g. wall_timeout: the stack stopped stepping
        end = "error"
    clear: dict[str, float] = {"static": math.inf, "dynamic": math.inf, "wall": math.inf}
    for o in sc.objects:
        d = result["min_clearance"].get(o.name)
        if d is None:
            continue
        kind = (
            "wall"
            if o.class_name == "wall"
            else ("static" if stationarity(o.class_name) == 1 else "dynamic")
        )
        clear[kind] = min(clear[kind], float(d))
    qp = result.get("qp_status", {})
    reached = bool(result["reached_goal"])
    ttg = result["time_to_goal"]
    length = float(result["path_length"])
    score = 0.0
    if reached and ttg is not None:
        score = ep.optimal_time / min(max(ttg, 2 * ep.optimal_time), 8 * ep.optimal_time)
    return {
        **ep.identity(),
        "end_reason": end,
        "reached_goal": reached,
        "collisions": int(result["collisions"]),
        "time_to_goal": ttg,
        "path_length": length,
        "path_efficiency": (ep.shortest_path / length) if reached and length > 0 else None,
        "min_clearance_static": None if math.isinf(clear["static"]) else clear["static"],
        "min_clearance_dynamic": None if math.isinf(clear["dynamic"]) else clear["dynamic"],
        "min_clearance_wall": None if math.isinf(clear["wall"]) else clear["wall"],
        "slack_steps": int(qp.get("slack", 0)),
        "fallback_steps": int(qp.get("fallback", 0)),
        "recover_steps": int(qp.get("recover", 0)),  # h < 0 at the pose: backing out
        "stale_steps": int(qp.get("stale_input", 0)),
        "steps": int(sum(qp.values())),
        "score": score,
        "shortest_path": ep.shortest_path,
        "optimal_time": ep.optimal_time,
        "time_limit": ep.time_limit,
        "sim_time": float(result["sim_time"]),
        "stuck_time": stuck,
        "final_distance_to_goal": result.get("final_distance_to_goal"),
        "runner_end_reason": runner_end,
        "error": "",
        "run_wall_time": float(result.get("wall_time", math.nan)),
        "command": ep.command(),
    }


def format_row(row: dict[str, Any]) -> dict[str, Any]:
    """``row`` as written to episodes.csv (floats with 4 decimals, booleans 0/1)."""
    return {c: _fmt(row.get(c)) for c in COLUMNS}


def error_row(ep: Episode, message: str) -> dict[str, Any]:
    """The row of an episode that failed to run, with ``message`` as its error."""
    return {
        **ep.identity(),
        "end_reason": "error",
        "reached_goal": False,
        "score": 0.0,
        "shortest_path": ep.shortest_path,
        "optimal_time": ep.optimal_time,
        "time_limit": ep.time_limit,
        "error": message,
        "command": ep.command(),
    }


def episode_dict(ep: Episode) -> dict[str, Any]:
    """The episode as a plain dict (a Dask task's argument)."""
    return asdict(ep)
