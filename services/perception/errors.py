"""The one error root of the perception package."""

from __future__ import annotations


class PerceptionError(ValueError):
    """Root of every error the perception core raises; the message names the offending field."""


class FrameError(PerceptionError):
    """A frame the core cannot turn into a pose at all (e.g. non-finite odometry)."""
