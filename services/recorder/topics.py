"""Which key suffixes a recording or a replay takes (pure).

Patterns follow Zenoh's key expressions on the part after the namespace: ``*`` is one
chunk between slashes, ``**`` any number of chunks (none included), anything else must
match literally, e.g. ``sim/*`` matches ``sim/frame`` but not ``sim/a/b``; ``status/**``
matches every status key.
"""

from __future__ import annotations

from collections.abc import Sequence

DEFAULT_INCLUDE = ("**",)
DEFAULT_EXCLUDE = ("diag/**",)
"""By default everything under the namespace except the diagnostics keys."""


def _match(pattern: list[str], key: list[str]) -> bool:
    if not pattern:
        return not key
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_match(rest, key[i:]) for i in range(len(key) + 1))
    if not key:
        return False
    if head == "*" or head == key[0]:
        return _match(rest, key[1:])
    return False


def key_matches(pattern: str, suffix: str) -> bool:
    """Does the key suffix ``suffix`` (e.g. ``sim/frame``) match ``pattern``?"""
    return _match(pattern.split("/"), suffix.split("/"))


def check_pattern(pattern: str) -> str:
    """``pattern`` if it is a usable key pattern, else ValueError naming it."""
    chunks = pattern.split("/")
    if not pattern or pattern.startswith("/") or pattern.endswith("/") or "" in chunks:
        raise ValueError(f"keys: {pattern!r} is not a key pattern (empty chunk)")
    for c in chunks:
        if c not in ("*", "**") and any(ch in c for ch in "*$?#"):
            raise ValueError(f"keys: {pattern!r}: chunk {c!r} mixes a wildcard with text")
    return pattern


class KeyFilter:
    """Include patterns minus exclude patterns."""

    def __init__(
        self,
        include: Sequence[str] = DEFAULT_INCLUDE,
        exclude: Sequence[str] = DEFAULT_EXCLUDE,
    ) -> None:
        self.include = tuple(check_pattern(p) for p in include)
        self.exclude = tuple(check_pattern(p) for p in exclude)

    def __call__(self, suffix: str) -> bool:
        """Whether key ``suffix`` is recorded (included and not excluded)."""
        return any(key_matches(p, suffix) for p in self.include) and not any(
            key_matches(p, suffix) for p in self.exclude
        )
