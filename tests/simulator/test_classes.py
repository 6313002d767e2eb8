"""The class table: stationarity per class and a clear error for unknown classes."""

import pytest

from schemas.classes import CLASS_TABLE, UnknownClassError, default_color, stationarity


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
