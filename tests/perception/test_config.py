"""Perception settings: defaults and validation messages that name the field."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from schemas.classes import SHIPPED
from services.perception.config import ColorClass, IcpSettings, PerceptionSettings
from services.runtime import SettingsError, build_settings


def test_defaults_follow_the_paper() -> None:
    s = PerceptionSettings()
    assert s.segmenter == "ground_truth" and s.depth_cutoff == 3.0
    assert s.localise and not s.use_all_points
    # the colour segmenter's references are the class table's colours, no scene's
    assert s.color.table == []
    rows = s.color_rows()
    assert [(r.class_name, r.color) for r in rows] == [
        (name, info.default_color) for name, info in SHIPPED.items()
    ]


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        (["segmenter=magic"], "segmenter"),
        (["depth_cutoff=0"], "depth_cutoff"),
        (["icp.max_height=0.01"], "max_height"),
        (["static_map.max_cells=10"], "static_map.max_cells"),
        (["nonsense=1"], "nonsense"),
    ],
)
def test_bad_settings_name_the_field(overrides: list[str], field: str) -> None:
    with pytest.raises(SettingsError, match=field):
        build_settings(PerceptionSettings, None, overrides)


def test_colour_table_rows_are_checked() -> None:
    with pytest.raises(
        ValidationError,
        match=r"color.table\[0\].class_name: unknown object "
        r"class 'sofa' in the shipped class table",
    ):
        PerceptionSettings.model_validate(
            {"color": {"table": [{"color": [0.1, 0.2, 0.3], "class_name": "sofa"}]}}
        )
    with pytest.raises(ValidationError, match="color"):
        ColorClass(color=(0.0, 0.0, 0.0), class_name="wall")
    with pytest.raises(ValidationError, match="max_height"):
        IcpSettings(min_height=0.5, max_height=0.4)


def test_cli_overrides_reach_nested_fields() -> None:
    s = build_settings(
        PerceptionSettings, None, ["segmenter=color", "icp.huber=0.05", "use_all_points=true"]
    )
    assert s.segmenter == "color" and s.icp.huber == 0.05 and s.use_all_points


def test_a_user_class_table_adds_classes_and_their_colours(tmp_path: Path) -> None:
    f = tmp_path / "office.toml"
    f.write_text(
        '[classes.sofa]\nstationarity = "static"\ncolor = [0.55, 0.35, 0.25]\n'
        "colors = [[0.3, 0.3, 0.6]]\n"
    )
    s = build_settings(
        PerceptionSettings,
        None,
        [f"classes={f}", 'color.table=[{color = [0.1, 0.6, 0.6], class_name = "sofa"}]'],
    )
    assert s.class_table.stationarity("sofa") == 1
    assert s.class_table.stationarity("drawer_wheeled") == 0  # the shipped rows stay
    sofa = [r.color for r in s.color_rows() if r.class_name == "sofa"]
    assert sofa == [(0.55, 0.35, 0.25), (0.3, 0.3, 0.6), (0.1, 0.6, 0.6)]
    with pytest.raises(SettingsError, match=f"classes: class table {f}: classes.sofa.stationarity"):
        f.write_text('[classes.sofa]\nstationarity = "sometimes"\ncolor = [0.5, 0.3, 0.2]\n')
        build_settings(PerceptionSettings, None, [f"classes={f}"])
    with pytest.raises(SettingsError, match=r"classes: class table .*missing\.toml"):
        build_settings(PerceptionSettings, None, [f"classes={tmp_path / 'missing.toml'}"])
