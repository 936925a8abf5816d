"""One entry point for both methods, so the CLI and the planner do not care which one runs."""

from __future__ import annotations

from typing import Any

from .errors import ScenarioError
from .results import SolveResult
from .scenario import METHODS, Scenario


def solve(
    scenario: Scenario,
    method: str | None = None,
    integrator: str | None = None,
    warm_start: SolveResult | None = None,
    **options: Any,
) -> SolveResult:
    """Solve Problem 1 (MATH §3) with ``method`` (default: the scenario's).

    ``warm_start`` is a previous result (possibly for other obstacles or another
    start time); the paper method ignores it, the constrained method starts from it.

    Raises
    ------
    NoSolutionError
        When the method cannot produce a solution (e.g. the Riccati escape, MATH §4).
    """
    method = method or scenario.method
    if method not in METHODS:
        raise ScenarioError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    if integrator is not None:
        scenario = scenario.replace(integrator=integrator)
    if method == "paper":
        from .riccati import solve_paper

        return solve_paper(scenario, **options)
    from .ilqr import solve_constrained

    return solve_constrained(scenario, warm_start=warm_start, **options)
