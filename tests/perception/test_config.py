"""Perception settings: defaults and validation messages that name the field."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from services.perception.config import ColorClass, IcpSettings, PerceptionSettings
from services.runtime import SettingsError, build_settings


def test_defaults_follow_the_paper() -> None:
    s = PerceptionSettings()
    assert s.segmenter == "ground_truth" and s.depth_cutoff == 3.0
    assert s.localise and not s.use_all_points
    classes = {r.class_name for r in s.color.table}
    assert classes == {"wall", "drawer_static", "drawer_wheeled", "chair", "cart"}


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
    with pytest.raises(ValidationError, match="unknown object class 'sofa'"):
        ColorClass(color=(0.1, 0.2, 0.3), class_name="sofa")
    with pytest.raises(ValidationError, match="color"):
        ColorClass(color=(0.0, 0.0, 0.0), class_name="wall")
    with pytest.raises(ValidationError, match="max_height"):
        IcpSettings(min_height=0.5, max_height=0.4)


def test_cli_overrides_reach_nested_fields() -> None:
    s = build_settings(PerceptionSettings, None, ["segmenter=color", "icp.huber=0.05",
                                                  "use_all_points=true"])
    assert s.segmenter == "color" and s.icp.huber == 0.05 and s.use_all_points
