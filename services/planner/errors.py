"""The one error root of the planner package."""


class PlannerError(ValueError):
    """Bad input to the planner core; the message names the offending field."""
