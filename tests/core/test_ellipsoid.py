"""Ellipsoids (MATH §1, §3): conversions, containment, and the exact signed distance with its gradients.

The signed distance is checked against oracles that do not share its algorithm:
distances between densely sampled boundary points, the distance from ``d = c1 − c2``
to a dense sampling of the boundary of the Minkowski sum, an independent convex
solve (SLSQP) of ``min ‖x − y‖`` over the two sets, and an independent overlap test
(``K`` is the intersection of the outer ellipsoids ``E(0, Q1/t + Q2/(1 − t))``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.optimize import NonlinearConstraint, minimize, minimize_scalar
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation

from ellipsoid_ros.core.ellipsoid import (
    SD_GRADIENT_RTOL,
    Ellipsoid,
    ball_radii,
    configuration_from_axes,
    configuration_from_shape,
    containment_ratio,
    contains,
    contains_point,
    polar,
    semi_axes,
    shape_from_axes,
    shape_from_configuration,
    signed_distance,
    signed_distance_shape_gradient,
    signed_distances,
    spd_sqrt,
    support,
)
from ellipsoid_ros.core.errors import EllipsoidError

Array = NDArray[np.float64]
SETTINGS = settings(derandomize=True, max_examples=40, deadline=None)


# ----------------------------------------------------------------------------- helpers and oracles


def random_rotation(rng: np.random.Generator, n: int) -> Array:
    Qm, R = np.linalg.qr(rng.standard_normal((n, n)))
    Qm = Qm * np.sign(np.diag(R))
    if np.linalg.det(Qm) < 0:
        Qm[:, 0] = -Qm[:, 0]
    return Qm


def random_spd(rng: np.random.Generator, n: int, low: float = 0.05, high: float = 1.0) -> Array:
    V = random_rotation(rng, n)
    return configuration_from_axes(rng.uniform(math.sqrt(low), math.sqrt(high), n), V)


def unit_directions(n: int, count: int) -> Array:
    """Dense, deterministic unit directions (angles in 2-D, a Fibonacci sphere in 3-D, seeded in n-D)."""
    if n == 2:
        angles = np.linspace(0.0, 2.0 * np.pi, count, endpoint=False)
        return np.column_stack([np.cos(angles), np.sin(angles)])
    if n == 3:
        k = np.arange(count) + 0.5
        z = 1.0 - 2.0 * k / count
        phi = np.pi * (1.0 + math.sqrt(5.0)) * k
        rho = np.sqrt(1.0 - z * z)
        return np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])
    raw = np.random.default_rng(7).standard_normal((count, n))
    return raw / np.linalg.norm(raw, axis=1)[:, None]


def boundary_points(c: Array, Q: Array, count: int) -> Array:
    """Points ``c + Q^{1/2} u`` for dense unit ``u``: a sampling of the boundary of ``E(c, Q)``."""
    return c + unit_directions(c.shape[0], count) @ spd_sqrt(Q).T


def minkowski_boundary(Q1: Array, Q2: Array, count: int) -> Array:
    """Points of ``∂(E(0, Q1) ⊕ E(0, Q2))``: the sum of the two support points of each normal ``l``."""
    L = unit_directions(Q1.shape[0], count)
    x1 = (L @ Q1) / np.sqrt(np.einsum("ki,ij,kj->k", L, Q1, L))[:, None]
    x2 = (L @ Q2) / np.sqrt(np.einsum("ki,ij,kj->k", L, Q2, L))[:, None]
    return x1 + x2


def overlap_oracle(c1: Array, Q1: Array, c2: Array, Q2: Array) -> float:
    """``max over t ∈ (0, 1) of dᵀ (Q1/t + Q2/(1 − t))⁻¹ d``: ``≤ 1`` iff the ellipsoids intersect."""
    d = c1 - c2

    def negative(t: float) -> float:
        return -float(d @ np.linalg.solve(Q1 / t + Q2 / (1.0 - t), d))

    best = minimize_scalar(negative, bounds=(1e-9, 1.0 - 1e-9), method="bounded", options={"xatol": 1e-12})
    return -float(best.fun)


def convex_distance(c1: Array, Q1: Array, c2: Array, Q2: Array) -> float:
    """``min ‖x − y‖`` over ``x = c1 + L1 a``, ``y = c2 + L2 b``, ``‖a‖, ‖b‖ ≤ 1`` (scipy trust-constr).

    A convex quadratic program over two balls, independent of the support-function formula.
    """
    n = c1.shape[0]
    L1, L2 = np.linalg.cholesky(Q1), np.linalg.cholesky(Q2)
    M = np.hstack([L1, -L2])
    first = np.r_[np.ones(n), np.zeros(n)]

    def gap(z: Array) -> Array:
        return c1 - c2 + M @ z

    balls = NonlinearConstraint(
        lambda z: np.array([z[:n] @ z[:n], z[n:] @ z[n:]]),
        -np.inf,
        1.0,
        jac=lambda z: np.vstack([2.0 * z * first, 2.0 * z * (1.0 - first)]),
        hess=lambda z, v: np.diag(2.0 * (v[0] * first + v[1] * (1.0 - first))),
    )
    result = minimize(
        lambda z: float(gap(z) @ gap(z)),
        np.zeros(2 * n),
        jac=lambda z: 2.0 * M.T @ gap(z),
        hess=lambda z: 2.0 * M.T @ M,
        constraints=[balls],
        method="trust-constr",
        options={"gtol": 1e-13, "xtol": 1e-14, "maxiter": 5000},
    )
    assert result.success, result.message
    return math.sqrt(result.fun)


def random_pair(rng: np.random.Generator, n: int, spread: float) -> tuple[Array, Array, Array, Array]:
    return (
        rng.normal(0.0, spread, n),
        random_spd(rng, n),
        rng.normal(0.0, spread, n),
        random_spd(rng, n),
    )


# ----------------------------------------------------------------------------- hypothesis strategies


@st.composite
def ellipsoids(draw: st.DrawFn, n: int) -> tuple[Array, Array]:
    radii = np.array(draw(st.lists(st.floats(0.2, 1.5), min_size=n, max_size=n)))
    seed = draw(st.integers(0, 2**31 - 1))
    center = np.array(draw(st.lists(st.floats(-3.0, 3.0), min_size=n, max_size=n)))
    return center, configuration_from_axes(radii, random_rotation(np.random.default_rng(seed), n))


# ----------------------------------------------------------------------------- signed distance: value


def distance_to_minkowski_boundary(d: Array, Q1: Array, Q2: Array, count: int) -> tuple[float, float]:
    """``(sampled, refined)`` distance from ``d`` to ``∂K``: the nearest of ``count`` boundary samples,
    then a Nelder–Mead polish of ``‖d − b(v/‖v‖)‖`` from the five nearest (a different objective
    from the support-function maximisation under test)."""

    def boundary(v: Array) -> Array:
        l = v / np.linalg.norm(v)
        return Q1 @ l / math.sqrt(l @ Q1 @ l) + Q2 @ l / math.sqrt(l @ Q2 @ l)

    L = unit_directions(d.shape[0], count)
    distances = np.linalg.norm(minkowski_boundary(Q1, Q2, count) - d, axis=1)
    sampled = float(distances.min())
    refined = sampled
    for j in np.argsort(distances)[:5]:
        best = minimize(
            lambda v: float(np.linalg.norm(d - boundary(v))),
            L[j],
            method="Nelder-Mead",
            options={"xatol": 1e-12, "fatol": 1e-14, "maxiter": 20000},
        )
        refined = min(refined, float(best.fun))
    return sampled, refined


@pytest.mark.parametrize("n", [2, 3, 4])
def test_signed_distance_matches_the_distance_to_the_sampled_minkowski_boundary(n: int) -> None:
    # |sd| is the distance from d to ∂K, both outside (disjoint) and inside (overlap).
    rng = np.random.default_rng(100 + n)
    count = {2: 4000, 3: 20000, 4: 40000}[n]
    signs = set()
    for _ in range(10):
        c1, Q1, c2, Q2 = random_pair(rng, n, spread=0.9 / math.sqrt(n))
        result = signed_distance(c1, Q1, c2, Q2)
        sampled, refined = distance_to_minkowski_boundary(c1 - c2, Q1, Q2, count)
        # the samples are points of ∂K, so their distance can only be larger
        assert abs(result.value) <= sampled + 1e-12
        assert abs(result.value) == pytest.approx(refined, abs=1e-8)
        inside = overlap_oracle(c1, Q1, c2, Q2) <= 1.0
        assert (result.value <= 0.0) == inside
        signs.add(inside)
    assert signs == {True, False}, "the sample should cover both the disjoint and the overlapping case"


def test_signed_distance_2d_matches_pairwise_boundary_distances() -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        c1, Q1, c2, Q2 = random_pair(rng, 2, spread=1.5)
        result = signed_distance(c1, Q1, c2, Q2)
        if result.value <= 0.0:
            continue
        sampled = float(np.min(cdist(boundary_points(c1, Q1, 3000), boundary_points(c2, Q2, 3000))))
        assert result.value <= sampled + 1e-12
        assert sampled - result.value < 2e-5


@pytest.mark.parametrize("n", [2, 3, 4])
def test_signed_distance_agrees_with_an_independent_convex_solve_for_disjoint_pairs(n: int) -> None:
    rng = np.random.default_rng(200 + n)
    checked = 0
    while checked < 5:
        c1, Q1, c2, Q2 = random_pair(rng, n, spread=1.5)
        result = signed_distance(c1, Q1, c2, Q2)
        if result.value <= 0.05:
            continue
        # the interior-point oracle is accurate to ~1e-7; the witness gap below is the sharp check
        assert result.value == pytest.approx(convex_distance(c1, Q1, c2, Q2), abs=1e-6)
        # witnesses on both boundaries at exactly the reported distance certify optimality
        l = result.direction
        x1 = c1 - Q1 @ l / result.support
        x2 = c2 + Q2 @ l / result.other_support
        assert float(np.linalg.norm(x1 - x2)) - result.value <= 1e-9
        assert (x1 - c1) @ np.linalg.solve(Q1, x1 - c1) == pytest.approx(1.0, abs=1e-9)
        # the documented stopping test: the tangential gradient is below SD_GRADIENT_RTOL · scale
        gradient = c1 - c2 - Q1 @ l / result.support - Q2 @ l / result.other_support
        tangential = gradient - (l @ gradient) * l
        scale = np.linalg.norm(c1 - c2) + math.sqrt(np.trace(Q1)) + math.sqrt(np.trace(Q2))
        assert np.linalg.norm(tangential) <= SD_GRADIENT_RTOL * scale + 1e-15
        checked += 1


@pytest.mark.parametrize("n", [2, 3])
def test_deep_overlap_with_many_local_optima_is_found_exactly(n: int) -> None:
    # Two long thin crossed needles: f has several local maxima on the sphere; the
    # answer must be the global one, checked against the sampled ∂K.
    Q1 = np.diag([4.0] + [0.01] * (n - 1))
    Q2 = np.diag([0.01, 2.25] + [0.01] * (n - 2))
    for offset in ([0.3, -0.2, 0.05][:n], [0.0] * n, [-0.9, 0.4, 0.0][:n]):
        d = np.array(offset)
        result = signed_distance(d, Q1, np.zeros(n), Q2)
        sampled, refined = distance_to_minkowski_boundary(d, Q1, Q2, 100000)
        assert result.value < 0.0
        assert -result.value <= sampled + 1e-12
        assert -result.value == pytest.approx(refined, abs=1e-8)


@pytest.mark.parametrize("n", [2, 3])
def test_degenerate_ellipsoids_give_finite_exact_values(n: int) -> None:
    # A segment (X = diag(1, 0, ...)) and a point against a ball of radius 0.5: plain geometry.
    segment = np.zeros((n, n))
    segment[0, 0] = 1.0
    up = np.eye(n)[1]
    assert signed_distance(np.zeros(n), segment, 2.0 * up, 0.25 * np.eye(n)).value == pytest.approx(1.5)
    assert signed_distance(np.zeros(n), segment, 0.4 * up, 0.25 * np.eye(n)).value == pytest.approx(-0.1)
    point = signed_distance(np.zeros(n), np.zeros((n, n)), 2.0 * up, 0.25 * np.eye(n))
    assert point.value == pytest.approx(1.5)
    np.testing.assert_allclose(point.direction, -up, atol=1e-9)
    batch = signed_distances(np.zeros((2, n)), segment, np.array([2.0 * up, 0.4 * up]), 0.25 * np.eye(n))
    np.testing.assert_allclose(batch.values, [1.5, -0.1], atol=1e-9)


def test_signed_distance_of_concentric_balls_in_4d() -> None:
    result = signed_distance(np.zeros(4), 0.25 * np.eye(4), np.zeros(4), np.eye(4))
    assert result.value == pytest.approx(-1.5, abs=1e-12)
    assert np.linalg.norm(result.direction) == pytest.approx(1.0)


@SETTINGS
@given(
    first=ellipsoids(2),
    second=ellipsoids(2),
    shift=st.lists(st.floats(-5, 5), min_size=2, max_size=2),
)
def test_signed_distance_is_symmetric_and_translation_invariant_2d(
    first: tuple[Array, Array], second: tuple[Array, Array], shift: list[float]
) -> None:
    (c1, Q1), (c2, Q2) = first, second
    forward = signed_distance(c1, Q1, c2, Q2)
    backward = signed_distance(c2, Q2, c1, Q1)
    moved = signed_distance(c1 + np.array(shift), Q1, c2 + np.array(shift), Q2)
    assert backward.value == pytest.approx(forward.value, abs=1e-9)
    assert moved.value == pytest.approx(forward.value, abs=1e-9)
    if forward.value > 1e-6:  # unique maximiser: directions flip
        np.testing.assert_allclose(backward.direction, -forward.direction, atol=1e-6)


@SETTINGS
@given(first=ellipsoids(3), second=ellipsoids(3), seed=st.integers(0, 2**31 - 1))
def test_signed_distance_3d_symmetry_rotation_and_overlap_sign(
    first: tuple[Array, Array], second: tuple[Array, Array], seed: int
) -> None:
    (c1, Q1), (c2, Q2) = first, second
    R = random_rotation(np.random.default_rng(seed), 3)
    value = signed_distance(c1, Q1, c2, Q2).value
    assert signed_distance(c2, Q2, c1, Q1).value == pytest.approx(value, abs=1e-9)
    rotated = signed_distance(R @ c1, R @ Q1 @ R.T, R @ c2, R @ Q2 @ R.T).value
    assert rotated == pytest.approx(value, abs=1e-9)
    intersect = overlap_oracle(c1, Q1, c2, Q2)
    if abs(intersect - 1.0) > 1e-6:  # away from tangency the sign is decided by the oracle
        assert (value <= 0.0) == (intersect <= 1.0)


@SETTINGS
@given(
    n=st.integers(2, 4),
    r1=st.floats(0.1, 2.0),
    r2=st.floats(0.1, 2.0),
    seed=st.integers(0, 2**31 - 1),
    scale=st.floats(0.0, 6.0),
)
def test_signed_distance_of_two_balls_is_center_distance_minus_radii(
    n: int, r1: float, r2: float, seed: int, scale: float
) -> None:
    rng = np.random.default_rng(seed)
    c1, c2 = rng.normal(0, 1, n), rng.normal(0, 1, n)
    c1 = c2 + scale * (c1 - c2) / max(np.linalg.norm(c1 - c2), 1e-12)
    result = signed_distance(c1, r1**2 * np.eye(n), c2, r2**2 * np.eye(n))
    assert result.value == pytest.approx(np.linalg.norm(c1 - c2) - r1 - r2, abs=1e-9)


@SETTINGS
@given(first=ellipsoids(2), second=ellipsoids(2), factor=st.floats(0.2, 5.0))
def test_signed_distance_scales_linearly(
    first: tuple[Array, Array], second: tuple[Array, Array], factor: float
) -> None:
    (c1, Q1), (c2, Q2) = first, second
    base = signed_distance(c1, Q1, c2, Q2).value
    scaled = signed_distance(factor * c1, factor**2 * Q1, factor * c2, factor**2 * Q2).value
    assert scaled == pytest.approx(factor * base, abs=1e-9 * max(1.0, factor))


@pytest.mark.parametrize("n", [2, 3, 4])
def test_warm_start_and_batch_agree_with_the_cold_scalar_solve(n: int) -> None:
    rng = np.random.default_rng(300 + n)
    K = 40
    c1s = rng.normal(0.0, 1.0, (K, n))
    Q1s = np.array([random_spd(rng, n) for _ in range(K)])
    c2s = rng.normal(0.0, 1.0, (K, n))
    Q2 = random_spd(rng, n)
    warm = rng.standard_normal((K, n))
    batch = signed_distances(c1s, Q1s, c2s, Q2)
    batch_warm = signed_distances(c1s, Q1s, c2s, Q2, directions=warm)
    for k in range(K):
        cold = signed_distance(c1s[k], Q1s[k], c2s[k], Q2)
        warmed = signed_distance(c1s[k], Q1s[k], c2s[k], Q2, direction=warm[k])
        assert warmed.value == pytest.approx(cold.value, abs=1e-9)
        assert batch.values[k] == pytest.approx(cold.value, abs=1e-9)
        assert batch_warm.values[k] == pytest.approx(cold.value, abs=1e-9)
        assert batch.supports[k] == pytest.approx(
            math.sqrt(batch.directions[k] @ Q1s[k] @ batch.directions[k])
        )
    assert np.any(batch.values < 0) and np.any(batch.values > 0)


def test_batch_with_one_obstacle_centre_and_shared_configuration() -> None:
    rng = np.random.default_rng(9)
    c1s = rng.normal(0.0, 2.0, (30, 2))
    Q1 = random_spd(rng, 2)
    c2, Q2 = np.array([0.5, -0.2]), random_spd(rng, 2)
    batch = signed_distances(c1s, Q1, c2, Q2)
    expected = [signed_distance(c, Q1, c2, Q2).value for c in c1s]
    np.testing.assert_allclose(batch.values, expected, atol=1e-9)


# ----------------------------------------------------------------------------- signed distance: gradients


def _central(fun: object, x: Array, E: Array, h: float = 1e-6) -> float:
    assert callable(fun)
    return float((fun(x + h * E) - fun(x - h * E)) / (2.0 * h))


@pytest.mark.parametrize("n", [2, 3, 4])
@pytest.mark.parametrize("spread", [2.0, 0.3])  # mostly disjoint, mostly overlapping
def test_gradients_match_finite_differences(n: int, spread: float) -> None:
    rng = np.random.default_rng(400 + n + int(10 * spread))
    for _ in range(4):
        c1, X1 = rng.normal(0.0, spread, n), random_rotation(rng, n) @ spd_sqrt(random_spd(rng, n, 0.1))
        c2, Q2 = rng.normal(0.0, spread, n), random_spd(rng, n)
        Q1 = configuration_from_shape(X1)
        result = signed_distance(c1, Q1, c2, Q2)

        def sd(
            c1: Array = c1, Q1: Array = Q1, c2: Array = c2, Q2: Array = Q2, warm: Array = result.direction
        ) -> float:
            return signed_distance(c1, Q1, c2, Q2, direction=warm).value

        for i in range(n):
            e = np.eye(n)[i]
            assert result.grad_center[i] == pytest.approx(_central(lambda c: sd(c1=c), c1, e), abs=1e-6)
            assert result.grad_other_center[i] == pytest.approx(_central(lambda c: sd(c2=c), c2, e), abs=1e-6)
        for i in range(n):
            for j in range(i, n):
                E = np.zeros((n, n))
                E[i, j] = E[j, i] = 1.0
                want = _central(lambda Q: sd(Q1=Q), Q1, E)
                assert np.sum(result.grad_configuration * E) == pytest.approx(want, abs=1e-6)
                want = _central(lambda Q: sd(Q2=Q), Q2, E)
                assert np.sum(result.grad_other_configuration * E) == pytest.approx(want, abs=1e-6)
        G = signed_distance_shape_gradient(result, X1)
        for i in range(n):
            for j in range(n):
                E = np.zeros((n, n))
                E[i, j] = 1.0
                want = _central(lambda X: sd(Q1=X @ X.T), X1, E)
                assert G[i, j] == pytest.approx(want, abs=1e-6)


def test_shape_gradient_of_the_other_ellipsoid() -> None:
    rng = np.random.default_rng(11)
    c1, Q1 = np.array([3.0, 1.0, 0.0]), random_spd(rng, 3)
    X2 = random_rotation(rng, 3) @ spd_sqrt(random_spd(rng, 3))
    result = signed_distance(c1, Q1, np.zeros(3), X2 @ X2.T)
    G = signed_distance_shape_gradient(result, X2, other=True)
    E = np.zeros((3, 3))
    E[1, 2] = 1.0
    h = 1e-6
    plus = signed_distance(c1, Q1, np.zeros(3), (X2 + h * E) @ (X2 + h * E).T).value
    minus = signed_distance(c1, Q1, np.zeros(3), (X2 - h * E) @ (X2 - h * E).T).value
    assert G[1, 2] == pytest.approx((plus - minus) / (2 * h), abs=1e-6)


def test_bad_arguments_are_refused_with_a_clear_message() -> None:
    with pytest.raises(EllipsoidError, match=r"expected c1, c2 of shape \(n,\)"):
        signed_distance(np.zeros(2), np.eye(3), np.zeros(2), np.eye(2))
    with pytest.raises(EllipsoidError, match="Q2: not positive definite"):
        signed_distance(np.zeros(2), np.eye(2), np.ones(2), -np.eye(2), check=True)
    with pytest.raises(EllipsoidError, match="c1s: expected shape"):
        signed_distances(np.zeros(3), np.eye(3), np.zeros(3), np.eye(3))


# ----------------------------------------------------------------------------- conversions and balls


@pytest.mark.parametrize("n", [2, 3, 4])
def test_shape_factor_round_trips_through_configuration_and_attitude(n: int) -> None:
    rng = np.random.default_rng(500 + n)
    for _ in range(5):
        W = random_rotation(rng, n)
        Q = random_spd(rng, n)
        X = shape_from_configuration(Q, W)
        assert np.linalg.det(X) > 0
        Q_back, W_back = polar(X)
        np.testing.assert_allclose(Q_back, Q, atol=1e-12)
        np.testing.assert_allclose(W_back, W, atol=1e-10)
        np.testing.assert_allclose(W_back.T @ W_back, np.eye(n), atol=1e-12)
        np.testing.assert_allclose(configuration_from_shape(X), Q, atol=1e-12)
        root = shape_from_configuration(Q)
        np.testing.assert_allclose(root, root.T, atol=1e-14)
        np.testing.assert_allclose(root @ root, Q, atol=1e-12)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_semi_axes_round_trip_and_ball_radii_against_sampling(n: int) -> None:
    rng = np.random.default_rng(600 + n)
    Q = random_spd(rng, n)
    radii, axes = semi_axes(Q)
    assert np.all(np.diff(radii) >= 0)
    assert np.linalg.det(axes) == pytest.approx(1.0)
    np.testing.assert_allclose(configuration_from_axes(radii, axes), Q, atol=1e-12)
    for k in range(n):  # each axis endpoint is on the boundary
        assert (radii[k] * axes[:, k]) @ np.linalg.solve(Q, radii[k] * axes[:, k]) == pytest.approx(1.0)
    inner, outer = ball_radii(Q)
    distances = np.linalg.norm(boundary_points(np.zeros(n), Q, 50000), axis=1)
    assert inner <= distances.min() + 1e-12 and distances.min() - inner < 2e-2
    assert outer >= distances.max() - 1e-12 and outer - distances.max() < 2e-2
    W = random_rotation(rng, n)
    X = shape_from_axes(radii, axes, W)
    np.testing.assert_allclose(configuration_from_shape(X), Q, atol=1e-12)
    np.testing.assert_allclose(polar(X)[1], W, atol=1e-10)


# ----------------------------------------------------------------------------- containment and support


@pytest.mark.parametrize("n", [2, 3])
def test_containment_ratio_against_sampled_boundary(n: int) -> None:
    rng = np.random.default_rng(700 + n)
    verdicts = set()
    for _ in range(20):
        c1, Q1 = rng.normal(0, 0.2, n), random_spd(rng, n, 0.5, 2.0)
        c2, Q2 = rng.normal(0, 0.3, n), random_spd(rng, n, 0.02, 0.6)
        ratio = containment_ratio(c1, Q1, c2, Q2)
        x = boundary_points(c2, Q2, 40000) - c1
        sampled = float(np.max(np.einsum("ki,ij,kj->k", x, np.linalg.inv(Q1), x)))
        assert ratio >= sampled - 1e-12
        assert ratio - sampled < 1e-3 * max(1.0, ratio)
        verdict = contains(c1, Q1, c2, Q2)
        assert verdict == (ratio <= 1.0)
        verdicts.add(verdict)
        assert Ellipsoid(c1, Q1).contains(Ellipsoid(c2, Q2)) == verdict
    assert verdicts == {True, False}


def test_containment_of_concentric_and_shifted_balls() -> None:
    assert containment_ratio(np.zeros(3), np.eye(3), np.zeros(3), 0.25 * np.eye(3)) == pytest.approx(0.25)
    # ball of radius 0.5 shifted by 0.3 inside the unit ball: farthest point at 0.8
    shifted = containment_ratio(np.zeros(3), np.eye(3), np.array([0.3, 0, 0]), 0.25 * np.eye(3))
    assert shifted == pytest.approx(0.64, abs=1e-12)
    assert not contains(np.zeros(2), np.eye(2), np.array([0.6, 0.0]), 0.25 * np.eye(2))


def test_point_containment_and_support_function() -> None:
    rng = np.random.default_rng(12)
    c, Q = np.array([1.0, -2.0, 0.5]), random_spd(rng, 3)
    inside = c + 0.999 * boundary_points(np.zeros(3), Q, 500)
    outside = c + 1.001 * boundary_points(np.zeros(3), Q, 500)
    assert all(contains_point(c, Q, x) for x in inside)
    assert not any(contains_point(c, Q, x) for x in outside)
    e = Ellipsoid(c, Q)
    assert e.contains_point(inside[0]) and not e.contains_point(outside[0])
    for l in unit_directions(3, 20):
        sampled = float(np.max(boundary_points(c, Q, 60000) @ l))
        assert support(c, Q, l) == pytest.approx(sampled, abs=1e-3)
        assert e.support(l) == support(c, Q, l)


def test_ellipsoid_validates_and_measures_distance() -> None:
    with pytest.raises(EllipsoidError, match="configuration: not symmetric"):
        Ellipsoid(np.zeros(2), np.array([[1.0, 0.5], [0.0, 1.0]]))
    with pytest.raises(EllipsoidError, match=r"configuration: expected shape \(2, 2\)"):
        Ellipsoid(np.zeros(2), np.eye(3))
    with pytest.raises(EllipsoidError, match="shape: shape factor must have a positive determinant"):
        Ellipsoid.from_shape(np.zeros(2), np.diag([1.0, -1.0]))
    a = Ellipsoid.from_shape(np.zeros(2), Rotation.from_euler("z", 0.3).as_matrix()[:2, :2] * 0.5)
    b = Ellipsoid(np.array([2.0, 0.0]), 0.25 * np.eye(2))
    assert a.signed_distance(b).value == pytest.approx(1.0)
