"""A replan that does not certify: keep the plan in force while its rest holds, else say so (issue 5).

Real solves of ``paper_obstacle.yaml`` by the constrained method. The replan is solved
from the state 30 steps into the first plan, with one obstacle more; a solve cut off
after one iteration (``max_iterations=1``) stands for one that stalls. The rest of the
first plan is judged by the exact certificate against the replan's problem.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ellipsoid_ros.core.certificate import certify
from ellipsoid_ros.core.ilqr import solve_constrained
from ellipsoid_ros.core.manoeuvre import (
    Plan,
    PlanRequest,
    Verdict,
    judge_uncertified,
    meets_constraints,
    remaining_trajectory,
    worst_violation,
)
from ellipsoid_ros.core.results import Certificate, SolveResult
from ellipsoid_ros.core.scenario import Obstacle, Scenario, load_scenario

SCENARIO = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "paper_obstacle.yaml"
SPLIT = 30  # the replan starts at this step of the first plan


@pytest.fixture(scope="module")
def first() -> tuple[Scenario, SolveResult]:
    base = load_scenario(SCENARIO)
    result = solve_constrained(base)
    assert result.certificate.certified
    return base, result


def ball(center: np.ndarray, radius: float, name: str) -> Obstacle:
    return Obstacle(
        center=np.asarray(center, dtype=np.float64),
        configuration=np.eye(2) * radius**2,
        velocity=np.zeros(2),
        gamma=0.0,
        name=name,
    )


def replan(first: tuple[Scenario, SolveResult], extra: Obstacle) -> tuple[PlanRequest, Plan, float]:
    """The request of a replan from step ``SPLIT`` of the first plan with ``extra`` added, and that plan."""
    base, result = first
    tr = result.trajectory
    scenario = base.replace(
        t0=float(tr.t[SPLIT]),
        steps=base.steps - SPLIT,
        q0=tr.q[SPLIT].copy(),
        X0=tr.X[SPLIT].copy(),
        obstacles=(*base.obstacles, extra),
    )
    plan = Plan(PlanRequest(0, ("target",), base, base.t0, base.t1, 1, {}), result)
    request = PlanRequest(1, ("obstacles",), scenario, scenario.t0, scenario.t1, 1, {})
    return request, plan, float(tr.t[SPLIT]) + 0.5 * base.h  # "now": inside step SPLIT


def judged(
    first: tuple[Scenario, SolveResult], extra: Obstacle, **options: float
) -> tuple[Verdict, SolveResult, Certificate]:
    request, plan, now = replan(first, extra)
    new = solve_constrained(request.scenario, **options)
    remainder = certify(request.scenario, remaining_trajectory(plan.result.trajectory, now))
    return judge_uncertified(request, new, plan, remainder), new, remainder


def beside_the_path(first: tuple[Scenario, SolveResult], offset: float) -> Obstacle:
    """A ball of radius 0.15 ``offset`` to the left of the first plan's centre at step 60."""
    q = first[1].trajectory.q
    along = q[61] - q[59]
    normal = np.array([-along[1], along[0]]) / np.linalg.norm(along)
    return ball(q[60] + offset * normal, 0.15, "beside")


def test_the_rest_of_a_trajectory_starts_at_the_step_that_holds_then() -> None:
    base = load_scenario(SCENARIO)
    result = solve_constrained(base, max_iterations=1)
    tr = result.trajectory
    rest = remaining_trajectory(tr, float(tr.t[10]) + 0.3 * base.h)
    assert rest.steps == base.steps - 10
    np.testing.assert_array_equal(rest.t, tr.t[10:])
    np.testing.assert_array_equal(rest.U, tr.U[10:])
    assert remaining_trajectory(tr, float(tr.t[0]) - 1.0).steps == base.steps
    assert remaining_trajectory(tr, float(tr.t[-1]) + 1.0).steps == 1  # the last step, never empty


