"""Error root of the mapper package."""

from __future__ import annotations


class MapperError(ValueError):
    """Root of every error the mapper core raises; the message names the offending field."""


class ObservationError(MapperError):
    """A frame observation is malformed (bad shape, dtype, non-finite values, bad intrinsics)."""


class SnapshotError(MapperError):
    """A library snapshot cannot be decoded (corrupt, truncated, wrong format or version)."""


class ResumeError(MapperError):
    """The snapshot to resume from cannot be used (another scenario, unreadable)."""
