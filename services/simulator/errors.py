"""The one error root of the simulator package."""

from __future__ import annotations


class SimulatorError(ValueError):
    """Any error of the simulator: bad settings, bad scenario, bad command."""


class ScenarioError(SimulatorError):
    """A scenario file that cannot be read or does not describe a valid scene.

    Attributes:
        source: the file (or scenario name) that was being loaded.
        problems: one ``"<field path>: <reason>"`` line per problem found.
    """

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = list(problems)
        lines = "\n  ".join(self.problems)
        super().__init__(f"invalid scenario {source}:\n  {lines}")
