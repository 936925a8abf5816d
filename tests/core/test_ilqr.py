"""The constrained method (MATH §6): certified plans checked independently of the solver and of the
certificate, the unconstrained special case against the paper method, warm starts, infeasible cases,
the feedback policy and the result's contents."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

from ellipsoid_ros.core import ilqr
from ellipsoid_ros.core.constraints import to_vector
from ellipsoid_ros.core.dynamics import discretize
from ellipsoid_ros.core.ellipsoid import signed_distances
from ellipsoid_ros.core.errors import ScenarioError
from ellipsoid_ros.core.ilqr import FeedbackPolicy, solve_constrained
from ellipsoid_ros.core.results import CONSTRAINT_KEYS, SolveResult
from ellipsoid_ros.core.riccati import solve_paper
from ellipsoid_ros.core.scenario import Obstacle, Scenario, load_scenario
from ellipsoid_ros.core.solve import solve

SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"
TOL = 1e-6


def scenario(name: str) -> Scenario:
    return load_scenario(SCENARIOS / f"{name}.yaml")


def without_obstacle_weights(sc: Scenario) -> Scenario:
    obstacles = tuple(dataclasses.replace(ob, gamma=0.0) for ob in sc.obstacles)
    return sc.replace(obstacles=obstacles, weights=dataclasses.replace(sc.weights, gamma_obstacle=0.0))


# --------------------------------------------------------------------------- an independent check


def intra_step_states(sc: Scenario, result: SolveResult, fine: int) -> tuple[np.ndarray, ...]:
    """The exact path of the output tables (ZOH, MATH §5b) at ``fine`` points per step, and t1."""
    tr = result.trajectory
    t, q, X, u, U = tr.t, tr.q, tr.X, tr.u, tr.U
    h = float(t[1] - t[0])
    times, qs, Xs = [], [], []
    for j in range(fine):
        A_s, B_s = discretize(sc.A, sc.B, h * j / fine)
        times.append(t[:-1] + h * j / fine)
        qs.append(q[:-1] @ A_s.T + u @ B_s.T)
        Xs.append(np.einsum("ab,kbc->kac", A_s, X[:-1]) + np.einsum("ab,kbc->kac", B_s, U))
    times.append(t[-1:])
    qs.append(q[-1:])
    Xs.append(X[-1:])
    return np.concatenate(times), np.concatenate(qs), np.concatenate(Xs)


def independent_violations(sc: Scenario, result: SolveResult, fine: int = 32) -> dict[str, float]:
    """Every constraint (3)–(6) re-evaluated from the output tables, without the solver or the certificate.

    Clearances come from a dense sampling of unit directions (2-D) or from the geometry
    helper's signed distance (any n); states between samples from the exact ZOH map.
    """
    c = sc.constraints
    tr = result.trajectory
    out = dict.fromkeys(CONSTRAINT_KEYS, 0.0)
    if math.isfinite(c.mu):
        out["control_u"] = max(0.0, float(np.max(np.linalg.norm(tr.u, axis=1) - c.mu)))
    if math.isfinite(c.nu):
        out["control_U"] = max(0.0, float(np.max(np.linalg.norm(tr.U, axis=(1, 2)) - c.nu)))
    times, q, X = intra_step_states(sc, result, fine)
    sigma = np.linalg.svd(X, compute_uv=False)
    if math.isfinite(c.r_max):
        out["size_max"] = max(0.0, float(np.max(sigma[:, 0] - c.r_max)))
    if c.r_min > 0:
        out["size_min"] = max(0.0, float(np.max(c.r_min - sigma[:, -1])))
    clearance = math.inf
    Q = np.einsum("kij,klj->kil", X, X)
    for ob in sc.obstacles:
        centres = ob.center_at(times, sc.t0)
        if sc.n == 2:
            theta = np.linspace(0.0, 2 * np.pi, 4000, endpoint=False)
            L = np.stack([np.cos(theta), np.sin(theta)], axis=1)
            f = (
                (q - centres) @ L.T
                - np.sqrt(np.einsum("ti,kij,tj->kt", L, Q, L))
                - np.sqrt(np.einsum("ti,ij,tj->t", L, ob.configuration, L))[None, :]
            )
            # Refine the best sampled direction by a local dense scan (the maximum is smooth when disjoint).
            best = theta[np.argmax(f, axis=1)]
            local = best[:, None] + np.linspace(-2e-3, 2e-3, 201)[None, :]
            Ll = np.stack([np.cos(local), np.sin(local)], axis=2)
            fl = (
                np.einsum("kti,ki->kt", Ll, q - centres)
                - np.sqrt(np.einsum("kti,kij,ktj->kt", Ll, Q, Ll))
                - np.sqrt(np.einsum("kti,ij,ktj->kt", Ll, ob.configuration, Ll))
            )
            sd = fl.max(axis=1)
        else:
            sd = signed_distances(q, Q, centres, ob.configuration).values
        clearance = min(clearance, float(sd.min()))
        out["obstacle"] = max(out["obstacle"], c.delta - float(sd.min()))
    out["min_clearance"] = clearance
    target = sc.require_target()
    out["target_center"] = float(np.linalg.norm(tr.q[-1] - target.center))
    out["target_configuration"] = float(np.linalg.norm(tr.Q[-1] - target.configuration))
    return out


def assert_safe(sc: Scenario, result: SolveResult) -> None:
    """Certified, and the independent re-evaluation agrees: (3)–(6) within the tolerance, target reached."""
    assert result.certificate.certified, result.message
    check = independent_violations(sc, result)
    for key in CONSTRAINT_KEYS:
        assert check[key] <= TOL, (key, check[key])
        assert result.certificate.max_violation[key] <= TOL
    target = sc.require_target()
    assert check["target_center"] <= target.tolerance_center
    assert check["target_configuration"] <= target.tolerance_configuration
    if sc.obstacles:
        # The certificate's smallest clearance is a lower bound of the true one; the dense check an
        # upper bound (finitely many times); both sit at δ here.
        assert result.certificate.min_clearance <= check["min_clearance"] + 1e-7
        assert abs(result.certificate.min_clearance - check["min_clearance"]) < 1e-5


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def paper_scenario() -> Scenario:
    return scenario("paper_obstacle")


@pytest.fixture(scope="module")
def paper_result(paper_scenario: Scenario) -> SolveResult:
    return solve_constrained(paper_scenario)


@pytest.fixture(scope="module")
def gap_result() -> tuple[Scenario, SolveResult]:
    sc = scenario("gap")
    return sc, solve_constrained(sc)


# --------------------------------------------------------------------------- certified plans


def test_paper_scenario_is_certified_and_checks_out_independently(
    paper_scenario: Scenario, paper_result: SolveResult
) -> None:
    assert_safe(paper_scenario, paper_result)
    # The unconstrained optimum crosses the obstacle, so the clearance constraint is active.
    free = solve_paper(without_obstacle_weights(paper_scenario), certify_result=False)
    assert independent_violations(paper_scenario, free, fine=4)["obstacle"] > 0.1
    # Active: the clearance sits at δ plus the solver's safety margin (10 × tolerance by default).
    margin = paper_result.details["margin"]
    assert 0.0 <= paper_result.certificate.min_clearance - paper_scenario.constraints.delta < 2 * margin
    # Optimality: the price of the detour over the unconstrained optimum is positive.
    assert paper_result.details["objective"] > free.cost


def spy_on(monkeypatch: pytest.MonkeyPatch, name: str) -> list[Any]:
    """Replace ``ilqr.<name>`` by a wrapper that records what each call returned."""
    returned: list[Any] = []
    original = getattr(ilqr, name)

    def spy(*args: Any, **kwargs: Any) -> Any:
        returned.append(original(*args, **kwargs))
        return returned[-1]

    monkeypatch.setattr(ilqr, name, spy)
    return returned


def test_a_certified_converged_point_needs_no_search_between_check_points(
    paper_scenario: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    """At 8 check points per step (the default) the converged point's certificate holds, so the
    search for peaks between the check points is skipped and that certificate, computed once, is
    the result's."""
    searches = spy_on(monkeypatch, "_refinement_points")
    certificates = spy_on(monkeypatch, "certify")
    result = solve_constrained(paper_scenario)
    assert result.converged and result.certificate.certified
    assert searches == [] and certificates == [result.certificate]
    assert result.details["extra_check_points"] == 0
    assert_safe(paper_scenario, result)


