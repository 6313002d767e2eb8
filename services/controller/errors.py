"""Error root of the controller package."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from services.controller.qp import QpProblem, QpSolution


class ControllerError(ValueError):
    """Root of every error the controller core raises."""


class NoSolutionFoundError(ControllerError):
    """The QP solver did not return a solution; carries the problem and the solver's answer."""

    def __init__(self, problem: QpProblem, solution: QpSolution) -> None:
        self.problem = problem
        self.solution = solution
        kind = "slack" if problem.n_slack else "hard"
        super().__init__(
            f"QP ({kind}, {problem.n_vars} variables, {problem.C_csc.shape[0]} inequalities) "
            f"not solved: status={solution.status} after {solution.iterations} iterations"
        )
