"""The planner's manoeuvre logic, without ROS and without a real solver.

A stand-in feedback law (minimum-energy steering for ``A = 0, B = I``) lets the
tests check timing and hold semantics exactly; the propagation is checked
against an independent ODE integration.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ellipsoid_ros.core.manoeuvre import (
    Manoeuvre,
    ManoeuvreOptions,
    Phase,
    PlanRequest,
    in_target_set,
    same_obstacles,
)
from ellipsoid_ros.core.results import Certificate, SolveResult, Trajectory
from ellipsoid_ros.core.scenario import Obstacle, Scenario, Target, scenario_from_dict


def make_scenario(A: list[list[float]] | None = None, with_target: bool = True) -> Scenario:
    data: dict[str, object] = {
        "dimension": 2,
        "time": {"t0": 0.0, "t1": 2.0, "steps": 40},
        "initial": {"center": [0.0, 0.0], "shape": [[0.5, 0.0], [0.0, 0.5]]},
        "obstacles": [{"center": [9.0, 9.0], "configuration": [[0.1, 0.0], [0.0, 0.1]]}],
    }
    if A is not None:
        data["dynamics"] = {"A": A, "B": [[1.0, 0.0], [0.0, 1.0]]}
    if with_target:
        data["target"] = {"center": [4.0, 4.0], "configuration": [[0.36, 0.0], [0.0, 0.16]]}
    return scenario_from_dict(data)


class SteeringPolicy:
    """``u = (q_T − q)/(t_f − t)``, ``U = (X_T − X)/(t_f − t)``: reaches the target exactly at ``t_f``."""

    def __init__(self, target: Target, t_final: float) -> None:
        self.target = target
        self.t_final = t_final

    def control(self, t: float, q: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        remaining = max(self.t_final - t, 1e-9)
        return (self.target.center - q) / remaining, (self.target.shape - X) / remaining


class ConstantPolicy:
    def __init__(self, u: np.ndarray, U: np.ndarray) -> None:
        self.u, self.U = u, U

    def control(self, t: float, q: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.u, self.U


def fake_result(request: PlanRequest, policy: object | None = None, reaches: bool = True) -> SolveResult:
    s = request.scenario
    target = s.require_target()
    N = s.steps
    trajectory = Trajectory(
        t=s.times,
        q=np.repeat(s.q0[None], N + 1, axis=0),
        X=np.repeat(s.X0[None], N + 1, axis=0),
        u=np.zeros((N, s.m)),
        U=np.zeros((N, s.m, s.n)),
    )
    certificate = Certificate(
        certified=reaches,
        reached_target=reaches,
        terminal_center_error=0.0,
        terminal_configuration_error=0.0,
        min_clearance=1.0,
        max_violation=dict.fromkeys(("control_u", "control_U", "size_max", "size_min", "obstacle"), 0.0),
        tolerance=1e-6,
    )
    return SolveResult(
        method="paper",
        integrator="zoh",
        trajectory=trajectory,
        policy=policy or SteeringPolicy(target, request.t_final),  # type: ignore[arg-type]
        certificate=certificate,
        cost=0.0,
        value_at_t0=None,
        converged=True,
        iterations=1,
        solve_time_s=0.0,
    )


def obstacle(x: float, y: float, r: float = 0.3) -> Obstacle:
    return Obstacle(
        center=np.array([x, y]),
        configuration=np.eye(2) * r * r,
        velocity=np.zeros(2),
        gamma=0.0,
        name=f"ob_{x}_{y}",
    )


OPTIONS = ManoeuvreOptions(horizon=2.0, step=0.05, replan_period=0.5, geometry_tolerance=1e-3)


def test_a_scenario_target_starts_the_manoeuvre_at_t0() -> None:
    m = Manoeuvre(make_scenario(), OPTIONS)
    assert m.phase is Phase.PLANNING
    request = m.next_request(0.0)
    assert request is not None
    assert request.reasons == ("target",)
    s = request.scenario
    assert (s.t0, s.t1, s.steps) == (0.0, 2.0, 40)
    np.testing.assert_array_equal(s.q0, [0.0, 0.0])
    assert s.obstacles == ()  # the file's obstacles are not the planner's: the topic's are
    assert m.solving and m.next_request(0.0) is None  # one solve at a time


def test_without_a_target_it_stays_idle_and_still() -> None:
    m = Manoeuvre(make_scenario(with_target=False), OPTIONS)
    assert m.next_request(0.0) is None
    m.set_obstacles({("obs", 0): obstacle(1.0, 1.0)})
    assert m.next_request(0.1) is None
    command = m.tick(1.0)
    assert command.phase is Phase.IDLE
    np.testing.assert_array_equal(command.q, [0.0, 0.0])
    np.testing.assert_array_equal(command.u, [0.0, 0.0])


def test_the_steered_container_holds_the_target_after_the_final_time() -> None:
    m = Manoeuvre(make_scenario(), OPTIONS)
    request = m.next_request(0.0)
    assert request is not None and m.accept(request, fake_result(request))
    t = 0.0
    while t < 2.0:
        t = min(2.0, t + 0.02)
        command = m.tick(t)
    assert m.phase is Phase.HOLDING and m.reached_target
    np.testing.assert_allclose(command.setpoint_q, [4.0, 4.0], atol=1e-9)
    later = m.tick(5.0)
    np.testing.assert_array_equal(later.setpoint_q, [4.0, 4.0])
    np.testing.assert_array_equal(later.u, [0.0, 0.0])
    # After the final time obstacle changes do not replan: the manoeuvre is over.
    m.set_obstacles({("obs", 0): obstacle(4.0, 4.0)})
    assert m.next_request(5.0) is None


def test_a_container_that_misses_the_target_holds_where_it_ended() -> None:
    m = Manoeuvre(make_scenario(), OPTIONS)
    request = m.next_request(0.0)
    assert request is not None
    m.accept(
        request, fake_result(request, ConstantPolicy(np.array([1.0, 0.0]), np.zeros((2, 2))), reaches=False)
    )
    m.tick(0.0)  # controls are chosen at a tick and held until the next one
    m.tick(3.0)
    assert m.phase is Phase.HOLDING and m.reached_target is False
    hold = m.hold_state
    assert hold is not None
    np.testing.assert_allclose(hold[0], [2.0, 0.0])  # moved at u = (1, 0) until t_final = 2, then held


def test_propagation_between_ticks_is_the_exact_zoh_step() -> None:
    A = [[0.0, 1.0], [-1.0, 0.0]]
    m = Manoeuvre(make_scenario(A=A), ManoeuvreOptions(horizon=10.0, step=0.1))
    request = m.next_request(0.0)
    assert request is not None
    u, U = np.array([0.3, -0.2]), np.array([[0.1, 0.0], [0.05, -0.1]])
    m.accept(request, fake_result(request, ConstantPolicy(u, U)))
    ticks = np.concatenate([[0.0], np.cumsum(np.random.default_rng(3).uniform(0.01, 0.05, size=40))])
    for t in ticks:
        m.tick(float(t))
    A_ = np.array(A)
    q0, X0 = np.zeros(2), np.eye(2) * 0.5

    def rhs(_t: float, z: np.ndarray) -> np.ndarray:
        q, X = z[:2], z[2:].reshape(2, 2)
        return np.concatenate([A_ @ q + u, (A_ @ X + U).ravel()])

    exact = solve_ivp(rhs, (0.0, ticks[-1]), np.concatenate([q0, X0.ravel()]), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(m.q, exact.y[:2, -1], atol=1e-8)
    np.testing.assert_allclose(m.X, exact.y[2:, -1].reshape(2, 2), atol=1e-8)


def test_obstacle_changes_replan_with_the_same_final_time_and_are_coalesced() -> None:
    m = Manoeuvre(make_scenario(), OPTIONS)
    first = m.next_request(0.0)
    assert first is not None
    m.accept(first, fake_result(first))
    m.tick(0.4)
    assert m.set_obstacles({("obs", 0): obstacle(2.0, 2.0)})
    second = m.next_request(0.4)
    assert second is not None and second.reasons == ("obstacles",)
    assert second.t_final == 2.0 and second.scenario.t0 == 0.4
    assert second.scenario.steps == math.ceil(1.6 / 0.05)
    np.testing.assert_allclose(second.scenario.q0, m.q)
    assert len(second.scenario.obstacles) == 1
    m.accept(second, fake_result(second))
    # The publisher resends the same set: no change. A move within tolerance: no change.
    assert not m.set_obstacles({("obs", 0): obstacle(2.0, 2.0)})
    assert not m.set_obstacles({("obs", 0): obstacle(2.0 + 5e-4, 2.0)})
    assert m.next_request(0.5) is None
    # A real change inside replan_period waits, then goes as one coalesced request.
    assert m.set_obstacles({("obs", 0): obstacle(2.5, 2.0)})
    m.set_obstacles({("obs", 0): obstacle(2.6, 2.0), ("obs", 1): obstacle(3.0, 1.0)})
    assert m.seconds_until_request(0.6) == pytest.approx(0.3)
    assert m.next_request(0.6) is None
    third = m.next_request(0.9)
    assert third is not None and len(third.obstacles) == 2


def test_slow_drift_adds_up_to_a_change() -> None:
    m = Manoeuvre(make_scenario(), OPTIONS)
    first = m.next_request(0.0)
    assert first is not None
    m.set_obstacles({("obs", 0): obstacle(2.0, 2.0)})
    m.accept(first, fake_result(first))
    second = m.next_request(0.0)
    assert second is not None
    m.accept(second, fake_result(second))
    changes = [m.set_obstacles({("obs", 0): obstacle(2.0 + 4e-4 * k, 2.0)}) for k in range(1, 5)]
    assert changes == [False, False, True, True]  # each step is 4e-4 < 1e-3, the sum is not


def test_a_new_target_replans_at_once_and_a_stale_solution_is_discarded() -> None:
    m = Manoeuvre(make_scenario(), OPTIONS)
    first = m.next_request(0.0)
    assert first is not None
    new_target = Target(
        center=np.array([1.0, -1.0]), configuration=np.eye(2) * 0.2, shape=np.eye(2) * 0.2**0.5
    )
    assert m.set_target(new_target, 0.3)
    assert not m.set_target(new_target, 0.35)  # the same target again is no change
    assert not m.accept(first, fake_result(first))  # solved for the old target
    assert m.stats.replans_discarded == 1
    second = m.next_request(0.3)
    assert second is not None and second.reasons == ("target",)
    assert second.t_final == pytest.approx(2.3)


def test_a_failed_replan_keeps_the_last_good_plan() -> None:
    m = Manoeuvre(make_scenario(), OPTIONS)
    first = m.next_request(0.0)
    assert first is not None
    m.accept(first, fake_result(first))
    m.set_obstacles({("obs", 0): obstacle(2.0, 2.0)})
    second = m.next_request(0.2)
    assert second is not None
    m.fail(second, "Riccati escape at t=0.5")
    assert m.plan is not None and m.plan.request.id == first.id
    assert m.stats.replans_failed == 1 and "escape" in m.stats.last_failure
    assert m.phase is Phase.MOVING
    # It retries at the obstacle replan rate while the set still differs from the plan's.
    assert m.seconds_until_request(0.3) == pytest.approx(0.4)
    with pytest.raises(ValueError, match="not the one in flight"):
        m.fail(second, "again")


def test_feedback_replaces_the_propagated_state_and_the_setpoint_looks_ahead() -> None:
    m = Manoeuvre(make_scenario(), OPTIONS)
    request = m.next_request(0.0)
    assert request is not None
    m.accept(request, fake_result(request))
    measured = (np.array([1.0, 0.5]), np.eye(2) * 0.4)
    command = m.tick(1.0, measured=measured, lookahead=0.1)
    np.testing.assert_array_equal(command.q, measured[0])
    u_expected = (np.array([4.0, 4.0]) - measured[0]) / 1.0
    np.testing.assert_allclose(command.u, u_expected)
    np.testing.assert_allclose(command.setpoint_q, measured[0] + 0.1 * u_expected)


def test_helpers() -> None:
    target = make_scenario().require_target()
    assert in_target_set(target.center + 0.01, target.shape, target)
    assert not in_target_set(target.center + 0.1, target.shape, target)
    a = {("a", 1): obstacle(0.0, 0.0)}
    assert same_obstacles(a, dict(a), 0.0)
    assert not same_obstacles(a, {("a", 2): obstacle(0.0, 0.0)}, 1.0)
    with pytest.raises(ValueError, match="horizon"):
        Manoeuvre(make_scenario(), ManoeuvreOptions(horizon=0.0, step=0.1))


def test_a_parameter_change_replans_at_once_from_the_current_state() -> None:
    m = Manoeuvre(make_scenario(), OPTIONS)
    first = m.next_request(0.0)
    assert first is not None
    m.accept(first, fake_result(first))
    m.tick(0.0)
    m.tick(0.5)
    heavier = m.base.replace(weights=dataclasses.replace(m.base.weights, alpha=5.0))
    m.set_problem(heavier)
    request = m.next_request(0.5)
    assert request is not None and request.reasons == ("parameters",)
    assert request.scenario.weights.alpha == 5.0 and request.t_final == 2.0
    np.testing.assert_allclose(request.scenario.q0, m.q)


def test_a_failed_parameter_replan_is_retried_at_the_replan_rate_until_a_plan_is_taken() -> None:
    m = Manoeuvre(make_scenario(), OPTIONS)
    first = m.next_request(0.0)
    assert first is not None
    m.accept(first, fake_result(first))
    m.set_problem(m.base.replace(weights=dataclasses.replace(m.base.weights, alpha=5.0)))
    failed = m.next_request(0.5)
    assert failed is not None and failed.reasons == ("parameters",)
    m.fail(failed, "not certified")
    assert m.plan is not None and m.plan.request.id == first.id
    assert m.seconds_until_request(0.6) == pytest.approx(0.4)  # replan_period after the failed one
    assert m.next_request(0.6) is None
    again = m.next_request(1.0)
    assert again is not None and again.reasons == ("parameters",)
    m.accept(again, fake_result(again))
    assert m.seconds_until_request(1.1) is None  # taken: nothing pending
    m.set_problem(m.base.replace(weights=dataclasses.replace(m.base.weights, alpha=6.0)))
    assert m.seconds_until_request(1.1) == 0.0  # a new change goes at once
    during = m.next_request(1.1)
    assert during is not None
    m.set_problem(m.base.replace(weights=dataclasses.replace(m.base.weights, alpha=7.0)))  # while it solves
    m.fail(during, "not certified")
    assert m.seconds_until_request(1.2) == 0.0  # the newer change is not held back by that failure


class GridPolicy:
    """Piecewise constant on a grid, as the solvers' policies are: ``u = −k_i (q − q_T)`` on step ``i``."""

    def __init__(self, t0: float, h: float, target: Target) -> None:
        self.t0, self.h, self.target = t0, h, target

    def gain(self, t: float) -> float:
        return 0.5 + math.floor((t - self.t0) / self.h + 1e-9) * 0.05

    def control(self, t: float, q: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = self.gain(t)
        return -k * (q - self.target.center), -k * (X - self.target.shape)


@pytest.mark.parametrize("grid_substeps", [True, False])
def test_ticks_at_any_times_follow_the_plans_own_closed_loop(grid_substeps: bool) -> None:
    options = dataclasses.replace(OPTIONS, grid_substeps=grid_substeps)
    m = Manoeuvre(make_scenario(), options)
    request = m.next_request(0.0)
    assert request is not None
    s = request.scenario
    policy = GridPolicy(s.t0, s.h, s.require_target())
    m.accept(request, fake_result(request, policy))
    q, X = s.q0.copy(), s.X0.copy()
    for k in range(s.steps):  # A = 0, B = I: the exact step is x + h w
        u, U = policy.control(s.t0 + k * s.h, q, X)
        q, X = q + s.h * u, X + s.h * U
    ticks = np.cumsum(np.random.default_rng(7).uniform(0.005, 0.045, size=200))
    for t in ticks[ticks < 2.2]:  # the first tick comes after the plan started: it must not lose time
        m.tick(float(t))
    assert m.terminal_state is not None
    error = float(np.linalg.norm(m.terminal_state[0] - q))
    if grid_substeps:
        assert error < 1e-12
    else:
        # Holding a tick's controls across grid points is not the plan's loop, but close to it.
        assert 1e-4 < error < 0.1


def test_lagging_members_of_a_plan_that_arrives_are_held_on_the_target() -> None:
    m = Manoeuvre(make_scenario(), OPTIONS)
    request = m.next_request(0.0)
    assert request is not None
    m.accept(request, fake_result(request))  # the plan gets there; the measured members do not
    m.tick(1.0, measured=(np.array([1.0, 1.0]), np.eye(2) * 0.5))
    command = m.tick(2.5, measured=(np.array([3.0, 3.0]), np.eye(2) * 0.5))
    assert m.phase is Phase.HOLDING and m.holding_target and m.reached_target is False
    np.testing.assert_array_equal(command.setpoint_q, [4.0, 4.0])


@pytest.mark.parametrize("feedback", [False, True])
def test_a_plan_solved_after_the_final_time_is_not_flown_and_its_target_not_held(feedback: bool) -> None:
    m = Manoeuvre(make_scenario(), OPTIONS)
    request = m.next_request(0.0)
    assert request is not None
    measured = (np.array([0.5, 0.0]), np.eye(2) * 0.5) if feedback else None
    for t in (1.0, 2.2):  # the solve outlasts the 2 s horizon; the ticks go on without a plan
        assert m.tick(t, measured=measured).phase is Phase.PLANNING
    m.accept(request, fake_result(request))  # a plan that gets there, had it been flown from t = 0
    command = m.tick(2.3, measured=measured)
    assert m.phase is Phase.HOLDING and not m.holding_target and m.reached_target is False
    expected = [0.5, 0.0] if feedback else [0.0, 0.0]
    np.testing.assert_array_equal(command.setpoint_q, expected)  # where it is, no jump to (4, 4)


def test_a_moving_obstacle_is_planned_where_it_will_be_at_the_request() -> None:
    m = Manoeuvre(make_scenario(), OPTIONS)
    first = m.next_request(0.0)
    assert first is not None
    m.accept(first, fake_result(first))
    moving = dataclasses.replace(obstacle(2.0, 2.0), velocity=np.array([0.5, -0.25]))
    assert m.set_obstacles({("obs", 0): moving}, t=0.2)
    request = m.next_request(0.6)  # coalescing and message latency: planned 0.4 s after the sighting
    assert request is not None
    (planned,) = request.scenario.obstacles
    np.testing.assert_allclose(planned.center, [2.2, 1.9])
    np.testing.assert_allclose(
        planned.center_at(1.0, request.scenario.t0), [2.2, 1.9] + 0.4 * moving.velocity
    )
