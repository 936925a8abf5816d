"""The sampled cost ``J_h`` of MATH §5b against a literal loop, and its invariances."""

from __future__ import annotations

import numpy as np
import pytest

from ellipsoid_ros.core.cost import sampled_cost, sampled_cost_terms
from ellipsoid_ros.core.ellipsoid import spd_sqrt
from ellipsoid_ros.core.errors import ScenarioError
from ellipsoid_ros.core.results import Trajectory
from ellipsoid_ros.core.scenario import Obstacle, Scenario, Target, Weights

WEIGHTS = Weights(
    alpha=0.7, beta=1.3, gamma_obstacle=0.0, gamma_shape=0.45, lambda_center=20.0, lambda_shape=9.0
)


def make(n: int = 2, m: int = 2, steps: int = 7, seed: int = 0) -> tuple[Scenario, Trajectory]:
    """A scenario with two obstacles (own weights, one moving) and a random trajectory on its grid."""
    rng = np.random.default_rng(seed)
    QT = np.diag(rng.uniform(0.1, 0.4, n))
    target = Target(center=rng.normal(size=n), configuration=QT, shape=spd_sqrt(QT))
    obstacles = (
        Obstacle(rng.normal(size=n), 0.1 * np.eye(n), rng.normal(size=n), 1.7, "mover"),
        Obstacle(rng.normal(size=n), 0.2 * np.eye(n), np.zeros(n), 0.6, "rock"),
    )
    s = Scenario(
        dimension=n,
        t0=0.5,
        t1=2.0,
        steps=steps,
        A=np.zeros((n, n)),
        B=np.eye(n, m),
        q0=np.zeros(n),
        X0=np.eye(n),
        target=target,
        obstacles=obstacles,
        weights=WEIGHTS,
        name="cost",
    )
    tr = Trajectory(
        t=s.times,
        q=rng.normal(size=(steps + 1, n)),
        X=rng.normal(size=(steps + 1, n, n)),
        u=rng.normal(size=(steps, m)),
        U=rng.normal(size=(steps, m, n)),
    )
    return s, tr


def literal_cost(s: Scenario, tr: Trajectory) -> float:
    """MATH §5b written out term by term with Python loops."""
    w, total = s.weights, 0.0
    for k in range(tr.steps):
        h = tr.t[k + 1] - tr.t[k]
        stage = w.alpha * sum(x * x for x in tr.u[k]) + w.beta * sum(x * x for x in tr.U[k].ravel())
        for ob in s.obstacles:
            qb = ob.center + (tr.t[k] - s.t0) * ob.velocity
            stage -= ob.gamma * sum((a - b) ** 2 for a, b in zip(tr.q[k], qb, strict=True))
        stage += w.gamma_shape * sum(x * x for x in (tr.X[k] - s.X_ref).ravel())
        total += h * stage
    total += w.lambda_center * sum(x * x for x in tr.q[-1] - s.target.center)
    total += w.lambda_shape * sum(x * x for x in (tr.X[-1] - s.target.shape).ravel())
    return float(total)


@pytest.mark.parametrize(("n", "m", "seed"), [(2, 2, 0), (3, 1, 1), (3, 2, 2)])
def test_sampled_cost_matches_the_formula_written_out(n: int, m: int, seed: int) -> None:
    s, tr = make(n, m, steps=9, seed=seed)
    assert sampled_cost(s, tr) == pytest.approx(literal_cost(s, tr), rel=1e-13)
    terms = sampled_cost_terms(s, tr)
    assert terms.obstacle < 0 and terms.control_center > 0 and terms.shape > 0
    assert terms.total == sampled_cost(s, tr)


def test_cost_is_linear_in_each_obstacle_weight() -> None:
    s, tr = make(steps=6, seed=3)
    a, b = s.obstacles
    none = sampled_cost(s.replace(obstacles=()), tr)
    only_a = sampled_cost(s.replace(obstacles=(a,)), tr)
    only_b = sampled_cost(s.replace(obstacles=(b,)), tr)
    assert sampled_cost(s, tr) == pytest.approx(only_a + only_b - none, rel=1e-13)
    doubled = Obstacle(a.center, a.configuration, a.velocity, 2 * a.gamma, a.name)
    assert sampled_cost(s.replace(obstacles=(doubled,)), tr) - none == pytest.approx(
        2 * (only_a - none), rel=1e-13
    )


def test_cost_is_invariant_under_a_common_translation() -> None:
    # ‖q − q_b‖, ‖q_N − q_T‖ and the shape terms do not change when everything moves by d.
    s, tr = make(n=3, m=2, steps=5, seed=4)
    d = np.array([3.0, -1.0, 0.5])
    moved = s.replace(
        target=Target(s.target.center + d, s.target.configuration, s.target.shape),
        obstacles=tuple(
            Obstacle(o.center + d, o.configuration, o.velocity, o.gamma, o.name) for o in s.obstacles
        ),
    )
    tr_moved = Trajectory(t=tr.t, q=tr.q + d, X=tr.X, u=tr.u, U=tr.U)
    assert sampled_cost(moved, tr_moved) == pytest.approx(sampled_cost(s, tr), rel=1e-12)


def test_a_moving_obstacle_is_a_static_one_in_its_own_frame() -> None:
    # With q_b(t) = c + (t − t0) v, the obstacle term of q_k equals that of a static obstacle at c
    # for the trajectory q_k − (t_k − t0) v: the cost samples the obstacle at t_k.
    s, tr = make(steps=8, seed=5)
    mover = s.obstacles[0]
    static = Obstacle(mover.center, mover.configuration, np.zeros(2), mover.gamma, "static")
    shifted = Trajectory(t=tr.t, q=tr.q - (tr.t - s.t0)[:, None] * mover.velocity, X=tr.X, u=tr.u, U=tr.U)
    a = sampled_cost_terms(s.replace(obstacles=(mover,)), tr).obstacle
    b = sampled_cost_terms(s.replace(obstacles=(static,)), shifted).obstacle
    assert a == pytest.approx(b, rel=1e-13)


def test_steps_are_read_from_the_trajectory_grid() -> None:
    # A non-uniform grid: each stage is weighted by its own step t_{k+1} − t_k.
    s, tr = make(steps=4, seed=6)
    t = np.array([0.5, 0.6, 1.0, 1.1, 2.0])
    uneven = Trajectory(t=t, q=tr.q, X=tr.X, u=tr.u, U=tr.U)
    assert sampled_cost(s, uneven) == pytest.approx(literal_cost(s, uneven), rel=1e-13)


def test_refuses_a_trajectory_of_the_wrong_size_and_a_scenario_without_target() -> None:
    s, tr = make(steps=4)
    bad = Trajectory(t=tr.t, q=tr.q[:, :1], X=tr.X, u=tr.u, U=tr.U)
    with pytest.raises(ScenarioError, match="trajectory"):
        sampled_cost(s, bad)
    with pytest.raises(ScenarioError, match="target"):
        sampled_cost(s.replace(target=None), tr)
