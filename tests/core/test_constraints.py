"""The constraint functions of the constrained method: values against independent methods, gradients
against finite differences in the state ``(q, X)`` (through ``Q = X Xᵀ``), and the ``vec`` convention."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ellipsoid_ros.core import constraints
from ellipsoid_ros.core.constraints import (
    eigen_constraints,
    from_vector,
    norm_constraint,
    obstacle_constraint,
    signed_distance_batch,
    signed_distance_hessian,
    to_vector,
)
from ellipsoid_ros.core.ellipsoid import signed_distance, signed_distance_shape_gradient


def random_spd(rng: np.random.Generator, n: int, low: float = 0.1, high: float = 1.0) -> np.ndarray:
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (V * rng.uniform(low, high, size=n) ** 2) @ V.T


def random_shape(rng: np.random.Generator, n: int) -> np.ndarray:
    """A shape factor ``X = Q^{1/2} W`` with ``det X > 0`` and well separated singular values."""
    axes, _ = np.linalg.qr(rng.normal(size=(n, n)))
    radii = 0.3 + 0.25 * np.arange(n) + rng.uniform(0.0, 0.05, size=n)
    W, _ = np.linalg.qr(rng.normal(size=(n, n)))
    if np.linalg.det(W) < 0:
        W[:, 0] = -W[:, 0]
    return np.asarray(((axes * radii) @ axes.T) @ W)


def brute_force_sd_2d(d: np.ndarray, Q: np.ndarray, Qb: np.ndarray, samples: int = 200_000) -> float:
    """``max_l f(l)`` over a dense set of unit vectors (an independent check of MATH §3 in 2-D)."""
    theta = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    L = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    f = L @ d - np.sqrt(np.einsum("ti,ij,tj->t", L, Q, L)) - np.sqrt(np.einsum("ti,ij,tj->t", L, Qb, L))
    return float(f.max())


def test_vec_convention_stacks_columns() -> None:
    rng = np.random.default_rng(0)
    n, m = 3, 2
    q, X = rng.normal(size=n), rng.normal(size=(n, n))
    A, B, U = rng.normal(size=(n, n)), rng.normal(size=(n, m)), rng.normal(size=(m, n))
    z = to_vector(q, X)
    assert np.array_equal(z[n:], X.T.ravel())  # columns one after the other
    q2, X2 = from_vector(z, n)
    assert np.array_equal(q2, q) and np.array_equal(X2, X)
    # vec(A X) = (I ⊗ A) vec X and vec(B U) = (I ⊗ B) vec U (MATH §2)
    assert np.allclose(to_vector(q, A @ X)[n:], np.kron(np.eye(n), A) @ z[n:])
    w = to_vector(np.zeros(m), U)
    assert np.allclose(to_vector(q, B @ U)[n:], np.kron(np.eye(n), B) @ w[m:])
    u2, U2 = from_vector(w, m, n)
    assert np.array_equal(U2, U) and np.array_equal(u2, np.zeros(m))


def test_signed_distance_batch_matches_brute_force_in_2d() -> None:
    rng = np.random.default_rng(1)
    for _ in range(12):
        Q, Qb = random_spd(rng, 2), random_spd(rng, 2)
        d = rng.normal(size=2) * 1.5
        sd, l = signed_distance_batch(d[None], Q[None], Qb[None])
        reference = brute_force_sd_2d(d, Q, Qb)
        # The brute force sits below the maximum by O((2π / samples)²); ours is a value f(l), never above it.
        assert sd[0] <= reference + 1e-9
        if reference > 0:  # disjoint: the maximum is unique and Newton's method finds it
            assert abs(sd[0] - reference) < 1e-8
        assert abs(np.linalg.norm(l[0]) - 1.0) < 1e-12


def test_signed_distance_batch_from_starting_directions_matches_the_geometry_helper() -> None:
    """Warm starts (as the solver gives them: the maximisers of a nearby problem), in 2-D (closed-form
    angle iteration) and 3-D, for many pairs at once."""
    rng = np.random.default_rng(4)
    for n in (2, 3):
        K = 200
        d = rng.normal(size=(K, n)) * 2.0
        Q = np.array([random_spd(rng, n) for _ in range(K)])
        Qb = np.array([random_spd(rng, n) for _ in range(K)])
        l0 = rng.normal(size=(K, n))  # anywhere: the start is the better of l0 and d / |d|
        sd, l = signed_distance_batch(d, Q, Qb, l0)
        assert np.allclose(np.linalg.norm(l, axis=1), 1.0, atol=1e-12)
        for k in range(K):
            ref = signed_distance(d[k], Q[k], np.zeros(n), Qb[k])
            if ref.value > 0:
                assert abs(sd[k] - ref.value) < 1e-9, (n, k)
            else:
                assert sd[k] <= ref.value + 1e-9  # a lower bound in the overlap


def test_signed_distance_batch_matches_the_geometry_helper() -> None:
    rng = np.random.default_rng(2)
    for n in (2, 3):
        pairs = [(rng.normal(size=n) * 2.0, random_spd(rng, n), random_spd(rng, n)) for _ in range(40)]
        d = np.array([p[0] for p in pairs])
        Q = np.array([p[1] for p in pairs])
        Qb = np.array([p[2] for p in pairs])
        sd, l = signed_distance_batch(d, Q, Qb)
        for k, (dk, Qk, Qbk) in enumerate(pairs):
            ref = signed_distance(dk, Qk, np.zeros(n), Qbk)
            if ref.value > 0:
                assert abs(sd[k] - ref.value) < 1e-9
                assert np.allclose(l[k], ref.direction, atol=1e-6)
            else:  # overlapping: both are lower bounds of the same maximum, and close
                assert abs(sd[k] - ref.value) < 0.05


def test_signed_distance_of_balls_is_the_gap() -> None:
    d = np.array([[3.0, 4.0], [0.1, 0.0]])
    Q = np.array([np.eye(2) * 1.0, np.eye(2) * 0.25])
    Qb = np.array([np.eye(2) * 4.0, np.eye(2) * 0.25])
    sd, l = signed_distance_batch(d, Q, Qb)
    assert np.allclose(sd, [5.0 - 1.0 - 2.0, 0.1 - 1.0])
    assert np.allclose(l[0], [0.6, 0.8])


def _central(f, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    grad = np.zeros_like(x)
    for idx in np.ndindex(x.shape):
        e = np.zeros_like(x)
        e[idx] = eps
        grad[idx] = (f(x + e) - f(x - e)) / (2 * eps)
    return grad


@settings(max_examples=15, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), n=st.sampled_from([2, 3]))
def test_obstacle_constraint_gradients_against_finite_differences(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    X = random_shape(rng, n)
    Qb = random_spd(rng, n)
    q_b = np.zeros(n)
    direction = rng.normal(size=n)
    direction /= np.linalg.norm(direction)
    q = direction * (2.5 + rng.uniform(0, 1))  # disjoint, where sd is smooth
    delta = 0.05

    def c_of(qq: np.ndarray, XX: np.ndarray) -> float:
        return float(obstacle_constraint(qq[None], XX[None], q_b[None], Qb[None], delta)[0][0])

    c, g_q, g_X, _ = obstacle_constraint(q[None], X[None], q_b[None], Qb[None], delta)
    assert np.allclose(g_q[0], _central(lambda qq: c_of(qq, X), q), atol=1e-7)
    assert np.allclose(g_X[0], _central(lambda XX: c_of(q, XX), X), atol=1e-7)
    # The same as the geometry helper's envelope gradients, with the sign of δ − sd.
    ref = signed_distance(q, X @ X.T, q_b, Qb)
    assert np.isclose(c[0], delta - ref.value, atol=1e-10)
    assert np.allclose(g_X[0], -signed_distance_shape_gradient(ref, X), atol=1e-7)


def test_obstacle_constraint_with_a_moving_obstacle_uses_its_centre_of_the_moment() -> None:
    X = 0.3 * np.eye(2)
    Qb = 0.04 * np.eye(2)
    q = np.zeros((2, 2))
    q_b = np.array([[1.0, 0.0], [2.0, 0.0]])  # the same obstacle at two times
    c, _, _, _ = obstacle_constraint(q, np.array([X, X]), q_b, np.array([Qb, Qb]), 0.0)
    assert np.allclose(-c, [1.0 - 0.3 - 0.2, 2.0 - 0.3 - 0.2])


@settings(max_examples=15, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000), n=st.sampled_from([2, 3]))
def test_size_constraint_gradients_against_finite_differences(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    X = random_shape(rng, n)
    for upper, radius in ((True, 0.7), (False, 0.2)):
        c, grad, V = eigen_constraints(X[None], radius, upper)
        lam = np.linalg.eigvalsh(X @ X.T)
        sign = 1.0 if upper else -1.0
        assert np.allclose(c[0], sign * (lam - radius**2) / (2 * radius))
        for i in range(n):
            fd = _central(
                lambda XX, i=i, r=radius, up=upper: float(eigen_constraints(XX[None], r, up)[0][0, i]), X
            )
            assert np.allclose(grad[0, i], fd, atol=1e-7)
        # Near the bound the scaled constraint is the singular-value margin to first order.
        assert np.allclose(np.sqrt(lam), np.linalg.svd(X, compute_uv=False)[::-1])
        assert np.allclose(V[0] @ np.diag(lam) @ V[0].T, X @ X.T)


def test_norm_constraint_value_and_gradient() -> None:
    rng = np.random.default_rng(3)
    u = rng.normal(size=(4, 2))
    U = rng.normal(size=(4, 2, 3))
    for v, bound in ((u, 1.5), (U, 2.0)):
        c, g = norm_constraint(v, bound)
        norms = np.linalg.norm(v.reshape(4, -1), axis=1)
        assert np.allclose(c, (norms**2 - bound**2) / (2 * bound))
        for k in range(4):
            fd = _central(lambda x, b=bound: float(norm_constraint(x[None], b)[0][0]), v[k])
            assert np.allclose(g[k], fd, atol=1e-8)
    # At the bound it equals ‖v‖ − b to first order: its derivative along v/‖v‖ is 1.
    c_on, _ = norm_constraint(np.array([[1.5, 0.0]]), 1.5)
    c_off, _ = norm_constraint(np.array([[1.5 + 1e-6, 0.0]]), 1.5)
    assert np.isclose(c_on[0], 0.0) and np.isclose((c_off[0] - c_on[0]) / 1e-6, 1.0, atol=1e-6)


def test_signed_distance_hessian_matches_finite_differences_of_the_signed_distance() -> None:
    """``∇²sd`` in ``(q, vec X)`` (envelope plus implicit function) against central differences of ``sd``.

    Apart and overlapping, 2-D and 3-D; the ``q`` block is positive semidefinite (``sd`` is convex in ``q``).
    """
    rng = np.random.default_rng(7)
    checked = 0
    for n in (2, 3):
        for apart in (True, True, False):
            X = random_shape(rng, n)
            Qb = random_spd(rng, n, 0.2, 0.6)
            direction = rng.normal(size=n)
            q = direction / np.linalg.norm(direction) * (2.5 if apart else 0.3)
            z0 = to_vector(q, X)

            def sd(z: np.ndarray, n: int = n, Qb: np.ndarray = Qb) -> float:
                qq, XX = from_vector(z, n)
                return float(signed_distance_batch(qq[None], (XX @ XX.T)[None], Qb[None])[0][0])

            _, l = signed_distance_batch(q[None], (X @ X.T)[None], Qb[None])
            H, strict = signed_distance_hessian(q[None], X[None], Qb[None], l)
            assert strict[0]
            nz, eps = z0.size, 1e-4
            E = np.eye(nz) * eps
            fd = np.array(
                [
                    [
                        (
                            sd(z0 + E[i] + E[j])
                            - sd(z0 + E[i] - E[j])
                            - sd(z0 - E[i] + E[j])
                            + sd(z0 - E[i] - E[j])
                        )
                        / (4 * eps * eps)
                        for j in range(nz)
                    ]
                    for i in range(nz)
                ]
            )
            assert np.abs(H[0] - fd).max() <= 1e-5 * (1.0 + np.abs(fd).max())
            assert np.allclose(H[0], H[0].T, atol=1e-12)
            assert np.linalg.eigvalsh(H[0][:n, :n]).min() >= -1e-12
            checked += 1
    assert checked == 6


def test_signed_distance_hessian_in_2d_is_the_general_formula() -> None:
    """The 2-D closed form (two outer products) against the formula for any dimension (an inverse of
    the tangent Hessian), on pairs apart, touching and overlapping, strict maxima or not."""
    rng = np.random.default_rng(19)
    K = 300
    X = np.stack([random_shape(rng, 2) for _ in range(K)])
    Qb = np.stack([random_spd(rng, 2, 0.05, 0.8) for _ in range(K)])
    d = rng.normal(size=(K, 2)) * rng.uniform(0.05, 3.0, (K, 1))
    _, l = signed_distance_batch(d, X @ np.swapaxes(X, 1, 2), Qb)
    l[:20] = rng.normal(size=(20, 2))  # not maximisers: h of either sign
    l[:20] /= np.linalg.norm(l[:20], axis=1)[:, None]
    H2, strict2 = signed_distance_hessian(d, X, Qb, l)
    Hn, strictn = constraints._signed_distance_hessian_nd(d, X, Qb, l)
    assert np.array_equal(strict2, strictn) and 0 < strict2.sum() < K
    assert np.abs(H2 - Hn).max() <= 1e-12 * np.abs(Hn).max()


def test_rows_stalled_at_rounding_stop_without_losing_accuracy(monkeypatch: pytest.MonkeyPatch) -> None:
    """Containers squashed to a segment (eigenvalues 1e-9 to 1e-6): the gradient test sits below
    the rounding of the gradient, so such rows would run every iteration; stopping them after a
    few stalled steps gives the same signed distances to rounding, with a fraction of the work."""
    rng = np.random.default_rng(5)
    K = 400
    rotations = np.linalg.qr(rng.standard_normal((K, 3, 3)))[0]
    widths = np.stack([rng.uniform(1e-9, 1e-6, K), rng.uniform(0.01, 0.1, K), rng.uniform(0.01, 0.1, K)], 1)
    Q = rotations @ (widths[:, :, None] * np.swapaxes(rotations, 1, 2))
    Qb = np.broadcast_to(0.0225 * np.eye(3), (K, 3, 3)).copy()
    d = rng.standard_normal((K, 3))
    d *= rng.uniform(0.05, 0.6, (K, 1)) / np.linalg.norm(d, axis=1, keepdims=True)
    evaluations = {"count": 0}
    support_terms = constraints._columns_terms  # one evaluation of every running row

    def counted(*args: np.ndarray) -> tuple[np.ndarray, ...]:
        evaluations["count"] += 1
        return support_terms(*args)

    monkeypatch.setattr(constraints, "_columns_terms", counted)
    sd, _ = signed_distance_batch(d, Q, Qb)
    with_stop = evaluations["count"]
    monkeypatch.setattr(constraints, "_STALLS", 10**9)  # never stop a stalled row
    evaluations["count"] = 0
    sd_all, _ = signed_distance_batch(d, Q, Qb)
    assert np.max(np.abs(sd - sd_all)) <= 1e-12
    assert with_stop < 0.5 * evaluations["count"]


def test_largest_tangent_eigenvalue_of_the_sphere_hessian() -> None:
    """``H = T S Tᵀ − σ l lᵀ`` (``T`` an orthonormal basis of the tangent space of ``l``): in 3-D the
    closed form from ``tr H`` and ``det H`` is the largest eigenvalue of ``S``; beyond, the largest of
    all (``−σ`` where every eigenvalue of ``S`` is below it)."""
    rng = np.random.default_rng(11)
    for n in (3, 4):
        K = 300
        l = rng.normal(size=(K, n))
        l /= np.linalg.norm(l, axis=1, keepdims=True)
        basis = np.linalg.qr(np.concatenate([l[:, :, None], rng.normal(size=(K, n, n - 1))], axis=2))[0]
        T = basis[:, :, 1:]  # orthogonal to l
        S = rng.normal(size=(K, n - 1, n - 1)) * rng.uniform(0.01, 10.0, size=(K, 1, 1))
        S = 0.5 * (S + np.swapaxes(S, 1, 2))
        sigma = rng.uniform(0.5, 20.0, size=K)
        H = T @ S @ np.swapaxes(T, 1, 2) - sigma[:, None, None] * l[:, :, None] * l[:, None, :]
        top = constraints._largest_tangent_eigenvalue(np.moveaxis(H, 0, 2), sigma)
        expected = np.linalg.eigvalsh(S)[:, -1]
        if n > 3:
            expected = np.maximum(expected, -sigma)
        size = np.abs(np.linalg.eigvalsh(S)).max(axis=1) + sigma
        assert np.all(np.abs(top - expected) <= 1e-6 * size), n


def test_signed_distance_batch_reports_the_value_at_the_direction_it_returns() -> None:
    """3-D and 4-D, apart, overlapping and squashed: ``sd`` is ``f(l)`` at the returned unit ``l``
    (to rounding), never below the value at either start, and for balls the gap."""
    rng = np.random.default_rng(12)
    for n in (3, 4):
        K = 240
        Q = np.array([random_spd(rng, n, 0.05, 0.8) for _ in range(K)])
        Q[:40] = np.array([random_spd(rng, n, 1e-6, 0.5) for _ in range(40)])  # squashed
        Qb = np.array([random_spd(rng, n, 0.05, 0.8) for _ in range(K)])
        d = rng.normal(size=(K, n)) * rng.uniform(0.05, 2.5, size=(K, 1))  # many overlap
        l0 = rng.normal(size=(K, n))
        sd, l = signed_distance_batch(d, Q, Qb, l0)
        assert np.allclose(np.linalg.norm(l, axis=1), 1.0, atol=1e-12)
        f_at = constraints._support_terms(l, d, Q, Qb)[0]
        scale = 1.0 + np.linalg.norm(d, axis=1)
        assert np.all(np.abs(sd - f_at) <= 1e-13 * scale), n
        along = d / np.linalg.norm(d, axis=1, keepdims=True)
        unit0 = l0 / np.linalg.norm(l0, axis=1, keepdims=True)
        for start in (along, unit0):
            assert np.all(sd >= constraints._support_terms(start, d, Q, Qb)[0] - 1e-13 * scale), n
        assert np.any(sd < 0.0) and np.any(sd > 0.0)
    balls_d = rng.normal(size=(20, 4)) * 3.0
    radii = rng.uniform(0.1, 0.4, size=(20, 2))
    eye = np.eye(4)
    sd, l = signed_distance_batch(
        balls_d, radii[:, 0, None, None] ** 2 * eye, radii[:, 1, None, None] ** 2 * eye, -balls_d
    )
    gap = np.linalg.norm(balls_d, axis=1) - radii.sum(axis=1)
    assert np.allclose(sd, gap, atol=1e-12)
    assert np.allclose(l, balls_d / np.linalg.norm(balls_d, axis=1, keepdims=True), atol=1e-6)
