"""The class table: every object class of the scenes, its stationarity and its colours.

Stationarity follows docs/math.md section 1: ``1`` = likely-static (the class rarely moves,
e.g. walls and flat-base drawers), ``0`` = likely-dynamic (it is built to move, e.g.
wheeled drawers, chairs, carts). Perception attaches it to every segment; the mapper's
consistency filter and the object-aware CBF consume it.

The shipped table (:data:`SHIPPED`, :data:`CLASS_TABLE`) is the default. A user's class
table file (TOML) adds classes to it, or replaces a shipped class's row::

    [classes.sofa]
    stationarity = "static"        # "static" | "dynamic" (or 1 | 0)
    color = [0.55, 0.35, 0.25]     # r, g, b in [0, 1]: colour of a sofa whose scenario
                                   # gives none, and the colour segmenter's reference
    colors = [[0.3, 0.3, 0.6]]     # optional: more colours sofas come in (segmenter)

    [classes.person]
    stationarity = "dynamic"
    color = [0.9, 0.6, 0.5]

:func:`load_class_table` reads it (a bad file is refused with the file and the field
named); the services that need classes (simulator, perception) take it as their
``classes`` setting, ``semnav run``/``semnav up`` as ``--classes FILE`` or a scenario's
``[settings] classes``.
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

Stationarity = Literal[0, 1]
"""1 = likely-static, 0 = likely-dynamic."""

RGB = tuple[float, float, float]
"""A colour, each channel in [0, 1]."""

SHIPPED_SOURCE = "the shipped class table"


@dataclass(frozen=True)
class ClassInfo:
    """One row of the class table."""

    stationarity: Stationarity
    """1 likely-static, 0 likely-dynamic."""
    default_color: RGB
    """Colour (r, g, b in [0, 1]) of an object of this class whose scenario gives none."""
    colors: tuple[RGB, ...] = ()
    """Further colours objects of this class come in (the colour segmenter's references)."""


class UnknownClassError(KeyError):
    """A class name that the class table in use does not list."""

    def __init__(self, class_name: str, table: ClassTable | None = None) -> None:
        super().__init__(class_name)
        self.class_name = class_name
        self.table = table if table is not None else SHIPPED

    def __str__(self) -> str:
        known = ", ".join(sorted(self.table))
        return (
            f"unknown object class {self.class_name!r} in {self.table.source} (known "
            f"classes: {known}; add it to a class table file, see schemas/classes.py)"
        )


class ClassTableError(ValueError):
    """A class table file that cannot be used; the message names the file and field."""


@dataclass(frozen=True)
class ClassTable(Mapping[str, ClassInfo]):
    """A read-only class name -> :class:`ClassInfo` table and where it came from."""

    rows: Mapping[str, ClassInfo]
    source: str = SHIPPED_SOURCE
    """``the shipped class table`` or ``class table FILE`` (error messages name it)"""
    path: Path | None = field(default=None)
    """the user file it was loaded from (None: the shipped table)"""

    def __copy__(self) -> ClassTable:
        return self  # immutable

    def __deepcopy__(self, memo: dict[int, Any]) -> ClassTable:
        return self

    def __getitem__(self, class_name: str) -> ClassInfo:
        try:
            return self.rows[class_name]
        except KeyError:
            raise UnknownClassError(class_name, self) from None

    def __iter__(self) -> Iterator[str]:
        return iter(self.rows)

    def __len__(self) -> int:
        return len(self.rows)

    def stationarity(self, class_name: str) -> Stationarity:
        """1 likely-static, 0 likely-dynamic; raises :class:`UnknownClassError`."""
        return self[class_name].stationarity

    def default_color(self, class_name: str) -> RGB:
        """Colour (r, g, b in [0, 1]); raises :class:`UnknownClassError`."""
        return self[class_name].default_color

    def check(self, class_name: str) -> str:
        """``class_name`` if the table lists it; raises :class:`UnknownClassError`."""
        self[class_name]
        return class_name


SHIPPED = ClassTable(
    MappingProxyType(
        {
            "wall": ClassInfo(stationarity=1, default_color=(0.80, 0.80, 0.78)),
            "drawer_static": ClassInfo(stationarity=1, default_color=(0.20, 0.40, 0.85)),
            "drawer_wheeled": ClassInfo(stationarity=0, default_color=(0.85, 0.25, 0.15)),
            "chair": ClassInfo(stationarity=0, default_color=(0.30, 0.65, 0.30)),
            "cart": ClassInfo(stationarity=0, default_color=(0.90, 0.70, 0.15)),
        }
    )
)
"""The shipped class table, the default of every service."""

CLASS_TABLE: Mapping[str, ClassInfo] = SHIPPED
"""The shipped table as a read-only mapping (same object as :data:`SHIPPED`)."""

Unit = Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]
Colour = tuple[Unit, Unit, Unit]


