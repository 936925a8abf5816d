"""The paper reproduced (seed section 4): without the obstacle term the tube crosses the obstacle,
with it the tube avoids it, and both end in the target set. Judged by the exact certificate."""

from __future__ import annotations

from pathlib import Path

import pytest

from ellipsoid_ros.core.scenario import load_scenario
from ellipsoid_ros.core.solve import solve

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"


@pytest.mark.parametrize("integrator", ["zoh", "rk4"])
def test_without_obstacle_term_the_tube_crosses_the_obstacle(integrator: str) -> None:
    result = solve(load_scenario(SCENARIOS / "paper_no_obstacle.yaml"), integrator=integrator)
    c = result.certificate
    assert c.reached_target
    assert c.min_clearance < 0.0, f"expected overlap, smallest clearance {c.min_clearance}"


@pytest.mark.parametrize("integrator", ["zoh", "rk4"])
def test_with_obstacle_term_the_tube_avoids_the_obstacle(integrator: str) -> None:
    result = solve(load_scenario(SCENARIOS / "paper_obstacle.yaml"), integrator=integrator)
    c = result.certificate
    assert c.reached_target
    assert c.min_clearance > 0.0, f"expected clearance, smallest clearance {c.min_clearance}"


def test_3d_example_reaches_the_target_clear_of_the_obstacle() -> None:
    result = solve(load_scenario(SCENARIOS / "example_3d.yaml"))
    assert result.certificate.reached_target
    assert result.certificate.min_clearance > 0.0
