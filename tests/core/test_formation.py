"""Formation geometry (MATH §7), checked against the actual geometry of spheres and ellipsoids."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ellipsoid_ros.core import formation as fm
from ellipsoid_ros.core.errors import EllipsoidError


def random_rotation(rng: np.random.Generator, n: int) -> np.ndarray:
    M, _ = np.linalg.qr(rng.normal(size=(n, n)))
    if np.linalg.det(M) < 0:
        M[:, 0] = -M[:, 0]
    return M


def shape_with_sigma_min(rng: np.random.Generator, n: int, sigma_min: float) -> np.ndarray:
    """A random shape factor X = U diag(σ) Vᵀ, det > 0, whose smallest singular value is ``sigma_min``."""
    sigma = np.concatenate([[sigma_min], sigma_min * rng.uniform(1.0, 3.0, size=n - 1)])
    return random_rotation(rng, n) @ np.diag(sigma) @ random_rotation(rng, n).T


def unit_directions(n: int, count: int, rng: np.random.Generator) -> np.ndarray:
    d = rng.normal(size=(count, n))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def sphere_inside_ellipsoid(x: np.ndarray, rho: float, q: np.ndarray, Q: np.ndarray, L: np.ndarray) -> float:
    """Smallest slack of h_E(l) − (⟨l, x⟩ + ρ) over directions l: ≥ 0 iff ball(x, ρ) ⊆ E(q, Q)."""
    support_E = L @ q + np.sqrt(np.einsum("ki,ij,kj->k", L, Q, L))
    support_ball = L @ x + rho
    return float(np.min(support_E - support_ball))


# ----------------------------------------------------------------------------- layouts


@pytest.mark.parametrize(
    ("count", "n", "best"),
    [(3, 2, math.sqrt(3)), (4, 2, math.sqrt(2)), (4, 3, math.sqrt(8 / 3)), (6, 3, math.sqrt(2))],
)
def test_generated_layout_reaches_known_packings(count: int, n: int, best: float) -> None:
    L = fm.generate_layout(count, n, margin=0.0)
    assert fm.min_separation(L) == pytest.approx(best, rel=1e-3)


@pytest.mark.parametrize("n", [2, 3, 4])
@pytest.mark.parametrize("count", [1, 2, 3, 5, 7, 10])
def test_generated_layout_is_deterministic_inside_and_spread(count: int, n: int) -> None:
    L = fm.generate_layout(count, n, margin=0.25)
    assert L.shape == (count, n)
    np.testing.assert_array_equal(L, fm.generate_layout(count, n, margin=0.25))
    norms = np.linalg.norm(L, axis=1)
    assert np.all(norms <= 0.75 + 1e-12)
    if count > 1:
        assert norms.max() == pytest.approx(0.75)
        # well spread: at least 60 % of the volume-packing estimate 2·0.75·count^(-1/n)
        assert fm.min_separation(L) >= 0.6 * 2 * 0.75 * count ** (-1 / n)
    if count >= n + 1:
        assert np.linalg.matrix_rank(np.hstack([np.ones((count, 1)), L])) == n + 1


def test_generate_layout_refuses_bad_arguments() -> None:
    with pytest.raises(EllipsoidError, match="member_count"):
        fm.generate_layout(0, 2)
    with pytest.raises(EllipsoidError, match="dimension"):
        fm.generate_layout(3, 1)
    with pytest.raises(EllipsoidError, match="margin"):
        fm.generate_layout(3, 2, margin=1.0)


# ----------------------------------------------------------------------------- the r_min rule, by geometry


def test_required_r_min_formula() -> None:
    L = np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.25]])
    d_min = math.hypot(0.5, 0.25)
    assert fm.required_r_min(L, 0.1, 0.02) == pytest.approx(max(0.22 / d_min, 0.1 / 0.5))
    assert fm.required_r_min(np.zeros((1, 2)), 0.1) == pytest.approx(0.1)
    assert fm.required_r_min(np.array([[1.0, 0.0], [0.0, 0.0]]), 0.1) == math.inf
    assert fm.required_r_min(np.array([[0.1, 0.0], [0.1, 0.0]]), 0.1) == math.inf
    # point members (ρ = 0) may sit on the unit sphere; only the gap δ_m then matters
    assert fm.required_r_min(np.array([[1.0, 0.0], [-1.0, 0.0]]), 0.0, 0.1) == pytest.approx(0.05)
    assert fm.best_margin(4, 2, 0.0, 0.0) == 0.0


@settings(max_examples=40, deadline=None)
@given(
    n=st.sampled_from([2, 3]),
    count=st.integers(1, 9),
    rho=st.floats(0.01, 0.5),
    delta_m=st.floats(0.0, 0.2),
    seed=st.integers(0, 2**31 - 1),
    extra=st.floats(1.0, 2.0),
)
def test_members_inside_and_apart_when_r_min_is_enough(n, count, rho, delta_m, seed, extra) -> None:
    """With σmin(X) ≥ r_min ≥ required, every member sphere is in the container and the gaps are ≥ δ_m."""
    rng = np.random.default_rng(seed)
    margin = fm.best_margin(count, n, rho, delta_m)
    L = fm.generate_layout(count, n, margin)
    r_min = fm.required_r_min(L, rho, delta_m) * extra
    assert fm.check_layout(L, rho, r_min, delta_m) == []
    q = rng.normal(size=n) * 3
    X = shape_with_sigma_min(rng, n, r_min)
    x = fm.member_positions(q, X, L)
    Q = X @ X.T
    directions = unit_directions(n, 4000, rng)
    for xi in x:
        assert sphere_inside_ellipsoid(xi, rho, q, Q, directions) >= -1e-9
    if count > 1:
        assert fm.min_separation(x) >= 2 * rho + delta_m - 1e-9


def test_too_small_r_min_is_warned_and_really_unsafe() -> None:
    L = fm.generate_layout(4, 2, margin=0.3)
    rho, delta_m = 0.2, 0.05
    required = fm.required_r_min(L, rho, delta_m)
    warnings = fm.check_layout(L, rho, 0.5 * required, delta_m)
    assert len(warnings) == 1 and "r_min" in warnings[0] and "MATH §7" in warnings[0]
    # a ball-shaped container at half the required r_min shows the breach
    X = 0.5 * required * np.eye(2)
    x = fm.member_positions(np.zeros(2), X, L)
    inside = min(
        sphere_inside_ellipsoid(
            xi, rho, np.zeros(2), X @ X.T, unit_directions(2, 2000, np.random.default_rng(0))
        )
        for xi in x
    )
    assert inside < 0 or fm.min_separation(x) < 2 * rho + delta_m


def test_check_layout_flags_outside_and_duplicate_members() -> None:
    L = np.array([[1.2, 0.0], [0.0, 0.3], [0.0, 0.3]])
    warnings = fm.check_layout(L, 0.1, 10.0)
    assert any("member 0" in w and "outside" in w for w in warnings)
    assert any("members 1 and 2" in w for w in warnings)


def test_best_margin_balances_the_two_terms() -> None:
    rho, delta_m = 0.15, 0.05
    margin = fm.best_margin(5, 2, rho, delta_m)
    L = fm.generate_layout(5, 2, margin)
    inside = rho / (1 - np.linalg.norm(L, axis=1).max())
    apart = (2 * rho + delta_m) / fm.min_separation(L)
    assert inside == pytest.approx(apart)
    best = fm.required_r_min(L, rho, delta_m)
    for other in (margin - 0.05, margin + 0.05):
        assert fm.required_r_min(fm.generate_layout(5, 2, other), rho, delta_m) > best


# ------------------------------------------------------------ positions, velocities, estimation


def test_positions_and_feedforward_velocities() -> None:
    L = np.array([[0.5, 0.0], [0.0, -0.5], [0.2, 0.2]])
    q, X = np.array([1.0, 2.0]), np.array([[2.0, 1.0], [0.0, 1.0]])
    np.testing.assert_allclose(fm.member_positions(q, X, L)[0], [2.0, 2.0])
    # finite difference of x_i(t) = q(t) + X(t) ℓ_i against q̇ + Ẋ ℓ_i
    q_dot, X_dot, h = np.array([0.3, -0.1]), np.array([[0.0, 0.5], [-0.2, 0.1]]), 1e-6
    fd = (fm.member_positions(q + h * q_dot, X + h * X_dot, L) - fm.member_positions(q, X, L)) / h
    np.testing.assert_allclose(fm.member_velocities(q_dot, X_dot, L), fd, atol=1e-6)
    with pytest.raises(EllipsoidError, match="layout"):
        fm.member_positions(q, X, np.zeros((3, 3)))


@pytest.mark.parametrize("n", [2, 3])
def test_estimate_recovers_container_exactly_without_noise(n: int) -> None:
    rng = np.random.default_rng(n)
    L = fm.generate_layout(n + 3, n, 0.3)
    q, X = rng.normal(size=n), shape_with_sigma_min(rng, n, 0.4)
    q_hat, X_hat = fm.estimate_container(fm.member_positions(q, X, L), L)
    np.testing.assert_allclose(q_hat, q, atol=1e-12)
    np.testing.assert_allclose(X_hat, X, atol=1e-12)


def test_estimate_is_the_least_squares_solution_with_noise() -> None:
    rng = np.random.default_rng(7)
    n, L = 2, fm.generate_layout(8, 2, 0.3)
    q, X = np.array([1.0, -1.0]), shape_with_sigma_min(rng, n, 0.5)
    Y = fm.member_positions(q, X, L) + 0.01 * rng.normal(size=(8, n))
    q_hat, X_hat = fm.estimate_container(Y, L)

    def residual(qq: np.ndarray, XX: np.ndarray) -> float:
        return float(np.sum((fm.member_positions(qq, XX, L) - Y) ** 2))

    # first-order optimality: the residuals are orthogonal to [1, ℓ_i]
    R = fm.member_positions(q_hat, X_hat, L) - Y
    np.testing.assert_allclose(np.hstack([np.ones((8, 1)), L]).T @ R, 0.0, atol=1e-12)
    base = residual(q_hat, X_hat)
    for _ in range(20):
        assert residual(q_hat + 1e-3 * rng.normal(size=n), X_hat + 1e-3 * rng.normal(size=(n, n))) > base
    assert np.linalg.norm(q_hat - q) < 0.02


def test_estimate_needs_affinely_independent_members() -> None:
    collinear = np.array([[0.0, 0.0], [0.5, 0.0], [-0.5, 0.0], [0.25, 0.0]])
    with pytest.raises(EllipsoidError, match="3 affinely independent"):
        fm.estimate_container(collinear, collinear)
    two = fm.generate_layout(2, 2)
    with pytest.raises(EllipsoidError, match="affinely independent"):
        fm.estimate_container(two, two)
    L = fm.generate_layout(4, 2)
    with pytest.raises(EllipsoidError, match="expected 4 members"):
        fm.estimate_container(L[:3], L)
    mirrored = L * np.array([1.0, -1.0])
    with pytest.raises(EllipsoidError, match="positive determinant"):
        fm.estimate_container(mirrored, L)


def test_core_formation_does_not_import_rclpy() -> None:
    code = "import sys, ellipsoid_ros.core.formation; sys.exit('rclpy' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
