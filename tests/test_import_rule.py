"""The import rule of docs/architecture.md, read from the source.

- ``services/<x>`` may import ``schemas``, ``services.bus``, ``services.runtime``,
  ``services.foundation`` and itself, never another service ``services/<y>``.
- The orchestrators (``services/cli.py`` and ``services/runner``) may also use another
  service's public entry points: its package, its ``config`` (settings model), its
  ``commands`` (CLI sub-commands) and its ``__main__`` (start).
- ``services.bus`` stands on ``schemas`` alone; ``services.foundation`` on ``schemas`` and
  the bus's configuration; ``services.runtime`` on those two and the bus.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SERVICES = ROOT / "services"
SHARED = {"bus", "runtime", "foundation"}
PUBLIC = {"", "config", "commands", "__main__"}
ORCHESTRATORS = {"cli", "runner"}
FLOORS = {
    "bus": {"bus"},
    "foundation": {"foundation", "bus.config"},
    "runtime": {"runtime", "bus", "foundation"},
}


def _imports(path: Path) -> list[tuple[int, str]]:
    """Every module ``path`` imports (absolute, dotted), with its line."""
    tree = ast.parse(path.read_text(), str(path))
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
            # ``from services.x import y`` may name a submodule y
            out += [
                (node.lineno, f"{node.module}.{a.name}")
                for a in node.names
                if (ROOT / node.module.replace(".", "/") / f"{a.name}.py").is_file()
            ]
    return out


def _room(path: Path) -> str:
    rel = path.relative_to(SERVICES).parts
    return rel[0].removesuffix(".py")


def violations(path: Path) -> list[str]:
    """The imports of ``path`` that break the rule, as ``file:line: module`` lines."""
    room = _room(path)
    bad: list[str] = []
    for line, module in _imports(path):
        parts = module.split(".")
        if parts[0] != "services" or len(parts) < 2:
            continue
        target = parts[1]
        rest = ".".join(parts[2:3])
        if room in FLOORS:
            allowed = FLOORS[room]
            ok = target in allowed or f"{target}.{rest}" in allowed
        else:
            ok = target == room or target in SHARED or (room in ORCHESTRATORS and rest in PUBLIC)
        if not ok:
            bad.append(f"{path.relative_to(ROOT)}:{line}: {module}")
    return bad


SOURCES = sorted(p for p in SERVICES.rglob("*.py"))


def test_the_rule_sees_every_service_file() -> None:
    rooms = {_room(p) for p in SOURCES}
    assert {"bus", "foundation", "runtime", "simulator", "controller", "cli"} <= rooms
    assert len(SOURCES) > 50


def test_the_rule_catches_a_crossing(tmp_path: Path) -> None:
    fake = SERVICES / "controller" / "_rule_probe.py"
    fake.write_text(
        "from services.cbf.core import build\nimport services.mapper.tsdf\n"
        "from services.foundation.grid_field import GridField\n"
    )
    try:
        found = violations(fake)
    finally:
        fake.unlink()
    assert found == [
        "services/controller/_rule_probe.py:1: services.cbf.core",
        "services/controller/_rule_probe.py:2: services.mapper.tsdf",
    ]


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(SERVICES)))
def test_no_service_imports_another(path: Path) -> None:
    assert violations(path) == []
