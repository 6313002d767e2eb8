"""The size rule of docs/architecture.md: no file under ``services/`` is over 400 lines."""

from __future__ import annotations

from pathlib import Path

import pytest

SERVICES = Path(__file__).resolve().parents[1] / "services"
MAX_LINES = 400
SOURCES = sorted(SERVICES.rglob("*.py"))


def lines(path: Path) -> int:
    """Lines of ``path`` as an editor counts them (a last line without newline counts)."""
    return len(path.read_text().splitlines())


def test_the_rule_sees_every_service_file() -> None:
    assert len(SOURCES) > 50
    assert SERVICES / "runtime" / "__init__.py" in SOURCES


def test_the_count_is_an_editors(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text("a = 1\n" * MAX_LINES + "b = 2")
    assert lines(probe) == MAX_LINES + 1


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(SERVICES)))
def test_no_service_file_is_over_400_lines(path: Path) -> None:
    assert lines(path) <= MAX_LINES, f"{path.relative_to(SERVICES.parent)}: split it"
