"""Evaluation cores without a stack: statistics, the stuck rule, settings, rows, report."""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from services.runner.config import RUN_KEYS, RUN_OWNED
from services.runner.evaluation import episodes as eps
from services.runner.evaluation import running
from services.runner.evaluation.config import (
    CONTROLLERS,
    EVALUATION_OWNED,
    EvaluationSettings,
    noise_presets,
    noise_sets,
)
from services.runner.evaluation.evaluate import EvaluationError, evaluate, read_csv
from services.runner.evaluation.execute import batches
from services.runner.evaluation.stats import bootstrap_mean, mcnemar, wilson
from services.runner.evaluation.summary import findings, summarise
from services.runtime import SettingsError, apply_override
from services.simulator.config import SimulatorSettings


def test_wilson_matches_the_textbook_values() -> None:
    w = wilson(8, 10)
    assert w["rate"] == 0.8
    assert w["lo"] == pytest.approx(0.4902, abs=1e-4) and w["hi"] == pytest.approx(0.9433, abs=1e-4)
    z = wilson(0, 20)
    assert z["lo"] == 0.0 and z["hi"] == pytest.approx(0.1611, abs=1e-4)
    assert wilson(0, 0)["rate"] is None


def test_bootstrap_and_mcnemar() -> None:
    rng = np.random.default_rng(1)
    x = list(rng.normal(2.0, 1.0, 400))
    b = bootstrap_mean(x)
    lo, hi = b["lo"], b["hi"]
    assert lo is not None and hi is not None
    assert lo < 2.0 < hi and hi - lo == pytest.approx(2 * 1.96 / 20, rel=0.25)
    assert bootstrap_mean(x) == b  # seeded
    m = mcnemar([True] * 10 + [False] * 5, [False] * 10 + [False] * 5)
    assert m["a_only"] == 10 and m["b_only"] == 0
    assert m["p_value"] == pytest.approx(2 * 0.5**10)
    assert mcnemar([True, False], [True, False])["p_value"] == 1.0
    with pytest.raises(ValueError, match="length"):
        mcnemar([True], [])


def test_stuck_rule() -> None:
    t = np.arange(0, 40, 0.2)
    moving = np.stack([0.5 * t, 0 * t], axis=1)
    assert eps.stuck_time(t, moving) is None
    stops = moving.copy()
    stops[t >= 12.0] = stops[t >= 12.0][0]
    assert eps.stuck_time(t, stops) == pytest.approx(12.0 + 10.0 - 0.5 / 0.5 * 0.5, abs=0.5)
    dither = np.stack([0.1 * np.sin(t), 0 * t], axis=1)  # oscillates in place
    assert eps.stuck_time(t, dither) == pytest.approx(10.0, abs=0.3)


def test_bad_options_refused_by_name() -> None:
    with pytest.raises(ValidationError, match="unknown family 'maze'"):
        EvaluationSettings.model_validate({"families": "gap,maze"})
    with pytest.raises(ValidationError, match="unknown controller 'mpc'"):
        EvaluationSettings.model_validate({"controllers": "object-aware,mpc"})
    with pytest.raises(ValidationError, match="unknown noise preset 'extreme'"):
        EvaluationSettings.model_validate({"noise": "extreme"})
    with pytest.raises(ValidationError, match="tcp://HOST:PORT"):
        EvaluationSettings(scheduler="8786")
    with pytest.raises(ValidationError, match="scenes_per_family"):
        EvaluationSettings(scenes_per_family=0)
    with pytest.raises(ValidationError, match="listed twice"):
        EvaluationSettings.model_validate({"noise": "high,high"})
    assert EvaluationSettings.model_validate({"families": "gap, push"}).families == ["gap", "push"]
    assert CONTROLLERS["classic"] == ("geometric", "state")


def test_noise_presets_are_valid_settings(tmp_path: Path) -> None:
    presets = noise_presets()
    assert set(presets) >= {"nominal", "high"}
    high = noise_sets("high")["simulator"]
    data: dict[str, Any] = {}
    for k, v in high.items():
        apply_override(data, k, v)
    s = SimulatorSettings.model_validate(data)
    d = SimulatorSettings()
    assert s.depth_noise_sigma > d.depth_noise_sigma
    assert s.odometry.trans_mult_sigma > d.odometry.trans_mult_sigma
    assert s.odometry.reading_sigma_xy > 0 == d.odometry.reading_sigma_xy
    bad = tmp_path / "noise.toml"
    bad.write_text("[high]\nsimulator = { depth_noise_sigma = -1.0 }\n")
    with pytest.raises(SettingsError, match=r"\[high\]\.simulator\.depth_noise_sigma"):
        noise_presets(bad)
    bad.write_text('[high]\nsimulator = { "odometry.nope" = 1.0 }\n')
    with pytest.raises(SettingsError, match=r"odometry\.nope"):
        noise_presets(bad)
    with pytest.raises(SettingsError, match="unknown noise preset 'x'"):
        noise_sets("x")


