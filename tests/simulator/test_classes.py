"""The class table: stationarity per class and a clear error for unknown classes."""

from pathlib import Path

import pytest

from schemas.classes import (
    CLASS_TABLE,
    SHIPPED,
    ClassTableError,
    UnknownClassError,
    default_color,
    load_class_table,
    stationarity,
)


@pytest.mark.parametrize(
    ("name", "expected"),
    [("wall", 1), ("drawer_static", 1), ("drawer_wheeled", 0), ("chair", 0), ("cart", 0)],
)
def test_stationarity_of_each_class(name: str, expected: int) -> None:
    assert stationarity(name) == expected


def test_unknown_class_is_a_key_error_naming_the_class_and_the_known_ones() -> None:
    with pytest.raises(KeyError) as info:
        stationarity("sofa")
    assert isinstance(info.value, UnknownClassError)
    assert "'sofa'" in str(info.value)
    assert "drawer_wheeled" in str(info.value)


def test_default_colours_are_distinct_and_in_unit_range() -> None:
    colours = [default_color(name) for name in CLASS_TABLE]
    assert len(set(colours)) == len(colours)
    assert all(0.0 <= c <= 1.0 for rgb in colours for c in rgb)


def test_a_user_file_adds_classes_and_may_replace_a_shipped_row(tmp_path: Path) -> None:
    f = tmp_path / "office.toml"
    f.write_text(
        '[classes.table]\nstationarity = "static"\ncolor = [0.6, 0.45, 0.3]\n'
        "[classes.shelf]\nstationarity = 1\ncolor = [0.5, 0.5, 0.3]\n"
        '[classes.sofa]\nstationarity = "static"\ncolor = [0.55, 0.35, 0.25]\n'
        "colors = [[0.3, 0.3, 0.6]]\n"
        '[classes.person]\nstationarity = "dynamic"\ncolor = [0.9, 0.6, 0.5]\n'
        '[classes.chair]\nstationarity = "static"\ncolor = [0.3, 0.65, 0.3]\n'
    )
    table = load_class_table(f)
    assert {n: table.stationarity(n) for n in ("table", "shelf", "sofa", "person")} == {
        "table": 1,
        "shelf": 1,
        "sofa": 1,
        "person": 0,
    }
    assert table["sofa"].colors == ((0.3, 0.3, 0.6),)
    assert table.stationarity("chair") == 1  # replaced (the shipped chair is dynamic)
    assert table.stationarity("drawer_wheeled") == 0  # every other shipped row stays
    assert stationarity("chair") == 0 and "sofa" not in SHIPPED  # the default is untouched
    with pytest.raises(UnknownClassError) as info:
        table.stationarity("lamp")
    assert f"unknown object class 'lamp' in class table {f}" in str(info.value)
    assert "sofa" in str(info.value)
    assert load_class_table(None) is SHIPPED


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            '[classes.sofa]\nstationarity = "sometimes"\ncolor = [0.5, 0.3, 0.2]\n',
            'classes.sofa.stationarity: must be "static" or "dynamic"',
        ),
        (
            '[classes.sofa]\nstationarity = "static"\ncolor = [0.5, 0.3, 2.0]\n',
            "classes.sofa.color.2: Input should be less than or equal to 1",
        ),
        ('[classes.sofa]\nstationarity = "static"\n', "classes.sofa.color: Field required"),
        (
            '[classes.sofa]\nstationarity = "static"\ncolor = [0.5, 0.3, 0.2]\nsize = 3\n',
            "classes.sofa.size: Extra inputs are not permitted",
        ),
        ("[classes]\n", "classes: Dictionary should have at least 1 item"),
        ("[classes.sofa\n", "not valid TOML"),
    ],
)
def test_a_bad_class_table_names_the_file_and_the_field(
    tmp_path: Path, text: str, expected: str
) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ClassTableError) as info:
        load_class_table(f)
    assert str(info.value).startswith(f"class table {f}: ")
    assert expected in str(info.value)


def test_a_missing_class_table_is_named(tmp_path: Path) -> None:
    with pytest.raises(ClassTableError, match=r"missing\.toml: No such file"):
        load_class_table(tmp_path / "missing.toml")