def test_the_plan_in_force_is_kept_while_its_rest_still_meets_the_constraints(
    first: tuple[Scenario, SolveResult],
) -> None:
    verdict, new, remainder = judged(first, ball(np.array([-3.0, 5.0]), 0.3, "far"), max_iterations=1)
    assert not new.certificate.certified  # the stalled replan
    assert meets_constraints(remainder) and remainder.min_clearance >= first[0].constraints.delta
    assert not verdict.fly_new and verdict.level == "WARN"
    assert verdict.message.startswith("plan 1 not certified (") and "keeping plan 0" in verdict.message


def test_a_new_plan_that_only_misses_an_unreachable_target_is_flown_and_said_loudly(
    first: tuple[Scenario, SolveResult],
) -> None:
    """An obstacle dropped on the target: the first plan runs into it, the new one is clear of it."""
    target = first[0].require_target().center
    verdict, new, remainder = judged(first, ball(target, 0.3, "on_target"))
    assert not new.certificate.certified and not new.certificate.reached_target
    assert meets_constraints(new.certificate) and not meets_constraints(remainder)
    assert verdict.fly_new and verdict.level == "ERROR"
    assert "the rest of plan 0 breaks (3)-(6)" in verdict.message and "'on_target'" in verdict.message
    assert verdict.message.endswith("(3)-(6) hold, the target set is missed")


@pytest.mark.parametrize(("offset", "fly_new"), [(0.3, True), (0.45, False)])
def test_when_both_plans_break_the_constraints_the_one_that_breaks_them_less_is_flown(
    first: tuple[Scenario, SolveResult], offset: float, fly_new: bool
) -> None:
    """A ball beside the first plan's path: the stalled replan breaks (3)-(6) more, or less, than its rest."""
    verdict, new, remainder = judged(first, beside_the_path(first, offset), max_iterations=1)
    assert not meets_constraints(new.certificate) and not meets_constraints(remainder)
    assert (worst_violation(new.certificate) < worst_violation(remainder)) is fly_new  # the cases are apart
    assert verdict.fly_new is fly_new and verdict.level == "ERROR"
    assert ("flying it, since" if fly_new else "keeping plan 0 although") in verdict.message


def test_a_replan_cut_off_by_its_time_limit_says_so(first: tuple[Scenario, SolveResult]) -> None:
    verdict, new, remainder = judged(first, ball(np.array([-3.0, 5.0]), 0.3, "far"), time_limit=1e-9)
    assert new.details["time_limit_reached"] and meets_constraints(remainder)
    assert not verdict.fly_new and verdict.message.startswith(
        "plan 1 not certified, cut off by its time limit ("
    )


def test_a_kept_plan_that_misses_the_target_set_is_said_loudly(first: tuple[Scenario, SolveResult]) -> None:
    """The plan in force was itself flown without reaching the target set (an earlier verdict)."""
    request, plan, now = replan(first, ball(np.array([-3.0, 5.0]), 0.3, "far"))
    new = solve_constrained(request.scenario, max_iterations=1)
    remainder = certify(request.scenario, remaining_trajectory(plan.result.trajectory, now))
    assert meets_constraints(remainder) and remainder.reached_target
    missed = dataclasses.replace(remainder, certified=False, reached_target=False)
    verdict = judge_uncertified(request, new, plan, missed)
    assert not verdict.fly_new and verdict.level == "ERROR"
    assert verdict.message.endswith(
        "keeping plan 0, whose rest meets (3)-(6) for the current obstacles but misses the target set"
    )


def test_without_a_plan_in_force_the_new_plan_is_flown_and_said_loudly(
    first: tuple[Scenario, SolveResult],
) -> None:
    request, _, _ = replan(first, ball(np.array([-3.0, 5.0]), 0.3, "far"))
    new = solve_constrained(request.scenario, max_iterations=1)
    verdict = judge_uncertified(request, new, None, None)
    assert verdict.fly_new and verdict.level == "ERROR" and "(no plan in force)" in verdict.message
