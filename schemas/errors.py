"""The one error type of the wire contract."""

from __future__ import annotations


class WireError(ValueError):
    """A payload that does not satisfy the contract.

    Attributes:
        field: dotted path of the offending field (``"<payload>"`` when the bytes are
            not a msgpack map at all, ``"schema"`` for a wrong schema name or version).
        reason: human-readable cause, stable enough to be used as a counter key.
    """

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason

    @property
    def kind(self) -> str:
        """A short, bounded-cardinality label (``field: reason`` without values)."""
        return f"{self.field}: {self.reason.split(' (')[0][:80]}"
