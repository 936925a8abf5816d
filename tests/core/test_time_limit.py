"""The constrained solve's ``time_limit``: a solve out of time returns the point it reached, judged.

No wall-clock bounds are asserted (timing belongs in ``bench/``): a limit far below a
solve's set-up time stops it before its first iteration, which is deterministic.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from ellipsoid_ros.core.certificate import certify
from ellipsoid_ros.core.errors import ScenarioError
from ellipsoid_ros.core.ilqr import solve_constrained
from ellipsoid_ros.core.scenario import Obstacle, load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"
TINY = 1e-9  # seconds: passed before the first iteration can start


def test_a_limit_that_is_not_reached_changes_nothing() -> None:
    scenario = load_scenario(SCENARIOS / "paper_obstacle.yaml")
    free = solve_constrained(scenario)
    limited = solve_constrained(scenario, time_limit=1e6)
    assert limited.converged and limited.certificate.certified
    assert limited.iterations == free.iterations
    assert limited.details["objective"] == free.details["objective"]
    np.testing.assert_array_equal(limited.trajectory.U, free.trajectory.U)
    assert limited.details["time_limit_reached"] is False and free.details["time_limit_reached"] is False
    assert "time limit" not in limited.message


def test_a_solve_out_of_time_returns_the_point_it_reached_with_its_certificate() -> None:
    scenario = load_scenario(SCENARIOS / "constrained_3d.yaml")
    result = solve_constrained(scenario, time_limit=TINY)
    assert result.iterations == 0 and not result.converged
    assert result.details["time_limit_reached"] is True
    assert result.message.endswith(f"; time limit of {TINY:g} s reached")
    # The certificate is the exact one of the point returned (here: the initial guess, not safe).
    again = certify(scenario, result.trajectory)
    assert result.certificate.certified is again.certified is False
    assert result.certificate.max_violation == again.max_violation
    N, nw, nz = scenario.steps, scenario.m * (1 + scenario.n), scenario.n * (1 + scenario.n)
    assert result.details["gains"].shape == (N, nw, nz)  # a policy to fly all the same


def test_no_fallback_attempt_starts_once_the_time_is_up() -> None:
    """A target inside an obstacle: without a limit the solve retries with the target in the cost only.

    From 30 steps into the plan of ``paper_obstacle.yaml`` (from there the retry meets (3)-(6)).
    """
    base = load_scenario(SCENARIOS / "paper_obstacle.yaml")
    path = solve_constrained(base).trajectory
    cover = Obstacle(
        center=base.require_target().center.copy(),
        configuration=np.eye(2) * 0.09,
        velocity=np.zeros(2),
        gamma=0.0,
        name="on_target",
    )
    scenario = base.replace(
        t0=float(path.t[30]),
        steps=base.steps - 30,
        q0=path.q[30].copy(),
        X0=path.X[30].copy(),
        obstacles=(*base.obstacles, cover),
    )
    free = solve_constrained(scenario)
    assert free.details["target_enforced"] is False and "first_attempt" in free.details  # the retry ran
    assert free.message.startswith("target set not reachable")
    limited = solve_constrained(scenario, time_limit=TINY)
    assert limited.details["target_enforced"] is True and "first_attempt" not in limited.details
    assert limited.details["time_limit_reached"] is True and not limited.certificate.certified


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, True, "1"])
def test_a_bad_time_limit_is_refused_with_its_name(bad: object) -> None:
    scenario = load_scenario(SCENARIOS / "paper_obstacle.yaml")
    with pytest.raises(ScenarioError, match="time_limit"):
        solve_constrained(scenario, time_limit=bad)


def test_a_solve_that_ends_unconverged_within_its_limit_is_not_reported_as_cut_off() -> None:
    scenario = load_scenario(SCENARIOS / "paper_obstacle.yaml")
    result = solve_constrained(scenario, max_iterations=1, time_limit=1e6)
    assert not result.converged  # it ran out of iterations (each attempt one), not of time
    assert result.details["time_limit_reached"] is False and "time limit" not in result.message


def test_out_of_time_the_attempt_that_breaks_the_constraints_least_is_returned() -> None:
    """As when the time runs out early in a fallback attempt, after an earlier one got further."""
    from ellipsoid_ros.core.ilqr import ConstrainedOptions, _out_of_time_result

    scenario = load_scenario(SCENARIOS / "paper_obstacle.yaml")
    further = solve_constrained(scenario, max_iterations=3)
    barely = solve_constrained(scenario, time_limit=TINY)
    worst = [max(r.certificate.max_violation.values()) for r in (further, barely)]
    assert worst[0] < worst[1]  # the case: the later attempt is the worse one
    opts = ConstrainedOptions(time_limit=TINY)
    picked = _out_of_time_result(barely, [further, barely], opts)
    np.testing.assert_array_equal(picked.trajectory.U, further.trajectory.U)
    assert picked.iterations == further.iterations + barely.iterations
    assert picked.message == (
        f"{further.message}; time limit of {TINY:g} s reached "
        "(the point of attempt 1 of 2, which breaks (3)-(6) least)"
    )
    assert picked.details["attempts"] == 2 and picked.details["returned_attempt"] == 1
    kept = _out_of_time_result(further, [barely, further], opts)  # the last is the better: kept
    np.testing.assert_array_equal(kept.trajectory.U, further.trajectory.U)


def test_out_of_time_a_certified_result_is_never_swapped_for_one_that_misses_the_target() -> None:
    from ellipsoid_ros.core.ilqr import ConstrainedOptions, _out_of_time_result

    scenario = load_scenario(SCENARIOS / "paper_obstacle.yaml")
    done = solve_constrained(scenario)
    assert done.certificate.certified
    inside = dataclasses.replace(  # certified, within the tolerance but not exactly 0
        done,
        certificate=dataclasses.replace(
            done.certificate, max_violation={**done.certificate.max_violation, "obstacle": 1e-7}
        ),
    )
    clear = dataclasses.replace(  # nothing violated, the target missed
        done,
        certificate=dataclasses.replace(done.certificate, certified=False, reached_target=False),
    )
    picked = _out_of_time_result(inside, [clear, inside], ConstrainedOptions(time_limit=1.0))
    assert picked.certificate is inside.certificate and "attempt" not in picked.message