def test_batches_cover_every_episode_once() -> None:
    items = [_episode(episode=f"e{i}", seed=i) for i in range(23)]
    for workers, size in ((1, 0), (2, 0), (3, 5), (8, 0)):
        bs = batches(items, workers, size)
        assert sorted(x.seed for b in bs for x in b) == list(range(23))
        if size:
            assert max(len(b) for b in bs) <= size


def _row(controller: str, scene: str, end: str, cs: float, cd: float, **kw: Any) -> dict[str, Any]:
    return {
        "episode": f"{scene}-{controller}",
        "scene": scene,
        "family": scene.split("-")[0],
        "controller": controller,
        "noise": kw.pop("noise", "nominal"),
        "seed": 0,
        "end_reason": end,
        "collisions": kw.pop("collisions", 0),
        "min_clearance_static": cs,
        "min_clearance_dynamic": cd,
        "fallback_steps": 0,
        "time_to_goal": 10.0,
        "optimal_time": 8.0,
        **kw,
    }


def test_summary_and_findings_from_rows() -> None:
    rows = []
    for k in range(12):
        rows.append(_row("object-aware", f"gap-0-{k}", "goal_reached", 0.5, 0.8))
        rows.append(_row("naive", f"gap-0-{k}", "goal_reached" if k < 6 else "timeout", 0.7, 0.7))
    s = summarise(rows, ["object-aware", "naive"], ["nominal"], ["gap"], 100.0, 2)
    g = next(x for x in s["groups"] if x["controller"] == "naive" and x["family"] == "all")
    assert g["rates"]["success"]["rate"] == 0.5 and g["rates"]["timeout"]["k"] == 6
    p = s["paired"][0]
    assert p["success_mcnemar"]["a_only"] == 6 and p["success_mcnemar"]["b_only"] == 0
    assert p["clearance_dynamic_difference"]["mean"] == pytest.approx(0.1)
    f = findings(rows, ["nominal"])
    assert [(x["family"], x["verdict"]) for x in f[:2]] == [("gap", "holds"), ("all", "holds")]
    assert f[2]["verdict"] == "no data"  # no push family here
    worse = [
        dict(r, min_clearance_dynamic=0.3) if r["controller"] == "object-aware" else r for r in rows
    ]
    assert findings(worse, ["nominal"])[0]["verdict"].startswith("does not hold")
    # an aisle where object-aware passes dynamic objects closely moves the pooled figure
    # only: the gap family decides the finding on its own rows
    aisle = [
        _row(c, f"aisle-0-{k}", "goal_reached", 0.8, 0.1 if c == "object-aware" else 0.9)
        for k in range(12)
        for c in ("object-aware", "naive")
    ]
    mixed = findings(rows + aisle, ["nominal"])
    assert mixed[0]["family"] == "gap" and mixed[0]["verdict"] == "holds"
    assert mixed[1]["family"] == "all" and mixed[1]["verdict"] != "holds"


def _fake_episode(ep: eps.Episode, worker: str = "") -> dict[str, Any]:
    raise AssertionError("not used")


