"""Correctness of the benchmark's baselines themselves (``bench/``), not of the project's solvers.

* the numba Riccati sweep minimises ``J_h`` of MATH §5b: it agrees with a direct
  numpy solution of the same problem as one quadratic programme in the controls
  (the states eliminated, the normal equations solved), and ``J_h = V(t0)``;
* the IPOPT paper QP reproduces that optimum;
* the IPOPT exact-clearance NLP reproduces known constrained optima (a control
  bound, the size bounds in 2-D and 3-D, a clearance constraint against an
  independent brute-force reference);
* its clearance formulation with the auxiliary vector, maximised over the unit
  sphere, equals ``sd`` on random pairs (over the ball, ``max(sd, 0)``), so it
  holds with ``≥ δ`` exactly when ``sd ≥ δ``.

These need the bench extras (casadi, numba: ``bash scripts/setup.sh --bench``).
Without them they fail and say so; they never skip.
"""

from __future__ import annotations

import importlib
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ellipsoid_ros.core.scenario import Scenario, scenario_from_dict

BENCH = Path(__file__).resolve().parents[2] / "bench"


def _require(module: str) -> Any:
    """Import a bench dependency or fail (not skip) with the command that installs it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        pytest.fail(
            f"{module} is not installed: the benchmark baselines need the bench extras "
            "(run `bash scripts/setup.sh --bench`, as `make bench` does)",
            pytrace=False,
        )


def _bench_module(name: str) -> Any:
    if str(BENCH) not in sys.path:
        sys.path.insert(0, str(BENCH))
    return importlib.import_module(name)


@pytest.fixture(scope="module")
def nbr() -> Any:
    _require("numba")
    module = _bench_module("numba_riccati")
    assert module.NUMBA_AVAILABLE
    return module


@pytest.fixture(scope="module")
def ipb() -> Any:
    _require("casadi")
    return _bench_module("ipopt_baseline")


def _small(**overrides: Any) -> Scenario:
    """A small 2-D problem with a non-trivial plant, ``B`` of rank 1, a moving obstacle and ``γ_X > 0``."""
    data: dict[str, Any] = {
        "dimension": 2,
        "time": {"t0": 0.0, "t1": 1.2, "steps": 7},
        "dynamics": {"A": [[0.1, 0.4], [-0.3, -0.2]], "B": [[1.0], [0.5]]},
        "initial": {"center": [0.2, -0.1], "shape": [[0.5, 0.1], [-0.05, 0.4]]},
        "target": {"center": [1.5, 1.0], "configuration": [[0.3, 0.05], [0.05, 0.2]]},
        "obstacles": [
            {
                "center": [0.8, 0.4],
                "configuration": [[0.05, 0], [0, 0.04]],
                "velocity": [0.1, -0.2],
                "gamma": 0.7,
            }
        ],
        "weights": {
            "alpha": 0.8,
            "beta": 1.3,
            "gamma_shape": 0.4,
            "lambda_center": 50.0,
            "lambda_shape": 30.0,
        },
    }
    for key, value in overrides.items():
        data[key] = value
    return scenario_from_dict(data, "small")


def _batch_qp(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, float]:
    """``J_h`` minimised directly: states as affine maps of the stacked controls, normal equations.

    Returns the optimal ``u (N, m)``, ``U (N, m, n)`` and the minimum of ``J_h``.
    """
    from ellipsoid_ros.core.dynamics import discretize

    A, B = discretize(scenario.A, scenario.B, scenario.h)
    n, m, N, h = scenario.n, scenario.m, scenario.steps, scenario.h
    w = scenario.weights
    target = scenario.require_target()
    times = scenario.times

    def maps(x0: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """``x_k = M_k v + r_k`` with ``v`` the stacked ``N`` controls (each of size m)."""
        M = [np.zeros((n, N * m))]
        r = [x0.copy()]
        for k in range(N):
            Mk = A @ M[-1]
            Mk[:, k * m : (k + 1) * m] += B
            M.append(Mk)
            r.append(A @ r[-1])
        return M, r

    def minimise(terms: list[tuple[float, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, float]:
        """``min_v Σ w_i ‖M_i v + r_i‖²`` (weights may be negative; the sum must be convex)."""
        H = sum(wt * Mi.T @ Mi for wt, Mi, _ in terms)
        g = sum(wt * Mi.T @ ri for wt, Mi, ri in terms)
        c = sum(wt * ri @ ri for wt, _, ri in terms)
        v = -np.linalg.solve(H, g)
        return v, float(v @ H @ v + 2 * g @ v + c)

    eye = np.eye(N * m)
    # centre
    M, r = maps(scenario.q0)
    terms = [(h * w.alpha, eye[k * m : (k + 1) * m], np.zeros(m)) for k in range(N)]
    for ob in scenario.obstacles:
        for k in range(N):
            terms.append((-h * ob.gamma, M[k], r[k] - ob.center_at(times[k], scenario.t0)))
    terms.append((w.lambda_center, M[N], r[N] - target.center))
    v, J = minimise(terms)
    u = v.reshape(N, m)
    # shape, one column of X at a time (MATH §4: the X part separates by columns)
    U = np.zeros((N, m, n))
    for c in range(n):
        M, r = maps(scenario.X0[:, c])
        terms = [(h * w.beta, eye[k * m : (k + 1) * m], np.zeros(m)) for k in range(N)]
        if w.gamma_shape:
            terms += [(h * w.gamma_shape, M[k], r[k] - scenario.X_ref[:, c]) for k in range(N)]
        terms.append((w.lambda_shape, M[N], r[N] - target.shape[:, c]))
        v, Jc = minimise(terms)
        U[:, :, c] = v.reshape(N, m)
        J += Jc
    return u, U, J


def test_numba_sweep_is_the_discrete_optimum(nbr: Any) -> None:
    scenario = _small()
    result = nbr.riccati_sweep(nbr.prepare_inputs(scenario))
    u, U, J = _batch_qp(scenario)
    assert result.failed_step == -1
    np.testing.assert_allclose(result.u, u, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(result.U, U, rtol=1e-9, atol=1e-10)
    assert result.cost == pytest.approx(J, rel=1e-10)
    assert result.value == pytest.approx(result.cost, rel=1e-10)  # J_h = V(t0) (MATH §5b)


def test_numba_sweep_reports_escape(nbr: Any) -> None:
    # A = 0, B = I, α = 1 on [0, 1]: the Riccati solution escapes for Γ ≥ π² (MATH §4).
    data = {
        "dimension": 2,
        "time": {"t0": 0.0, "t1": 1.0, "steps": 50},
        "initial": {"center": [0, 0], "shape": [[0.5, 0], [0, 0.5]]},
        "target": {"center": [1, 1], "configuration": [[0.2, 0], [0, 0.2]]},
        "obstacles": [{"center": [0.5, 0.6], "configuration": [[0.01, 0], [0, 0.01]], "gamma": 15.0}],
    }
    result = nbr.riccati_sweep(nbr.prepare_inputs(scenario_from_dict(data, "escape")))
    assert result.failed_step >= 0
    assert math.isnan(result.cost)


def test_ipopt_paper_qp_reproduces_the_optimum(ipb: Any) -> None:
    scenario = _small()
    u, U, J = _batch_qp(scenario)
    problem = ipb.build_paper(scenario)
    N, n, m = scenario.steps, scenario.n, scenario.m
    x0 = ipb.initial_guess_vector(
        problem,
        np.repeat(scenario.q0[None], N + 1, 0),
        np.repeat(scenario.X0[None], N + 1, 0),
        np.zeros((N, m)),
        np.zeros((N, m, n)),
    )
    result = ipb.solve(problem, x0)
    assert result.success, result.status
    np.testing.assert_allclose(result.u, u, atol=1e-7)
    np.testing.assert_allclose(result.U, U, atol=1e-7)
    assert result.objective == pytest.approx(J, rel=1e-9)


def _simple(dimension: int, **over: Any) -> Scenario:
    """``A = 0, B = I``, one step unless ``time`` is overridden; no obstacles unless given."""
    eye = np.eye(dimension).tolist()
    data: dict[str, Any] = {
        "dimension": dimension,
        "time": {"t0": 0.0, "t1": 1.0, "steps": 1},
        "initial": {"center": [0.0] * dimension, "shape": (0.5 * np.eye(dimension)).tolist()},
        "target": {"center": [2.0] + [1.0] * (dimension - 1), "configuration": eye},
        "weights": {"alpha": 1.0, "beta": 1.0, "lambda_center": 10.0, "lambda_shape": 10.0},
    }
    data.update(over)
    return scenario_from_dict(data, "simple")


def _solve_nlp(ipb: Any, scenario: Scenario, q: np.ndarray | None = None, unit: str = "sphere") -> Any:
    N, n, m = scenario.steps, scenario.n, scenario.m
    # The formulation itself: constraints at the samples only, untightened, no target set.
    problem = ipb.build_constrained(scenario, unit=unit, substeps=1, margin=0.0, enforce_target=False)
    qs = np.linspace(scenario.q0, scenario.require_target().center, N + 1) if q is None else q
    Xs = np.repeat(scenario.X0[None], N + 1, 0)
    x0 = ipb.initial_guess_vector(problem, qs, Xs, np.diff(qs, axis=0) / scenario.h, np.zeros((N, m, n)))
    result = ipb.solve(problem, x0)
    assert result.success, result.status
    return result


@pytest.mark.parametrize("dimension", [2, 3])
def test_ipopt_control_bound_known_optimum(ipb: Any, dimension: int) -> None:
    # One step, q1 = q0 + h u: the unconstrained optimum u = λ(q_T − q0)/(α + λh) has norm > μ,
    # and the bounded optimum of this isotropic problem is u along q_T − q0 with ‖u‖ = μ.
    mu = 1.0
    scenario = _simple(dimension, constraints={"mu": mu})
    result = _solve_nlp(ipb, scenario)
    direction = scenario.require_target().center / np.linalg.norm(scenario.require_target().center)
    np.testing.assert_allclose(result.u[0], mu * direction, atol=1e-6)


@pytest.mark.parametrize("dimension", [2, 3])
@pytest.mark.parametrize(
    ("target_radius", "bounds", "expected"), [(1.0, {"r_max": 0.7}, 0.7), (0.1, {"r_min": 0.3}, 0.3)]
)
def test_ipopt_size_bounds_known_optimum(
    ipb: Any, dimension: int, target_radius: float, bounds: dict[str, float], expected: float
) -> None:
    # One step, isotropic: the unconstrained X1 = s I lies beyond the bound; the constrained optimum is
    # the projection of s I onto {r_min ≤ σ(X) ≤ r_max}, i.e. the bound times I.
    scenario = _simple(
        dimension,
        target={
            "center": [1.0] * dimension,
            "configuration": (target_radius**2 * np.eye(dimension)).tolist(),
        },
        constraints=bounds,
    )
    result = _solve_nlp(ipb, scenario)
    np.testing.assert_allclose(result.X[1], expected * np.eye(dimension), atol=1e-6)


def _sd_dense_2d(d: np.ndarray, Q: np.ndarray, Qb: np.ndarray) -> float:
    """``sd`` by brute force over 200 000 directions (independent of every solver here)."""
    theta = np.linspace(0.0, 2 * math.pi, 200_000, endpoint=False)
    L = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    values = L @ d - np.sqrt(np.einsum("ki,ij,kj->k", L, Q, L)) - np.sqrt(np.einsum("ki,ij,kj->k", L, Qb, L))
    return float(values.max())


@pytest.mark.parametrize("unit", ["sphere", "ball"])
def test_ipopt_clearance_known_optimum(ipb: Any, unit: str) -> None:
    # One step (h = 1) towards a target behind a round obstacle. The shape is pinned at X0 = 0.5 I by a
    # huge shape-effort weight (shrinking it would gain clearance, at a cost of order 1e-7 here), so
    # the cost is (α/h + λ)‖q1 − z‖² + const with z = λ q_T / (α/h + λ), the constraint is
    # ‖q1 − c‖ ≥ 0.5 + 0.3 + δ (two balls), and the optimum is the projection of z out of that ball.
    c = np.array([1.7, 0.3])
    scenario = _simple(
        2,
        target={"center": [2.0, 0.5], "configuration": [[0.25, 0], [0, 0.25]]},
        obstacles=[{"center": c.tolist(), "configuration": [[0.09, 0], [0, 0.09]]}],
        constraints={"delta": 0.05},
        weights={"alpha": 1.0, "beta": 1e8, "lambda_center": 10.0, "lambda_shape": 1e-6},
    )
    z = 10.0 * np.array([2.0, 0.5]) / 11.0
    radius = 0.5 + 0.3 + 0.05
    assert np.linalg.norm(z - c) < radius  # the unconstrained optimum collides
    expected = c + radius * (z - c) / np.linalg.norm(z - c)
    # The ball version stalls at l = 0 from an overlapping start (see ipopt_baseline), so it starts clear.
    start = [2.0, -0.2] if unit == "sphere" else [2.2, -0.6]
    result = _solve_nlp(ipb, scenario, q=np.array([[0.0, 0.0], start]), unit=unit)
    np.testing.assert_allclose(result.q[1], expected, atol=1e-6)
    np.testing.assert_allclose(result.X[1], 0.5 * np.eye(2), atol=1e-6)
    sd = _sd_dense_2d(result.q[1] - c, result.X[1] @ result.X[1].T, np.diag([0.09, 0.09]))
    assert sd == pytest.approx(0.05, abs=1e-6)


def _random_spd(rng: np.random.Generator, n: int, low: float, high: float) -> np.ndarray:
    R, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return (R * rng.uniform(low, high, size=n) ** 2) @ R.T


@pytest.mark.parametrize("unit", ["sphere", "ball"])
@pytest.mark.parametrize("dimension", [2, 3])
def test_clearance_formulation_equals_signed_distance(ipb: Any, dimension: int, unit: str) -> None:
    # The NLP's clearance expression maximised over ‖l‖ = 1 is sd, over ‖l‖ ≤ 1 it is max(sd, 0);
    # so "≥ δ for some admissible l" ⇔ "sd ≥ δ" for δ > 0.
    from ellipsoid_ros.core.ellipsoid import signed_distance

    rng = np.random.default_rng(7 + dimension)
    seen_disjoint = seen_overlap = 0
    for _ in range(24):
        Q = _random_spd(rng, dimension, 0.2, 0.8)
        Qb = _random_spd(rng, dimension, 0.1, 0.6)
        direction = rng.standard_normal(dimension)
        d = rng.uniform(0.0, 2.2) * direction / np.linalg.norm(direction)
        sd = (
            _sd_dense_2d(d, Q, Qb) if dimension == 2 else signed_distance(d, Q, np.zeros(dimension), Qb).value
        )
        value = ipb.clearance_by_auxiliary_vector(d, Q, Qb, unit=unit)
        if unit == "sphere" or sd >= 0.0:
            assert value == pytest.approx(sd, abs=1e-5), (d, sd, value)
        else:  # overlap: the ball's supremum 0 sits at the singular point l = 0; IPOPT stops just below
            assert -0.05 < value <= 1e-5, (d, sd, value)
        for delta in (0.02, 0.1, 0.3):
            if abs(sd - delta) > 1e-4:
                assert (value >= delta) == (sd >= delta)
        seen_disjoint += sd > 0
        seen_overlap += sd < 0
    assert seen_disjoint >= 5 and seen_overlap >= 3  # both cases exercised


def test_sd_witness_matches_dense_reference(ipb: Any) -> None:
    rng = np.random.default_rng(3)
    d = rng.uniform(-1.5, 1.5, size=(20, 2))
    Q = np.stack([_random_spd(rng, 2, 0.2, 0.7) for _ in range(20)])
    Qb = np.stack([_random_spd(rng, 2, 0.1, 0.5) for _ in range(20)])
    sd, l = ipb.sd_witness(d, Q, Qb)
    for i in range(20):
        assert sd[i] == pytest.approx(_sd_dense_2d(d[i], Q[i], Qb[i]), abs=1e-8)
    np.testing.assert_allclose(np.linalg.norm(l, axis=1), 1.0)


def test_check_points_follow_the_held_control(ipb: Any) -> None:
    # The NLP's intra-step states are A_d(σ) q_k + B_d(σ) u_k; stepping σ = h/2 twice with the same
    # held control must land on the next sample (the ZOH semigroup), for a non-trivial plant.
    scenario = _small()
    times, maps = ipb.check_points(scenario, 2)
    N, h = scenario.steps, scenario.h
    np.testing.assert_allclose(times, np.concatenate([scenario.times[1:], scenario.times[:-1] + h / 2]))
    rng = np.random.default_rng(5)
    q = rng.standard_normal((N + 1, 2))
    X = rng.standard_normal((N + 1, 2, 2))
    u = rng.standard_normal((N, 1))
    U = rng.standard_normal((N, 1, 2))
    q_pts, X_pts = ipb._states_at_points(q, X, u, U, maps)
    A_half, B_half, _ = maps[0]
    q_mid, X_mid = q_pts[N:], X_pts[N:]
    from ellipsoid_ros.core.dynamics import discretize

    A_d, B_d = discretize(scenario.A, scenario.B, h)
    np.testing.assert_allclose(q_mid @ A_half.T + u @ B_half.T, q[:-1] @ A_d.T + u @ B_d.T, atol=1e-12)
    np.testing.assert_allclose(
        np.einsum("ij,kjl->kil", A_half, X_mid) + np.einsum("ij,kjl->kil", B_half, U),
        np.einsum("ij,kjl->kil", A_d, X[:-1]) + np.einsum("ij,kjl->kil", B_d, U),
        atol=1e-12,
    )
