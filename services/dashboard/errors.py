"""The dashboard's one error root."""

from __future__ import annotations


class DashboardError(ValueError):
    """Bad input to a dashboard core (the message names the offending argument)."""