def test_a_crashing_episode_is_an_error_row_with_its_log(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[str] = []

    class Boom:
        def __init__(self, settings: Any, shared: Any = None) -> None:
            calls.append(str(settings.out))

        def execute(self) -> None:
            raise RuntimeError("the stack exited (1)")

    monkeypatch.setattr(running, "_guarded_run", Boom)
    settings = _fake_settings(tmp_path)
    summary = evaluate(settings, runner="serial")
    rows = read_csv(tmp_path / "ev" / "episodes.csv")
    assert [r["end_reason"] for r in rows] == ["error", "error"]
    assert all("RuntimeError: the stack exited (1)" in r["error"] for r in rows)
    for r in rows:
        log = tmp_path / "ev" / "episodes" / r["episode"] / "error.log"
        assert "the stack exited (1)" in log.read_text()
        assert r["command"].startswith("semnav run ") and "--noise nominal" in r["command"]
    assert summary["episodes"] == 2
    assert (tmp_path / "ev" / "report.md").read_text().count("**error**") == 2
    # the directory holds an evaluation: refused without --resume, resumed with it
    with pytest.raises(EvaluationError, match="--resume"):
        evaluate(settings, runner="serial")
    with pytest.raises(EvaluationError, match="seed"):
        evaluate(settings.model_copy(update={"resume": True, "seed": 1}), runner="serial")
    calls.clear()
    evaluate(settings.model_copy(update={"resume": True}), runner="serial")
    assert len(calls) == 2  # errors are run again on resume


def test_episode_row_from_files(tmp_path: Path) -> None:
    """A row computed from a hand-made run.json and trajectory.csv."""
    settings = EvaluationSettings(
        families=["gap"],
        scenes_per_family=1,
        controllers=["classic"],
        noise=["high"],
        out=tmp_path / "ev",
    )
    from services.runner.evaluation.evaluate import episodes_of

    (ep,) = episodes_of(settings)
    out = Path(ep.out)
    out.mkdir(parents=True)
    from services.foundation.scenario import load_scenario

    names = [o.name for o in load_scenario(ep.scene_file).objects]
    static = next(n for n in names if n.startswith("static_"))
    dynamic = next(n for n in names if n.startswith("dynamic_"))
    run = {
        "end_reason": "timeout",
        "reached_goal": False,
        "time_to_goal": None,
        "collisions": 0,
        "path_length": 3.0,
        "sim_time": 30.0,
        "min_clearance": {static: 0.4, dynamic: 0.9, "wall_left": 1.0},
        "qp_status": {"ok": 100, "fallback": 3, "recover": 4, "stale_input": 2},
        "final_distance_to_goal": 4.0,
        "wall_time": 9.0,
    }
    (out / "run.json").write_text(json.dumps(run))
    with (out / "trajectory.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time", "x", "y"])
        for i in range(151):
            t = 0.2 * i
            w.writerow([t, min(t, 3.0) * 1.0, 0.0])
    row = eps.episode_row(ep)
    assert row["end_reason"] == "stuck" and row["runner_end_reason"] == "timeout"
    assert row["stuck_time"] == pytest.approx(12.8, abs=0.3)
    assert row["fallback_steps"] == 3 and row["stale_steps"] == 2 and row["steps"] == 109
    assert row["recover_steps"] == 4
    assert row["min_clearance_wall"] == 1.0
    assert row["min_clearance_static"] == 0.4 and row["min_clearance_dynamic"] == 0.9
    assert row["score"] == 0.0 and row["path_efficiency"] is None
    assert "--noise high" in row["command"] and "--controller state" in row["command"]


def _fake_settings(tmp_path: Path, **kw: Any) -> EvaluationSettings:
    """Two gap scenes, one controller, nominal noise, for runs faked in this process
    (``kw``: other or further settings)."""
    values: dict[str, Any] = dict(families="gap", scenes_per_family=2, controllers="naive")
    values |= dict(noise="nominal", out=tmp_path / "ev", fresh_stacks=True)  # no stack to share
    return EvaluationSettings(**(values | kw))


