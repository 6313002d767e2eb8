"""A run's dashboard listens on a port of its own, never ``make run``'s 8080."""

from __future__ import annotations

from pathlib import Path

from services.foundation.scenario import load_scenario
from services.runner.config import RunSettings
from services.runner.run import Run
from services.runner.stack import build_stack, dashboard_port, stack_toml

EVERY = {"simulator", "perception", "mapper", "cbf", "planner", "controller", "dashboard"}


def dashboard_set(settings: RunSettings, tmp: Path) -> dict[str, object]:
    """The dashboard's ``set`` table in the run's stack file."""
    text = stack_toml(settings, load_scenario(settings.scenario), tmp, 17001, 17002, EVERY)
    return dict(build_stack(text, tmp).service("dashboard").set)


def test_the_dashboard_goes_on_the_port_given_unless_the_user_chose_one(tmp_path: Path) -> None:
    plain = RunSettings(scenario="corridor", out=tmp_path, dashboard=True)
    assert dashboard_set(dashboard_port(plain, 18123), tmp_path)["port"] == 18123
    chosen = RunSettings(
        scenario="corridor",
        out=tmp_path,
        dashboard=True,
        set={"dashboard": {"port": 9001, "plot_width": 300}},
    )
    table = dashboard_set(dashboard_port(chosen, 18123), tmp_path)
    assert table["port"] == 9001 and table["plot_width"] == 300
    without = RunSettings(scenario="corridor", out=tmp_path)
    assert dashboard_port(without, 18123) is without


def test_a_run_with_the_dashboard_picks_a_free_port_not_8080(tmp_path: Path) -> None:
    run = Run(RunSettings(scenario="corridor", out=tmp_path, dashboard=True), progress=False)
    port = run.settings.set["dashboard"]["port"]
    assert isinstance(port, int) and port != 8080
    assert port not in (run.router_port, run.api_port)
    assert "dashboard" not in Run(RunSettings(scenario="corridor", out=tmp_path)).settings.set