def test_peaks_between_sparse_check_points_get_check_points_of_their_own(
    paper_scenario: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    """At one check point per step the clearance dips between them by more than the tolerance:
    the first converged point's certificate fails, the search adds check points where the dips
    are, and the plan it then converges to is certified and checks out independently."""
    searches = spy_on(monkeypatch, "_refinement_points")
    certificates = spy_on(monkeypatch, "certify")
    result = solve_constrained(paper_scenario, substeps=1)
    assert not certificates[0].certified and certificates[0].max_violation["obstacle"] > TOL
    assert searches and searches[0][0].size > 0
    assert result.details["extra_check_points"] > 0
    assert result.certificate is certificates[-1]
    assert_safe(paper_scenario, result)


def test_without_the_certificate_the_search_between_check_points_still_runs(
    paper_scenario: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    searches = spy_on(monkeypatch, "_refinement_points")
    certificates = spy_on(monkeypatch, "certify")
    result = solve_constrained(paper_scenario, certify_result=False)
    assert result.converged and not result.certificate.certified
    assert len(searches) == 1 and certificates == []
    assert independent_violations(paper_scenario, result)["obstacle"] <= TOL


def test_gap_is_passed_by_changing_the_shape(gap_result: tuple[Scenario, SolveResult]) -> None:
    sc, result = gap_result
    assert_safe(sc, result)
    walls = sc.obstacles
    gap = (walls[0].center[1] - math.sqrt(walls[0].configuration[1, 1])) - (
        walls[1].center[1] + math.sqrt(walls[1].configuration[1, 1])
    )
    start_width = 2 * float(np.linalg.svd(sc.X0, compute_uv=False).min())
    assert gap < start_width  # the container does not fit as it starts
    # Where it passes the narrowest place (x = 2, between the walls' tips) its half-height, the
    # support in y, is at most (gap − 2δ) / 2 (the walls' ends are round, so only near x = 2).
    tr = result.trajectory
    nearest = int(np.argmin(np.abs(tr.q[:, 0] - walls[0].center[0])))
    assert abs(tr.q[nearest, 0] - walls[0].center[0]) < 0.03 and abs(tr.q[nearest, 1]) < 0.02
    assert math.sqrt(tr.Q[nearest, 1, 1]) <= (gap - 2 * sc.constraints.delta) / 2 + 2e-3
    sigma = np.linalg.svd(tr.X, compute_uv=False)
    assert sigma.min() >= sc.constraints.r_min - TOL
    assert sigma[:, -1].min() < 0.26  # it shrank in one direction from 0.5


def test_moving_obstacle_is_cleared_at_its_position_of_the_moment() -> None:
    sc = scenario("moving_obstacle")
    assert any(ob.moving for ob in sc.obstacles)
    result = solve_constrained(sc)
    assert_safe(sc, result)
    # The clearance that matters is the one from where the obstacle is at each moment: against its
    # start position, frozen, the plan's clearance is a different number.
    index = next(i for i, ob in enumerate(sc.obstacles) if ob.moving)
    moving = sc.obstacles[index]
    alone = sc.replace(obstacles=(moving,))
    frozen = sc.replace(obstacles=(dataclasses.replace(moving, velocity=0.0 * moving.velocity),))
    along = independent_violations(alone, result)["min_clearance"]
    assert abs(along - result.certificate.clearance_per_obstacle[index]) < 1e-5
    assert abs(independent_violations(frozen, result)["min_clearance"] - along) > 1e-2


def test_three_dimensions_with_a_rectangular_B() -> None:
    sc = scenario("constrained_3d")
    assert sc.B.shape == (3, 2) and len(sc.obstacles) == 3 and any(ob.moving for ob in sc.obstacles)
    result = solve_constrained(sc)
    assert_safe(sc, result)
    assert result.trajectory.u.shape == (100, 2) and result.trajectory.U.shape == (100, 2, 3)


def constrained_3d_with_a_ball_beside_the_path() -> Scenario:
    """``constrained_3d`` with a ball of radius 0.15 beside the straight path (the bench's added obstacle).

    Feasible (a warm start from the solution without the ball certifies it); the cold start's
    tie-break sends the path to the side where the container is held at ``r_min``: a hard solve
    that stalls there, or converges slowly, depending on the last bits of the arithmetic.
    """
    base = scenario("constrained_3d")
    ball = Obstacle(
        center=np.array([0.8077350269189627, 0.6922649730810373, 0.75]),
        configuration=0.0225 * np.eye(3),
        velocity=np.zeros(3),
        gamma=0.0,
        name="added",
    )
    return base.replace(obstacles=(*base.obstacles, ball))


def test_the_other_side_of_the_tie_break_is_the_mirror_nudge() -> None:
    sc = constrained_3d_with_a_ball_beside_the_path()
    P = ilqr._problem(sc, ilqr.ConstrainedOptions())
    w = ilqr._unconstrained_controls(P)
    chosen = ilqr._break_symmetry(P, w)
    other = ilqr._break_symmetry(P, w, other_side=True)
    assert np.abs(chosen - w).max() > 1e-3  # the unconstrained path runs into an obstacle: nudged
    assert np.allclose(other - w, -(chosen - w), rtol=0.0, atol=1e-12)


def test_a_cold_start_stalled_on_the_chosen_side_is_solved_from_the_other(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The fallback order: chosen side, again without the target set, then the other side.

    Which problems stall is a matter of rounding (the 3-D ball case below stalls on the chosen
    side, or converges there, as the last bits of the Newton steps change), so the stall is
    stood in for: the attempts on the chosen side are solved for real and then reported as not
    converged. The other side is a real, certified solve.
    """
    sc = scenario("paper_obstacle")
    real_solve = ilqr._solve
    calls: list[tuple[bool, bool]] = []

    def chosen_side_stalls(
        scenario: Scenario, opts: ilqr.ConstrainedOptions, *args: object, **kwargs: object
    ) -> SolveResult:
        other_side = bool(kwargs.get("other_side", False))
        calls.append((other_side, opts.enforce_target))
        result = real_solve(scenario, opts, *args, **kwargs)  # type: ignore[arg-type]
        if other_side:
            return result
        stalled = dataclasses.replace(result.certificate, certified=False, failures=("stalled",))
        return dataclasses.replace(result, converged=False, certificate=stalled)

    monkeypatch.setattr(ilqr, "_solve", chosen_side_stalls)
    result = solve_constrained(sc)
    assert calls == [(False, True), (False, False), (True, True)]
    assert result.details["nudge"] == "other side"
    assert result.details["other_side_after"] > 0
    assert result.details["target_enforced"]
    assert_safe(sc, result)


def test_the_3d_ball_case_is_certified_from_a_cold_start() -> None:
    sc = constrained_3d_with_a_ball_beside_the_path()
    assert_safe(sc, solve_constrained(sc))


def random_scenario(
    offset: float, target_y: float, a: float, b: float, angle: float, steps: int = 30
) -> Scenario:
    """An obstacle near the middle of the straight path, in open space, with loose bounds: always feasible.

    ``offset`` 0 puts the obstacle on the straight line: a tie between passing left and right.
    """
    R = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    start, goal = np.array([0.0, 0.0]), np.array([3.0, target_y])
    normal = np.array([-(goal - start)[1], (goal - start)[0]]) / np.linalg.norm(goal - start)
    obstacle = Obstacle(
        center=0.5 * (start + goal) + offset * normal,
        configuration=R @ np.diag([a * a, b * b]) @ R.T,
        velocity=np.zeros(2),
        gamma=0.0,
        name="random",
    )
    base = scenario("paper_obstacle")
    target = dataclasses.replace(base.require_target(), center=goal)
    return base.replace(
        steps=steps,
        X0=0.3 * np.eye(2),
        target=dataclasses.replace(target, configuration=0.09 * np.eye(2), shape=0.3 * np.eye(2)),
        obstacles=(obstacle,),
        constraints=dataclasses.replace(base.constraints, mu=20.0, nu=10.0, r_min=0.1, r_max=0.6),
    )


def test_seeded_random_feasible_scenarios_are_all_certified() -> None:
    rng = np.random.default_rng(7)
    for _ in range(8):
        sc = random_scenario(
            offset=float(rng.uniform(0.0, 0.25) * rng.choice([-1.0, 1.0])),
            target_y=float(rng.uniform(-0.8, 0.8)),
            a=float(rng.uniform(0.15, 0.35)),
            b=float(rng.uniform(0.15, 0.35)),
            angle=float(rng.uniform(0.0, math.pi)),
        )
        assert_safe(sc, solve_constrained(sc))


@settings(max_examples=4, deadline=None, derandomize=True, phases=[Phase.explicit, Phase.generate])
@given(
    offset=st.floats(-0.25, 0.25),
    target_y=st.floats(-0.8, 0.8),
    a=st.floats(0.15, 0.35),
    b=st.floats(0.15, 0.35),
    angle=st.floats(0.0, math.pi),
)
def test_random_feasible_scenarios_are_never_certified_wrongly(
    offset: float, target_y: float, a: float, b: float, angle: float
) -> None:
    """On any feasible instance (edge cases included) the certificate agrees with an independent check,
    and the plan is within 1e-4 of every constraint even where the solver stalls short of the tolerance."""
    sc = random_scenario(offset, target_y, a, b, angle)
    result = solve_constrained(sc)
    check = independent_violations(sc, result)
    if result.certificate.certified:
        assert all(check[key] <= TOL for key in CONSTRAINT_KEYS)
    else:
        assert result.certificate.failures and not result.message.startswith("certified")
    assert all(check[key] <= 1e-4 for key in CONSTRAINT_KEYS), check
    assert check["target_center"] <= sc.require_target().tolerance_center


# --------------------------------------------------------------------------- the unconstrained special case


@pytest.mark.parametrize("far_obstacle", [False, True])
def test_without_active_constraints_it_is_the_paper_method(
    paper_scenario: Scenario, far_obstacle: bool
) -> None:
    obstacles = ()
    if far_obstacle:  # present but never active: the same optimum
        far = dataclasses.replace(paper_scenario.obstacles[0], center=np.array([-5.0, 8.0]), gamma=0.0)
        obstacles = (far,)
    sc = without_obstacle_weights(paper_scenario).replace(obstacles=obstacles, integrator="zoh")
    ours = solve_constrained(sc)
    paper = solve_paper(sc)
    a, b = ours.trajectory, paper.trajectory
    for field in ("q", "X", "u", "U"):
        assert np.max(np.abs(getattr(a, field) - getattr(b, field))) < 1e-9, field
    assert abs(ours.details["objective"] - paper.cost) < 1e-9 * paper.cost
    assert abs(ours.cost - paper.cost) < 1e-9 * paper.cost
    assert paper.value_at_t0 is not None and abs(ours.cost - paper.value_at_t0) < 1e-8 * paper.cost
    # The same feedback law away from the nominal (the gains are the discrete Riccati gains).
    rng = np.random.default_rng(4)
    for k in (0, 37, 99):
        t = float(a.t[k])
        q = a.q[k] + 0.01 * rng.normal(size=2)
        X = a.X[k] + 0.01 * rng.normal(size=(2, 2))
        u1, U1 = ours.policy.control(t, q, X)
        u2, U2 = paper.policy.control(t, q, X)
        assert np.allclose(u1, u2, atol=1e-8) and np.allclose(U1, U2, atol=1e-8)
    assert ours.certificate.certified and ours.iterations <= 3


# --------------------------------------------------------------------------- warm start


def replan_later(scenario: Scenario, result: SolveResult, k: int) -> Scenario:
    """The same problem from ``result``'s state at step ``k`` on (same final time): a planner's replan."""
    tr = result.trajectory
    return scenario.replace(t0=float(tr.t[k]), steps=scenario.steps - k, q0=tr.q[k], X0=tr.X[k])


def new_obstacle() -> Obstacle:
    """A small ball near the paper path that the paper scenario does not have."""
    return Obstacle(
        center=np.array([3.0, 3.3]),
        configuration=0.04 * np.eye(2),
        velocity=np.zeros(2),
        gamma=0.0,
        name="new",
    )


def test_warm_start_from_a_shifted_earlier_solution(
    paper_scenario: Scenario, paper_result: SolveResult
) -> None:
    shifted = replan_later(paper_scenario, paper_result, 20)
    warm = solve_constrained(shifted, warm_start=paper_result)
    cold = solve_constrained(shifted)
    assert_safe(shifted, warm)
    assert warm.details["warm_started"] and not cold.details["warm_started"]
    assert warm.details["warm_multipliers"] == "kept" and cold.details["warm_multipliers"] == "not used"
    # Bellman: the tail of the optimum is optimal for the tail problem, with the same multipliers.
    assert warm.iterations < cold.iterations
    assert warm.iterations <= 2
    assert "warm_start_abandoned_after" not in warm.details
    # Both are local solutions of the same problem to the solver's tolerances.
    assert abs(warm.details["objective"] - cold.details["objective"]) < 1e-3 * cold.details["objective"]


def test_warm_start_on_another_grid_with_a_moved_and_an_added_obstacle(
    paper_scenario: Scenario, paper_result: SolveResult
) -> None:
    k = 30
    tr = paper_result.trajectory
    moved = dataclasses.replace(paper_scenario.obstacles[0], center=paper_scenario.obstacles[0].center + 0.05)
    added = new_obstacle()
    sc = paper_scenario.replace(
        t0=float(tr.t[k]), steps=50, q0=tr.q[k] + 0.01, X0=tr.X[k], obstacles=(moved, added)
    )  # 50 steps over the remaining 0.7: another step length
    warm = solve_constrained(sc, warm_start=paper_result)
    assert_safe(sc, warm)
    assert warm.trajectory.steps == 50 and abs(warm.trajectory.t[0] - tr.t[k]) < 1e-12


def test_warm_start_of_a_moving_obstacle_scenario_shifted_in_time() -> None:
    sc = scenario("moving_obstacle")
    first = solve_constrained(sc)
    k = 25
    t_k = float(sc.times[k])
    # The obstacles of the later problem: where they are at t_k, moving on at the same velocity.
    obstacles = tuple(dataclasses.replace(ob, center=ob.center_at(t_k, sc.t0)) for ob in sc.obstacles)
    tr = first.trajectory
    later = sc.replace(t0=t_k, steps=sc.steps - k, q0=tr.q[k], X0=tr.X[k], obstacles=obstacles)
    warm = solve_constrained(later, warm_start=first)
    assert_safe(later, warm)
    assert warm.iterations <= 2
    assert np.allclose(warm.trajectory.q, tr.q[k:], atol=1e-5)


def test_warm_start_drops_the_multipliers_of_a_changed_active_set(
    paper_scenario: Scenario, paper_result: SolveResult
) -> None:
    tr = paper_result.trajectory
    # An obstacle across the previous path: its multipliers belong to another active set.
    rock = paper_scenario.obstacles[0]
    crossing = Obstacle(
        center=tr.q[60].copy(), configuration=0.02 * np.eye(2), velocity=np.zeros(2), gamma=0.0, name="new"
    )
    changed = paper_scenario.replace(obstacles=(rock, crossing))
    warm = solve_constrained(changed, warm_start=paper_result)
    assert warm.details["warm_multipliers"] == "dropped"
    assert "warm_start_abandoned_after" not in warm.details
    assert_safe(changed, warm)
    # (A cold solve of this problem does not certify: from the straight path the container gets
    # wedged between the two obstacles; the warm start keeps the previous way round.)


def test_warm_start_after_the_obstacle_moved_off_the_path_starts_with_newton_steps(
    paper_scenario: Scenario, paper_result: SolveResult
) -> None:
    """The rock moved 0.15 away across the path: its multipliers sit on constraints gone inactive.

    The previous point is then a KKT point of a nearby problem, and the solve starts with the Newton
    steps, from the previous multipliers; it must reach the cold solve's optimum, in fewer iterations.
    """
    rock = paper_scenario.obstacles[0]
    across = np.array([-1.0, 1.0]) / math.sqrt(2.0)  # normal to the straight path from q0 to q_T
    moved = paper_scenario.replace(obstacles=(dataclasses.replace(rock, center=rock.center + 0.15 * across),))
    warm = solve_constrained(moved, warm_start=paper_result)
    cold = solve_constrained(moved)
    assert_safe(moved, warm)
    assert warm.details["warm_multipliers"] == "kept, Newton first"
    assert warm.converged and "warm_multipliers_abandoned_after" not in warm.details
    assert "newton_passes" in warm.details["history"][0] and warm.details["history"][0]["iterations"] == 0
    assert warm.iterations < cold.iterations
    assert abs(warm.details["objective"] - cold.details["objective"]) <= 1e-6 * cold.details["objective"]
    # Without Newton steps there is nothing to start with: the multipliers are dropped as before.
    plain = solve_constrained(moved, warm_start=paper_result, newton_steps=0, certify_result=False)
    assert plain.details["warm_multipliers"] == "dropped"


def test_warm_start_after_the_obstacle_moved_a_little_into_the_path_keeps_the_multipliers(
    paper_scenario: Scenario, paper_result: SolveResult
) -> None:
    """The rock moved 0.02 towards the path, as between two replans of a moving obstacle.

    The new violation is shallow (a small fraction of the container's width): the old contact
    still holds, so the multipliers are kept. An obstacle dropped onto the path is deep and
    starts from the controls alone (the test of the crossing obstacle above).
    """
    rock = paper_scenario.obstacles[0]
    across = np.array([-1.0, 1.0]) / math.sqrt(2.0)
    into = paper_scenario.replace(obstacles=(dataclasses.replace(rock, center=rock.center - 0.02 * across),))
    warm = solve_constrained(into, warm_start=paper_result)
    cold = solve_constrained(into)
    assert_safe(into, warm)
    assert warm.details["warm_multipliers"] == "kept, shallow contact"
    assert warm.converged and "warm_multipliers_abandoned_after" not in warm.details
    assert warm.iterations < cold.iterations
    assert abs(warm.details["objective"] - cold.details["objective"]) <= 1e-6 * cold.details["objective"]


def test_a_warm_start_starts_its_clearances_from_the_previous_directions(
    paper_scenario: Scenario, paper_result: SolveResult, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The first evaluation of a warm start begins the exact ``sd`` at the previous solve's directions
    (mapped by time and name; none for a new obstacle). Only the start of the ascent changes."""
    rock = paper_scenario.obstacles[0]
    across = np.array([-1.0, 1.0]) / math.sqrt(2.0)
    into = paper_scenario.replace(obstacles=(dataclasses.replace(rock, center=rock.center - 0.02 * across),))
    previous = paper_result.details["multipliers"]["obstacle_directions"]
    assert previous.shape == (paper_result.details["multipliers"]["check_times"].size, 1, 2)
    assert np.allclose(np.linalg.norm(previous, axis=2), 1.0)
    starts: list[Any] = []
    original = ilqr._values

    def spy(P: Any, z: Any, w: Any, l0: Any, exact: Any = None) -> Any:
        starts.append(l0)
        return original(P, z, w, l0, exact)

    monkeypatch.setattr(ilqr, "_values", spy)
    warm = solve_constrained(into, warm_start=paper_result)
    assert np.array_equal(starts[0], previous)  # same grid, same obstacle
    # Without the directions the first evaluation searches from scratch, to the same solution.
    bare = dataclasses.replace(paper_result, details=dict(paper_result.details))
    bare.details["multipliers"] = {
        k: v for k, v in paper_result.details["multipliers"].items() if k != "obstacle_directions"
    }
    starts.clear()
    without = solve_constrained(into, warm_start=bare)
    assert starts[0] is None
    assert without.iterations == warm.iterations and warm.certificate.certified
    objective = without.details["objective"]
    assert abs(warm.details["objective"] - objective) <= 1e-9 * objective
    # Another grid, and an obstacle the previous solve did not have: it gets no start.
    k = 30
    added = new_obstacle()
    tr = paper_result.trajectory
    later = paper_scenario.replace(
        t0=float(tr.t[k]), steps=50, q0=tr.q[k], X0=tr.X[k], obstacles=(added, rock)
    )
    P = ilqr._problem(later, ilqr.ConstrainedOptions())
    l0 = ilqr._warm_directions(P, paper_result)
    assert l0 is not None and l0.shape == (P.points, 2, 2)
    assert not np.any(l0[:, 0])
    old_t = paper_result.details["multipliers"]["check_times"]
    nearest = np.abs(old_t[None, :] - P.check_t[:, None]).argmin(axis=1)
    assert np.array_equal(l0[:, 1], previous[nearest, 0])


def test_warm_controls_of_a_shifted_replan_are_the_policy_stepped(
    paper_scenario: Scenario, paper_result: SolveResult
) -> None:
    """The warm start's closed loop on a grid shifted by whole steps, as one affine recursion, is the
    previous policy stepped in the new problem; off the grid or saturated it is not affine (``None``)."""
    from ellipsoid_ros.core import ilqr

    policy = paper_result.policy
    assert isinstance(policy, FeedbackPolicy)
    shifted = replan_later(paper_scenario, paper_result, 20)
    shifted = shifted.replace(q0=shifted.q0 + np.array([0.02, -0.01]))  # off the nominal: feedback acts
    P = ilqr._problem(shifted, ilqr.ConstrainedOptions())
    fast = ilqr._warm_controls_affine(P, policy)
    assert fast is not None
    z = P.z0.copy()
    for k in range(P.N):
        w_k = policy.control_vector(float(P.t[k]), z)
        assert np.allclose(fast[k], w_k, rtol=0.0, atol=1e-10)
        z = P.Az @ z + P.Bz @ w_k
    off_grid = shifted.replace(t0=shifted.t0 + 0.3 * paper_scenario.h, steps=shifted.steps - 1)
    assert ilqr._warm_controls_affine(ilqr._problem(off_grid, ilqr.ConstrainedOptions()), policy) is None
    largest = float(np.linalg.norm(fast[:, : P.m], axis=1).max())
    tight = dataclasses.replace(policy, mu=0.9 * largest)
    assert ilqr._warm_controls_affine(P, tight) is None


def test_converged_solution_leaves_no_multiplier_on_an_inactive_constraint(
    paper_scenario: Scenario, paper_result: SolveResult
) -> None:
    """Complementarity, recomputed outside the solver: the reported multipliers times the slack of
    their constraints (clearance by :func:`signed_distances`, at the exact intra-step states of the
    reported check times, and the controls) add up to no more than the tolerance."""
    sc, tr, details = paper_scenario, paper_result.trajectory, paper_result.details
    mult, margin = details["multipliers"], details["margin"]
    assert paper_result.converged
    check_t = np.asarray(mult["check_times"])
    k = np.minimum(((check_t - sc.t0) / sc.h + 1e-9).astype(int), sc.steps - 1)
    gap = 0.0
    for t, step, lam in zip(check_t, k, mult["obstacle"][:, 0], strict=True):
        if lam <= 0.0 or t <= sc.t0:
            continue
        A_s, B_s = discretize(sc.A, sc.B, float(t - tr.t[step]))
        q = A_s @ tr.q[step] + B_s @ tr.u[step]
        X = A_s @ tr.X[step] + B_s @ tr.U[step]
        rock = sc.obstacles[0]
        centre = rock.center_at(float(t), sc.t0)
        sd = float(
            signed_distances(q[None], (X @ X.T)[None], centre[None], rock.configuration[None]).values[0]
        )
        gap += lam * max(sd - (sc.constraints.delta + margin), 0.0)
    c_u = (np.sum(tr.u**2, axis=1) - sc.constraints.mu**2) / (2 * sc.constraints.mu) + margin
    gap += float(np.sum(np.asarray(mult["control_u"]) * np.maximum(-c_u, 0.0)))
    assert np.count_nonzero(mult["obstacle"]) > 0  # the clearance is active somewhere
    assert gap <= 1e-7 * (1.0 + abs(details["objective"])) + 1e-9


def test_exact_obstacle_hessian_option_also_certifies(paper_scenario: Scenario) -> None:
    result = solve_constrained(paper_scenario, obstacle_hessian="exact")
    assert_safe(paper_scenario, result)
    with pytest.raises(ScenarioError, match="obstacle_hessian"):
        solve_constrained(paper_scenario, obstacle_hessian="newton")


def test_warm_start_from_a_paper_result(paper_scenario: Scenario) -> None:
    paper = solve_paper(paper_scenario)
    result = solve_constrained(paper_scenario, warm_start=paper)
    assert_safe(paper_scenario, result)


# --------------------------------------------------------------------------- infeasible problems


def test_target_inside_an_obstacle_is_reported_not_certified(paper_scenario: Scenario) -> None:
    rock = paper_scenario.obstacles[0]
    target = dataclasses.replace(paper_scenario.require_target(), center=rock.center.copy())
    sc = paper_scenario.replace(target=target)
    result = solve_constrained(sc, max_iterations=60)
    assert not result.certificate.certified
    assert not result.converged
    assert result.message.startswith("not certified") or "not reachable" in result.message
    assert result.certificate.failures
    check = independent_violations(sc, result, fine=8)
    # The plan cannot both reach the target and clear the obstacle: one of them is really violated.
    assert check["obstacle"] > TOL or check["target_center"] > target.tolerance_center


def test_bounds_too_tight_to_arrive_in_time_are_reported(paper_scenario: Scenario) -> None:
    sc = paper_scenario.replace(constraints=dataclasses.replace(paper_scenario.constraints, mu=2.0))
    result = solve_constrained(sc, max_iterations=15)
    assert not result.certificate.certified
    failures = " ".join(result.certificate.failures)
    assert "target" in failures or "control_u" in failures
    # Distance / time exceeds mu: a plan that stays within mu cannot arrive, so something is violated.
    check = independent_violations(sc, result, fine=8)
    assert check["control_u"] > TOL or check["target_center"] > sc.require_target().tolerance_center


# --------------------------------------------------------------------------- policy and result


def test_policy_is_the_nominal_on_the_nominal_and_feedback_off_it(
    paper_scenario: Scenario, paper_result: SolveResult
) -> None:
    policy = paper_result.policy
    assert isinstance(policy, FeedbackPolicy)
    tr = paper_result.trajectory
    h = paper_scenario.h
    for k in (0, 10, 55, 99):
        u, U = policy.control(float(tr.t[k]), tr.q[k], tr.X[k])
        assert np.allclose(u, tr.u[k], atol=1e-12) and np.allclose(U, tr.U[k], atol=1e-12)
        # Between samples, on the exact nominal path, the held control.
        q_mid = tr.q[k] + 0.4 * h * tr.u[k]
        X_mid = tr.X[k] + 0.4 * h * tr.U[k]
        u, U = policy.control(float(tr.t[k]) + 0.4 * h, q_mid, X_mid)
        assert np.allclose(u, tr.u[k], atol=1e-9) and np.allclose(U, tr.U[k], atol=1e-9)
    # Off the nominal the gains act: u = u_k + K_k (z − z_k).
    dq = np.array([0.02, -0.01])
    u, _ = policy.control(float(tr.t[50]), tr.q[50] + dq, tr.X[50])
    K = paper_result.details["gains"][50]
    expected = tr.u[50] + K[:2, :2] @ dq
    assert np.allclose(u, expected, atol=1e-10)
    # After t1 it regulates to the terminal state (A = 0: no feedforward), and saturates at mu.
    u, U = policy.control(paper_scenario.t1 + 1.0, tr.q[-1], tr.X[-1])
    assert np.allclose(u, 0.0) and np.allclose(U, 0.0)
    u, _ = policy.control(float(tr.t[50]), tr.q[50] + 100.0, tr.X[50])
    assert np.linalg.norm(u) <= paper_scenario.constraints.mu * (1 + 1e-12)


def test_result_reports_multipliers_gains_and_value_function(
    paper_scenario: Scenario, paper_result: SolveResult
) -> None:
    r = paper_result
    N, n, m = paper_scenario.steps, paper_scenario.n, paper_scenario.m
    nz, nw = n + n * n, m + m * n
    d = r.details
    assert d["gains"].shape == (N, nw, nz)
    assert d["value_gradient"].shape == (N + 1, nz) and d["value_hessian"].shape == (N + 1, nz, nz)
    assert np.allclose(d["value_hessian"], np.swapaxes(d["value_hessian"], 1, 2))
    assert np.all(np.linalg.eigvalsh(d["value_hessian"]) > -1e-9)
    mult = d["multipliers"]
    lam = mult["obstacle"]
    assert lam.shape == (mult["check_times"].size, 1) and np.all(lam >= 0)
    assert lam.max() > 0  # the clearance constraint is active
    # Complementary slackness: no force where the clearance is well above δ.
    times = mult["check_times"]
    k = np.minimum((times - paper_scenario.t0) // paper_scenario.h, N - 1).astype(int)
    s = times - r.trajectory.t[k]
    q = r.trajectory.q[k] + s[:, None] * r.trajectory.u[k]
    X = r.trajectory.X[k] + s[:, None, None] * r.trajectory.U[k]
    rock = paper_scenario.obstacles[0]
    sd = signed_distances(q, np.einsum("kij,klj->kil", X, X), rock.center, rock.configuration).values
    assert np.all(lam[sd > paper_scenario.constraints.delta + 0.01, 0] == 0.0)
    assert set(d["max_violation_solver"]) >= {"obstacle", "control_u", "size_min"}
    assert r.method == "constrained" and r.integrator == "zoh" and r.value_at_t0 is None
    assert r.iterations >= 1 and r.solve_time_s > 0
    summary = r.summary()
    assert summary["certified"] is True and summary["steps"] == N


def test_dispatch_through_solve_and_option_errors(paper_scenario: Scenario) -> None:
    sc = without_obstacle_weights(paper_scenario).replace(obstacles=())
    result = solve(sc, method="constrained")
    assert result.method == "constrained" and result.certificate.certified
    with pytest.raises(ScenarioError, match="unknown option"):
        solve_constrained(sc, no_such_option=1)
    with pytest.raises(ScenarioError, match="target"):
        solve_constrained(sc.replace(target=None))
    # Vector form helpers agree with the trajectory tables.
    z0 = to_vector(result.trajectory.q[0], result.trajectory.X[0])
    assert np.allclose(z0[:2], sc.q0) and np.allclose(z0[2:], sc.X0.T.ravel())


def test_sigma_min_curvature_is_the_convex_part_of_the_size_bound_hessian() -> None:
    """``−∇²σmin(X)`` (central differences) minus the kept part is NSD; the kept part is PSD."""
    from ellipsoid_ros.core.ilqr import _sigma_min_curvature

    rng = np.random.default_rng(11)
    for n in (2, 3):
        X = rng.normal(size=(n, n))
        z0, eps = X.T.ravel(), 1e-4  # vec X, columns stacked

        def smin(z: np.ndarray, n: int = n) -> float:
            return float(np.linalg.svd(z.reshape(n, n).T, compute_uv=False)[-1])

        E = np.eye(n * n) * eps
        fd = np.array(
            [
                [
                    (smin(z0 + a + b) - smin(z0 + a - b) - smin(z0 - a + b) + smin(z0 - a - b))
                    / (4 * eps * eps)
                    for b in E
                ]
                for a in E
            ]
        )
        kept = _sigma_min_curvature(X[None])[0]
        assert np.linalg.eigvalsh(kept).min() >= -1e-12
        rest = -fd - kept
        assert np.linalg.eigvalsh(rest).max() <= 1e-5 * (1.0 + np.abs(fd).max())
        assert np.linalg.matrix_rank(kept, tol=1e-9) == n - 1  # one stretching direction per other axis
        # Exactly the convex part: on the stretching directions nothing of the Hessian is left over.
        e, V = np.linalg.eigh(kept)
        stretch = V[:, e > 1e-9]
        assert np.abs(stretch.T @ rest @ stretch).max() <= 1e-6 * (1.0 + np.abs(fd).max())


def test_a_failing_warm_start_falls_back_to_the_controls_alone_and_then_cold(
    paper_scenario: Scenario, paper_result: SolveResult
) -> None:
    """Budgets too small to converge: kept multipliers (1 iteration), controls alone (2), cold (2).

    The rock moved by 5e-4 across the path: the old multipliers still fit (they are kept), and
    the warm start needs a few iterations (a time shift alone converges in one).
    """
    rock = paper_scenario.obstacles[0]
    across = np.array([-1.0, 1.0]) / math.sqrt(2.0)
    nudged = paper_scenario.replace(
        obstacles=(dataclasses.replace(rock, center=rock.center + 5e-4 * across),)
    )
    full = solve_constrained(nudged, warm_start=paper_result, certify_result=False)
    assert full.details["warm_multipliers"] == "kept" and full.converged and full.iterations > 1
    result = solve_constrained(
        nudged,
        warm_start=paper_result,
        warm_iterations=1,
        max_iterations=2,
        certify_result=False,
        enforce_target=False,
    )
    assert not result.converged
    assert result.details["warm_multipliers_abandoned_after"] == 1
    assert result.details["warm_start_abandoned_after"] == 1 + 2  # both warm attempts
    assert result.details["warm_multipliers"] == "not used"  # the cold solve's result is returned
    assert result.iterations == 1 + 2 + 2


def test_warm_start_options_are_validated(paper_scenario: Scenario) -> None:
    for name in ("complementarity_tolerance", "warm_multiplier_violation"):
        with pytest.raises(ScenarioError, match=name):
            solve_constrained(paper_scenario, **{name: -1.0})


def test_3d_eigenvalues_are_lapacks_where_a_size_bound_is_near() -> None:
    """The closed form screens; where a size bound is within the screen, LAPACK's to the bit."""
    sc = scenario("constrained_3d")
    P = ilqr._problem(sc, ilqr.ConstrainedOptions())
    assert {"size_max", "size_min"} <= set(P.kinds)
    rng = np.random.default_rng(5)
    X = rng.normal(size=(400, 3, 3)) * 0.25
    Q = X @ np.swapaxes(X, 1, 2)
    lam = ilqr._eigenvalues(P, Q)
    ref = np.linalg.eigvalsh(Q)
    c_max = (ref[:, -1] - P.r_max**2) / (2 * P.r_max) + P.margin
    c_min = P.r_min - np.sqrt(np.maximum(ref[:, 0], 0.0)) + P.margin
    near = np.maximum(c_max, c_min) > -0.9 * ilqr._SIZE_SCREEN
    assert near.any() and (~near).any()
    assert np.array_equal(lam[near], ref[near])
    np.testing.assert_allclose(lam, ref, rtol=0, atol=3e-8 * np.abs(Q).max())