def _write_fake_run(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    run = {
        "end_reason": "goal_reached",
        "reached_goal": True,
        "time_to_goal": 20.0,
        "collisions": 0,
        "path_length": 8.0,
        "sim_time": 20.0,
        "min_clearance": {},
        "qp_status": {"ok": 100},
        "final_distance_to_goal": 0.1,
        "wall_time": 5.0,
    }
    (out / "run.json").write_text(json.dumps(run))
    (out / "trajectory.csv").write_text("time,x,y\n0.0,0.0,0.0\n20.0,8.0,0.0\n")


def test_ctrl_c_leaves_a_valid_partial_table(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    class Fake:
        n = 0

        def __init__(self, settings: Any, shared: Any = None) -> None:
            self.out = Path(settings.out)

        def execute(self) -> None:
            Fake.n += 1
            if Fake.n == 2:
                raise KeyboardInterrupt
            _write_fake_run(self.out)

    monkeypatch.setattr(running, "_guarded_run", Fake)
    settings = _fake_settings(tmp_path)
    with pytest.raises(KeyboardInterrupt):
        evaluate(settings, runner="serial")
    rows = read_csv(tmp_path / "ev" / "episodes.csv")
    assert [r["end_reason"] for r in rows] == ["goal_reached"]
    assert rows[0]["episode"] == "gap-0-0-naive-nominal-s0"
    # resumed: only the missing one runs, and the table is whole
    summary = evaluate(settings.model_copy(update={"resume": True}), runner="serial")
    assert summary["throughput"]["episodes_run"] == 1
    assert [r["episode"] for r in read_csv(tmp_path / "ev" / "episodes.csv")] == [
        "gap-0-0-naive-nominal-s0",
        "gap-0-1-naive-nominal-s0",
    ]


def test_tasks_go_to_an_existing_scheduler(tmp_path: Path) -> None:
    """--scheduler: batches are submitted to a running cluster and every row comes back
    once per episode (episodes already done are not run again: the retry path)."""
    from distributed import LocalCluster

    from services.runner.evaluation.evaluate import episodes_of
    from services.runner.evaluation.execute import run_dask

    settings = _fake_settings(tmp_path, controllers="naive,classic")
    episodes = episodes_of(settings)
    for e in episodes:  # finished before: a retried batch only collects them
        Path(e.out).mkdir(parents=True)
        (Path(e.out) / running.DONE_FILE).write_text(
            json.dumps({"episode": e.episode, "end_reason": "goal_reached", "worker": "earlier"})
        )
    got: dict[str, list[dict[str, Any]]] = {}
    # distributed's LocalCluster carries no annotations: typed here as what it builds
    local_cluster: Callable[..., LocalCluster] = LocalCluster
    with local_cluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",
        memory_limit=0,
    ) as cluster:
        run_dask(
            episodes,
            1,
            cluster.scheduler_address,
            False,
            1,
            0,
            lambda r: got.setdefault(r["episode"], []).append(r),
        )
    assert sorted(got) == sorted(e.episode for e in episodes)
    assert all(r["worker"] == "earlier" for rs in got.values() for r in rs)


@pytest.mark.parametrize("record", ["failures", "all", "none"])
def test_record_failures_keeps_run_mcap_of_the_failed_episodes_only(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, record: str
) -> None:
    recorded: list[bool] = []

    class Fake:
        n = 0

        def __init__(self, settings: Any, shared: Any = None) -> None:
            self.out = Path(settings.out)
            recorded.append(settings.record)

        def execute(self) -> None:
            Fake.n += 1
            _write_fake_run(self.out)
            if self.out.name.startswith("gap-0-1"):  # the second scene's run fails
                run = json.loads((self.out / "run.json").read_text())
                run.update(end_reason="collision", reached_goal=False, collisions=1)
                (self.out / "run.json").write_text(json.dumps(run))
            if recorded[-1]:
                (self.out / "run.mcap").write_bytes(b"\x89MCAP0\r\n")

    monkeypatch.setattr(running, "_guarded_run", Fake)
    settings = _fake_settings(tmp_path, record=record)
    evaluate(settings, runner="serial")
    rows = {r["episode"]: r for r in read_csv(tmp_path / "ev" / "episodes.csv")}
    assert [r["end_reason"] for r in rows.values()] == ["goal_reached", "collision"]
    assert recorded == [record != "none"] * 2
    kept = {e for e in rows if (tmp_path / "ev" / "episodes" / e / "run.mcap").is_file()}
    expected = {
        "none": set(),
        "failures": {e for e, r in rows.items() if r["end_reason"] != "goal_reached"},
        "all": set(rows),
    }[record]
    assert kept == expected


@pytest.mark.parametrize(
    ("figures", "run_figures"), [("failures", "failures"), ("all", "top_down")]
)
def test_figures_go_from_the_evaluation_to_every_episodes_run(
    tmp_path: Path, figures: str, run_figures: str
) -> None:
    from services.runner.evaluation.evaluate import episodes_of

    settings = _fake_settings(tmp_path, figures=figures)
    episodes = episodes_of(settings)
    assert len(episodes) == 2
    assert {e.run_settings().figures for e in episodes} == {run_figures}
    assert EvaluationSettings().figures == "failures"
    # the command that reproduces an episode alone draws every figure (semnav run's default)
    assert "--figures" not in episodes[0].command()


def test_evaluation_set_refuses_what_the_evaluation_sets_itself() -> None:
    """A ``set`` of a setting the evaluation gives every episode (gamma_bar, the
    controller's kind, the seed...) is refused, naming the option that sets it: the rows
    would otherwise name settings their stacks did not run."""
    with pytest.raises(ValidationError, match=r"controller\.gamma_bar is set by --gamma"):
        EvaluationSettings(set={"controller": {"gamma_bar": 0.3}})
    for (svc, key), owner in EVALUATION_OWNED.items():
        with pytest.raises(ValidationError) as exc:
            EvaluationSettings(set={svc: {key: 1}})
        assert f"{svc}.{key} is set by {owner}" in str(exc.value)
    # every run field's setting and every setting a run's machinery owns is covered
    assert {*RUN_KEYS.values(), *RUN_OWNED} <= set(EVALUATION_OWNED)


def test_evaluation_set_is_checked_against_each_services_settings() -> None:
    ok = EvaluationSettings(set={"controller": {"qp_backend": "condensed_daqp"}})
    assert ok.set == {"controller": {"qp_backend": "condensed_daqp"}}
    assert EvaluationSettings().set == {}
    with pytest.raises(ValidationError, match=r"dashbord: not a service of the stack \(simu"):
        EvaluationSettings(set={"dashbord": {"port": 1}})
    with pytest.raises(
        ValidationError, match=r"controller\.no_such: Extra inputs are not permitted"
    ):
        EvaluationSettings(set={"controller": {"no_such": 1}})
    with pytest.raises(ValidationError, match=r"controller\.horizon: Input should be greater"):
        EvaluationSettings(set={"controller": {"horizon": 0}})
    with pytest.raises(ValidationError, match=r"simulator\.odometry\.nope: Extra inputs"):
        EvaluationSettings(set={"simulator": {"odometry.nope": 0.1}})
    # an episode's stack has no dashboard
    with pytest.raises(ValidationError, match=r"dashboard: not a service of the stack"):
        EvaluationSettings(set={"dashboard": {"port": 8081}})


def _episode(**kw: Any) -> eps.Episode:
    scene = Path(__file__).resolve().parents[2] / "compose" / "scenarios" / "corridor.toml"
    values: dict[str, Any] = dict(
        episode="e", scene="corridor", scene_file=str(scene), family="gap",
        controller="object-aware", noise="high", seed=3, gamma=0.03, time_limit=40.0,
        shortest_path=8.0, optimal_time=16.0, out="/tmp/e",
    )  # fmt: skip
    return eps.Episode(**(values | kw))


def test_episode_sets_go_over_the_noise_preset_and_the_waits() -> None:
    high = noise_sets("high")["simulator"]
    key = "odometry.trans_mult_sigma"
    assert key in high
    sets = {
        "controller": {"grid_wait": 5.0, "qp_backend": "condensed_daqp"},
        "simulator": {key: 0.5},
    }
    run = _episode(sets=sets).run_settings().set
    assert run["controller"]["grid_wait"] == 5.0  # over PATIENT_LOCKSTEP's 30 s
    assert run["controller"]["path_wait"] == eps.PATIENT_LOCKSTEP["controller"]["path_wait"]
    assert run["controller"]["qp_backend"] == "condensed_daqp"
    assert run["simulator"][key] == 0.5 != high[key]
    assert run["simulator"]["depth_noise_sigma"] == high["depth_noise_sigma"]
    plain = _episode().run_settings().set
    assert plain["controller"]["grid_wait"] == 30.0 and "qp_backend" not in plain["controller"]


def test_episode_command_reproduces_its_run_settings() -> None:
    import shlex

    from services.cli import build_parser
    from services.runner.commands import run_settings

    sets = {
        "controller": {"qp_backend": "condensed_daqp", "horizon": 12},
        "simulator": {"odometry.trans_mult_sigma": 0.5},
    }
    for ep in (_episode(), _episode(sets=sets, controller="naive-local", noise="nominal")):
        argv = shlex.split(ep.command())
        assert argv[:2] == ["semnav", "run"]
        again = run_settings(build_parser().parse_args(argv[1:]))
        want = ep.run_settings()
        assert again.set == want.set
        for name in ("map", "controller", "planner", "gamma", "seed", "max_time", "out"):
            assert getattr(again, name) == getattr(want, name), name


def test_resume_refuses_other_sets_and_takes_an_older_evaluation_json(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    class Boom:  # every episode an error row: the evaluation completes, resumes run them again
        def __init__(self, settings: Any, shared: Any = None) -> None:
            pass

        def execute(self) -> None:
            raise RuntimeError("not run")

    monkeypatch.setattr(running, "_guarded_run", Boom)
    settings = _fake_settings(tmp_path, set={"controller": {"qp_backend": "condensed_daqp"}})
    evaluate(settings, runner="serial")
    report = (tmp_path / "ev" / "report.md").read_text()
    assert "settings `controller.qp_backend = 'condensed_daqp'`" in report
    with pytest.raises(EvaluationError, match=r"other settings .*: set"):
        evaluate(settings.model_copy(update={"resume": True, "set": {}}), runner="serial")
    evaluate(settings.model_copy(update={"resume": True}), runner="serial")
    # an evaluation.json written before ``set`` existed resumes with no sets
    meta = tmp_path / "ev" / "evaluation.json"
    old = json.loads(meta.read_text())
    del old["set"]
    meta.write_text(json.dumps(old))
    with pytest.raises(EvaluationError, match=": set"):
        evaluate(settings.model_copy(update={"resume": True}), runner="serial")
    evaluate(settings.model_copy(update={"resume": True, "set": {}}), runner="serial")
