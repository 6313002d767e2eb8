"""Stack files: validation with errors that name the field or line, order, policy."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.foundation.stack import (
    ServiceSpec,
    StackError,
    backoff_delay,
    load_stack,
    parse_stack,
    should_restart,
)

GOOD = """
name = "t"
[defaults]
restart = "always"
[[services]]
name = "controller"
depends_on = ["cbf", "perception"]
[[services]]
name = "perception"
depends_on = ["simulator"]
[[services]]
name = "simulator"
restart = "never"
set = { scenario = "corridor" }
[[services]]
name = "cbf"
"""


def test_start_order_follows_dependencies_and_defaults_apply() -> None:
    stack = parse_stack(GOOD)
    order = [s.name for s in stack.start_order()]
    assert order.index("simulator") < order.index("perception") < order.index("controller")
    assert order.index("cbf") < order.index("controller")
    assert stack.service("cbf").restart == "always"
    assert stack.service("simulator").restart == "never"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('[[services]]\nname = "a"\nrestart = "sometimes"', "services[0].restart"),
        (
            '[[services]]\nname = "a"\ndepends_on = ["b"]',
            "services[0].depends_on: unknown service 'b'",
        ),
        ('[[services]]\nname = "a"\n[[services]]\nname = "a"', "services[1].name: duplicate"),
        (
            '[[services]]\nname = "a"\ndepends_on=["b"]\n[[services]]\nname="b"\ndepends_on=["a"]',
            "cycle a -> b -> a",
        ),
        ('[[services]]\nname = "a"\ncolour = "red"', "services[0].colour: Extra inputs"),
        ('[[services]]\nname = "Bad Name"', "services[0]: name 'Bad Name'"),
        ('[[services]]\nname = "a"\nbackoff_initial = -1', "services[0].backoff_initial"),
        ("[api]\nport = 99999", "api.port"),
        ('name = "x"\n[[services]\nname = "a"', "line 2"),
    ],
)
def test_bad_files_name_the_field_or_line(text: str, expected: str) -> None:
    with pytest.raises(StackError) as err:
        parse_stack(text, "bad.toml")
    assert expected in str(err.value) and str(err.value).startswith("bad.toml:")


def test_shipped_default_stack_loads() -> None:
    stack = load_stack("default")
    assert stack.api.host == "127.0.0.1"
    assert all(ep.startswith("tcp/127.0.0.1:") for ep in stack.router.listen)
    assert "simulator" in [s.name for s in stack.services]


def test_unknown_stack_name_lists_shipped_ones() -> None:
    with pytest.raises(StackError, match=r"shipped: .*default"):
        load_stack("no_such_stack")


def test_backoff_doubles_and_caps() -> None:
    spec = ServiceSpec(name="a", backoff_initial=0.5, backoff_max=3.0)
    assert [backoff_delay(spec, n) for n in range(1, 6)] == [0.5, 1.0, 2.0, 3.0, 3.0]


def test_restart_policies() -> None:
    assert should_restart("always", 0, False) and should_restart("always", -9, False)
    assert should_restart("on-failure", -9, False) and not should_restart("on-failure", 0, False)
    assert not should_restart("never", -9, False)
    assert not should_restart("always", -9, True)  # never while the stack is stopping


@pytest.mark.parametrize(
    ("defaults", "expected"),
    [
        ("backof_max = 5", "bad.toml: defaults.backof_max: Extra inputs are not permitted"),
        (
            'restart = "sometimes"',
            "bad.toml: defaults.restart: Input should be 'never', 'on-failure' or 'always'",
        ),
        ("backoff_initial = -1", "bad.toml: defaults.backoff_initial: Input should be greater"),
    ],
)
def test_a_bad_default_is_named_once_in_the_defaults_table(defaults: str, expected: str) -> None:
    text = f'[defaults]\n{defaults}\n[[services]]\nname = "a"\n[[services]]\nname = "b"\n'
    with pytest.raises(StackError) as err:
        parse_stack(text, "bad.toml")
    assert str(err.value).startswith(expected)
    assert "services[" not in str(err.value)


def test_a_service_without_a_runnable_module_is_refused_at_load(tmp_path: Path) -> None:
    path = tmp_path / "typo.toml"
    path.write_text('[[services]]\nname = "simulator"\n[[services]]\nname = "plannr"\n')
    with pytest.raises(StackError) as err:
        load_stack(str(path))
    assert str(err.value).startswith(f"{path}: services[1].name: no service 'plannr'")
    assert "perception, mapper, cbf, planner, controller, dashboard" in str(err.value)


@pytest.mark.parametrize(
    "module",
    ["services.plannr", "no_such_package.node", "services.foundation"],  # last: no __main__
)
def test_a_named_module_must_be_runnable(tmp_path: Path, module: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(f'[[services]]\nname = "ping"\nmodule = "{module}"\n')
    with pytest.raises(StackError) as err:
        load_stack(str(path))
    assert str(err.value) == f"{path}: services[0].module: no runnable module {module!r}"


def test_a_service_outside_the_registry_runs_its_module(tmp_path: Path) -> None:
    path = tmp_path / "ping.toml"
    path.write_text('[[services]]\nname = "ping"\nmodule = "services.ping"\n')
    assert load_stack(str(path)).service("ping").python_module == "services.ping"
