"""The error root of the foundation: bad input, with a message that names the field."""

from __future__ import annotations


class FoundationError(ValueError):
    """Bad input to a foundation model or function; the message names the field."""


class GridFieldError(FoundationError):
    """A grid field that cannot be built or sampled (shape, resolution, NaN)."""


class CameraError(FoundationError):
    """Camera intrinsics or mount that do not describe a pinhole camera on a rigid mount."""


class ScenarioError(FoundationError):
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
