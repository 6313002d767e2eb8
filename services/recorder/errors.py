"""Errors of the recorder and the replayer."""

from __future__ import annotations


class RecordingError(ValueError):
    """A recording that cannot be written or read as asked; the message says why."""


class SchemaMismatchError(RecordingError):
    """A file whose message schemas differ from the installed ones (names message and field)."""
