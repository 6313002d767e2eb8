"""The one error root of the simulator package."""

from __future__ import annotations


class SimulatorError(ValueError):
    """Any error of the simulator: bad settings, bad command, bad event."""
