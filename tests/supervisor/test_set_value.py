"""How the supervisor passes a stack file's setting to a service as ``--set key=value``."""

from __future__ import annotations

from typing import Any

import pytest

from services.runtime import parse_value
from services.supervisor.child import set_value


def test_a_top_level_string_goes_raw() -> None:
    assert set_value("geometric") == "geometric"
    assert parse_value(set_value("geometric")) == "geometric"


def test_strings_inside_lists_and_tables_are_quoted() -> None:
    assert set_value(["a", 'say "hi"']) == '["a", "say \\"hi\\""]'
    assert set_value({"mode": "x", "n": 2}) == '{ "mode" = "x", "n" = 2 }'


@pytest.mark.parametrize(
    "value",
    [
        True,
        False,
        0,
        -7,
        0.03,
        1e-9,
        "narrow_gap",
        [1, 2.5, "a\\b"],
        {"limits": {"vx_max": 0.5, "names": ["wall", "drawer"]}, "on": True},
        [],
        {},
    ],
    ids=repr,
)
def test_the_service_reads_back_the_stack_files_value(value: Any) -> None:
    assert parse_value(set_value(value)) == value


def test_a_value_toml_cannot_write_is_refused() -> None:
    with pytest.raises(TypeError, match="NoneType"):
        set_value(None)
