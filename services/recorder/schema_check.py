"""Whether a file's message schemas match the installed ones (``semnav replay``'s check).

A schema differs when a constraint differs (types, required fields, enums, bounds ...);
keywords that only document (``title``, ``description``, ``examples``) are ignored.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from schemas.messages import BY_SCHEMA
from services.recorder.mcapio import json_schema

IGNORED_SCHEMA_KEYS = frozenset({"title", "description", "examples"})
"""JSON Schema keywords that document but do not constrain; a change there is no mismatch."""


def _resolve(node: Any, root: Mapping[str, Any]) -> Any:
    while isinstance(node, Mapping) and "$ref" in node:
        ref = str(node["$ref"])
        if not ref.startswith("#/$defs/"):
            break
        node = root.get("$defs", {}).get(ref.removeprefix("#/$defs/"), {})
    return node


def _diff(
    a: Any,
    b: Any,
    ra: Mapping[str, Any],
    rb: Mapping[str, Any],
    where: str,
    out: list[str],
    depth: int = 0,
) -> None:
    a, b = _resolve(a, ra), _resolve(b, rb)
    if depth > 32:
        return
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        for k in sorted(set(a) | set(b)):
            if k in IGNORED_SCHEMA_KEYS or k == "$defs":
                continue
            if k == "properties":
                pa, pb = a.get(k, {}), b.get(k, {})
                for name in sorted(set(pa) | set(pb)):
                    here = f"{where}.{name}" if where else name
                    if name not in pb:
                        out.append(f"field {here}: in the file, not installed")
                    elif name not in pa:
                        out.append(f"field {here}: installed, not in the file")
                    else:
                        _diff(pa[name], pb[name], ra, rb, here, out, depth + 1)
            elif k not in b or k not in a:
                out.append(
                    f"field {where or '<message>'}: '{k}' "
                    f"{'only in the file' if k in a else 'only installed'}"
                )
            else:
                sub = where
                if k in ("items", "prefixItems", "anyOf", "oneOf", "allOf"):
                    sub = where  # same field, a nested part of its type
                if isinstance(a[k], Mapping | list) or isinstance(b[k], Mapping | list):
                    _diff(a[k], b[k], ra, rb, sub, out, depth + 1)
                elif a[k] != b[k]:
                    out.append(
                        f"field {where or '<message>'}: {k} is {a[k]!r} in the file, "
                        f"{b[k]!r} installed"
                    )
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(
                f"field {where or '<message>'}: {len(a)} alternatives/items in the "
                f"file, {len(b)} installed"
            )
            return
        for x, y in zip(a, b, strict=True):
            _diff(x, y, ra, rb, where, out, depth + 1)
    elif a != b:
        out.append(f"field {where or '<message>'}: {a!r} in the file, {b!r} installed")


def schema_differences(recorded: Mapping[str, Any], installed: Mapping[str, Any]) -> list[str]:
    """Where two JSON Schemas of one message differ.

    Each as ``field <path>: ...`` (documentation keywords ignored).
    """
    out: list[str] = []
    _diff(recorded, installed, recorded, installed, "", out)
    return out


def check_schemas(file_schemas: Mapping[str, bytes]) -> list[str]:
    """Every difference between a file's schemas and the installed contract.

    Every difference between a file's message schemas and the installed contract, as
    ``<Schema>: field <path>: ...``; a schema the installed contract lacks is one too.
    """
    problems: list[str] = []
    for name, data in sorted(file_schemas.items()):
        if name.startswith("foxglove."):
            continue
        model = BY_SCHEMA.get(name)
        if model is None:
            problems.append(f"{name}: not a message of the installed contract")
            continue
        try:
            recorded = json.loads(data)
        except ValueError:
            problems.append(f"{name}: the file's schema is not JSON")
            continue
        installed = json.loads(json_schema(model))
        problems += [f"{name}: {d}" for d in schema_differences(recorded, installed)]
    return problems