class _ClassRow(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    stationarity: Literal["static", "dynamic", 0, 1] = Field(
        description='"static" (1, likely-static) or "dynamic" (0, likely-dynamic)'
    )
    color: Colour = Field(description="r, g, b in [0, 1]")
    colors: list[Colour] = Field(default_factory=list, description="more colours, [0, 1]")

    @field_validator("stationarity", mode="before")
    @classmethod
    def _stationarity(cls, value: Any) -> Any:
        if isinstance(value, bool) or value not in ("static", "dynamic", 0, 1):
            raise ValueError(f'must be "static" or "dynamic" (or 1 / 0), got {value!r}')
        return value

    def info(self) -> ClassInfo:
        s: Stationarity = 1 if self.stationarity in ("static", 1) else 0
        return ClassInfo(
            stationarity=s,
            default_color=self.color,
            colors=tuple(tuple(c) for c in self.colors),  # type: ignore[misc]
        )


class _ClassFile(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    classes: dict[Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")], _ClassRow] = Field(
        min_length=1, description="class name -> row"
    )


def _errors(err: ValidationError) -> str:
    out = []
    for e in err.errors(include_url=False):
        loc = ".".join(str(p) for p in e["loc"])
        out.append(f"{loc}: {str(e['msg']).removeprefix('Value error, ')}")
    return "; ".join(out)


def parse_class_table(data: Mapping[str, Any], source: str, path: Path | None = None) -> ClassTable:
    """The shipped table with the rows of a class table file added.

    The shipped table with the rows of ``data`` (a parsed class table file) added or
    replacing shipped ones; raises :class:`ClassTableError` naming ``source`` and the field.
    """
    try:
        parsed = _ClassFile.model_validate(data)
    except ValidationError as err:
        raise ClassTableError(f"{source}: {_errors(err)}") from None
    rows = dict(SHIPPED.rows)
    rows.update({name: row.info() for name, row in parsed.classes.items()})
    return ClassTable(MappingProxyType(rows), source, path)


def load_class_table(path: str | Path | None) -> ClassTable:
    """The class table of a user file (TOML, module docstring), or :data:`SHIPPED` for None.

    Raises:
        ClassTableError: the file is missing, not TOML, or a row is bad; the message
            names the file and the field (e.g. ``classes.sofa.stationarity``).
    """
    if path is None:
        return SHIPPED
    p = Path(path)
    source = f"class table {p}"
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ClassTableError(f"{source}: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ClassTableError(f"{source}: not valid TOML: {exc}") from None
    return parse_class_table(data, source, p.resolve())


def class_info(class_name: str, table: ClassTable = SHIPPED) -> ClassInfo:
    """The row of ``class_name``; raises :class:`UnknownClassError` if it has none."""
    return table[class_name]


def stationarity(class_name: str, table: ClassTable = SHIPPED) -> Stationarity:
    """Stationarity of ``class_name``: 1 likely-static, 0 likely-dynamic.

    Raises:
        UnknownClassError: (a ``KeyError``) when the class is not in ``table``.
    """
    return table.stationarity(class_name)


def default_color(class_name: str, table: ClassTable = SHIPPED) -> RGB:
    """Default colour (r, g, b in [0, 1]) of ``class_name``; raises :class:`UnknownClassError`."""
    return table.default_color(class_name)
