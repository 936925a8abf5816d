"""The loops over entries of :mod:`ellipsoid_ros.core.batched` against numpy's batched kernels."""

from __future__ import annotations

import numpy as np
import pytest

from ellipsoid_ros.core import batched

# Shapes on both sides of the loop limit (LOOP_MAX = 4 loops, 5 falls back to numpy).
SIZES = [1, 2, 3, 4, 5]


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261217)


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("k", [1, 2, 3])
def test_outer_products_and_gram_match_matmul(rng: np.random.Generator, n: int, k: int) -> None:
    X = rng.normal(size=(37, n, k))
    Q = batched.outer_products(X)
    np.testing.assert_allclose(Q, X @ np.swapaxes(X, 1, 2), rtol=0, atol=1e-13)
    assert np.array_equal(Q, np.swapaxes(Q, 1, 2))  # symmetric to the last bit
    G = batched.gram(X)
    np.testing.assert_allclose(G, np.swapaxes(X, 1, 2) @ X, rtol=0, atol=1e-13)
    assert G.shape == (37, k, k)


@pytest.mark.parametrize("n", SIZES)
def test_det_matches_lapack(rng: np.random.Generator, n: int) -> None:
    X = rng.normal(size=(41, n, n))
    np.testing.assert_allclose(batched.det(X), np.linalg.det(X), rtol=1e-12, atol=1e-13)
    # singular and orientation-reversing matrices keep their sign (0 and < 0)
    if n > 1:
        flat = X.copy()
        flat[:, -1] = flat[:, 0]
        assert np.all(np.abs(batched.det(flat)) <= 1e-12 * (1.0 + np.abs(X).max() ** n))
    mirrored = X.copy()
    mirrored[:, 0] *= -1.0
    np.testing.assert_allclose(batched.det(mirrored), -np.linalg.det(X), rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("n", SIZES)
def test_apply_matches_einsum_for_one_matrix_and_a_stack_of_them(rng: np.random.Generator, n: int) -> None:
    X = rng.normal(size=(23, n, 2))
    A = rng.normal(size=(3, n))
    np.testing.assert_allclose(batched.apply(A, X), np.einsum("ij,kjl->kil", A, X), rtol=0, atol=1e-13)
    F = rng.normal(size=(5, 4, n))
    np.testing.assert_allclose(batched.apply(F, X), np.einsum("fab,kbc->kfac", F, X), rtol=0, atol=1e-13)


@pytest.mark.parametrize("n", SIZES)
def test_matvec_broadcasts_leading_axes(rng: np.random.Generator, n: int) -> None:
    M = rng.normal(size=(19, n, n))
    v = rng.normal(size=(19, n))
    np.testing.assert_allclose(batched.matvec(M, v), np.einsum("kij,kj->ki", M, v), rtol=0, atol=1e-13)
    candidates = rng.normal(size=(4, 19, n))
    np.testing.assert_allclose(
        batched.matvec(M, candidates), np.einsum("kij,bkj->bki", M, candidates), rtol=0, atol=1e-13
    )


@pytest.mark.parametrize("n", SIZES)
def test_inverse_matches_lapack_on_well_conditioned_stacks(rng: np.random.Generator, n: int) -> None:
    X = rng.normal(size=(29, n, n)) + 3.0 * np.eye(n)
    inverse = batched.inverse(X)
    np.testing.assert_allclose(inverse, np.linalg.inv(X), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(inverse @ X, np.broadcast_to(np.eye(n), X.shape), rtol=0, atol=1e-12)


@pytest.mark.parametrize("n", SIZES)
def test_largest_eigenvalue_matches_lapack_including_repeated_ones(rng: np.random.Generator, n: int) -> None:
    S = rng.normal(size=(31, n, n))
    S = S + np.swapaxes(S, 1, 2)
    S[0] = 2.5 * np.eye(n)  # one eigenvalue, n times
    S[1] = 0.0
    np.testing.assert_allclose(
        batched.largest_eigenvalue(S), np.linalg.eigvalsh(S)[:, -1], rtol=0, atol=1e-13
    )


def plain_sweep(F: np.ndarray, e: np.ndarray, x0: np.ndarray) -> np.ndarray:
    x = np.empty((e.shape[0] + 1, e.shape[1]))
    x[0] = x0
    for k in range(e.shape[0]):
        x[k + 1] = F[k] @ x[k] + e[k]
    return x


@pytest.mark.parametrize("N", [1, 2, 7, 64, 100])
def test_prefix_compose_gives_every_composition(rng: np.random.Generator, N: int) -> None:
    M = 0.3 * rng.normal(size=(N, 3, 3))
    b = rng.normal(size=(N, 3, 2))
    Ms, bs = batched.prefix_compose(M, b)
    acc_M, acc_b = np.eye(3), np.zeros((3, 2))
    for k in range(N):
        acc_M, acc_b = M[k] @ acc_M, M[k] @ acc_b + b[k]
        np.testing.assert_allclose(Ms[k], acc_M, rtol=0, atol=1e-13)
        np.testing.assert_allclose(bs[k], acc_b, rtol=0, atol=1e-13)


def test_affine_sweep_equals_the_step_by_step_loop(rng: np.random.Generator) -> None:
    N, n = 100, 6
    F = np.eye(n) + 0.05 * rng.normal(size=(N, n, n))
    e = rng.normal(size=(N, n))
    x0 = rng.normal(size=n)
    x = batched.affine_sweep(F, e, x0)
    expected = plain_sweep(F, e, x0)
    np.testing.assert_allclose(x, expected, rtol=0, atol=1e-12 * np.abs(expected).max())


def test_affine_sweep_of_columns_sweeps_each_column(rng: np.random.Generator) -> None:
    """``e (N, n, c)``: each column is the sweep of its own ``e[:, :, j]`` from ``x0[:, j]``."""
    N, n, c = 100, 6, 5
    F = np.eye(n) + 0.05 * rng.normal(size=(N, n, n))
    e = rng.normal(size=(N, n, c))
    x0 = rng.normal(size=(n, c))
    x = batched.affine_sweep(F, e, x0)
    assert x.shape == (N + 1, n, c)
    for j in range(c):
        expected = plain_sweep(F, e[:, :, j], x0[:, j])
        np.testing.assert_allclose(x[:, :, j], expected, rtol=0, atol=1e-12 * np.abs(expected).max())


def test_affine_sweep_steps_one_by_one_when_the_scan_breaks_the_steps(
    rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A scan whose result does not satisfy every step (here: one made 1e-11 off) is not used; with
    ``scan=False`` the loop runs without one."""
    N, n = 40, 4
    F = np.eye(n) + 0.1 * rng.normal(size=(N, n, n))
    e = rng.normal(size=(N, n))
    x0 = rng.normal(size=n)
    real = batched.prefix_compose

    def off(M: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Ms, bs = real(M, b)
        return Ms, bs * (1.0 + 1e-11)

    assert np.array_equal(batched.affine_sweep(F, e, x0, scan=False), plain_sweep_out(F, e, x0))
    monkeypatch.setattr(batched, "prefix_compose", off)
    x = batched.affine_sweep(F, e, x0)
    assert np.array_equal(x, plain_sweep_out(F, e, x0))  # the plain loop's result, to the bit
    # The same for columns: one column's scan off is enough to step them all one by one.
    E = np.stack([e, -e], axis=2)
    X0 = np.stack([x0, -x0], axis=1)
    X = batched.affine_sweep(F, E, X0)
    stepped = np.empty_like(X)
    stepped[0] = X0
    for k in range(N):
        stepped[k + 1] = F[k] @ stepped[k] + E[k]
    assert np.array_equal(X, stepped)


def plain_sweep_out(F: np.ndarray, e: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """:func:`plain_sweep` with the products written as :func:`.batched.affine_sweep`'s loop does."""
    x = np.empty((e.shape[0] + 1, e.shape[1]))
    x[0] = x0
    for k in range(e.shape[0]):
        np.matmul(F[k], x[k], out=x[k + 1])
        x[k + 1] += e[k]
    return x


def test_symmetric_eigenvalues_3_match_lapack(rng: np.random.Generator) -> None:
    A = rng.normal(size=(500, 3, 3))
    S = A @ np.swapaxes(A, 1, 2)  # positive semi-definite, as Q = X Xᵀ
    S[:100] = A[:100] + np.swapaxes(A[:100], 1, 2)  # indefinite too
    lam = batched.symmetric_eigenvalues_3(S)
    scale = np.abs(S).max(axis=(1, 2))[:, None]
    assert np.all(np.abs(lam - np.linalg.eigvalsh(S)) <= 1e-12 * scale)
    assert np.all(np.diff(lam, axis=1) >= 0.0)


def test_symmetric_eigenvalues_3_next_to_repeated_ones(rng: np.random.Generator) -> None:
    """Double and triple eigenvalues (rotated balls, discs, needles): within a few 1e-8 ‖S‖, as documented."""
    R, _ = np.linalg.qr(rng.normal(size=(300, 3, 3)))
    spectra = np.empty((300, 3))
    spectra[:100] = [0.09, 0.09, 0.09]  # a ball
    spectra[100:200] = [0.01, 0.25, 0.25]  # a disc
    spectra[200:] = [0.04, 0.04, 0.36 + 1e-9]  # a needle, nearly a double eigenvalue
    S = R @ (spectra[:, :, None] * np.swapaxes(R, 1, 2))
    lam = batched.symmetric_eigenvalues_3(S)
    assert np.all(np.isfinite(lam))
    assert np.all(np.abs(lam - np.linalg.eigvalsh(S)) <= 3e-8 * np.abs(S).max(axis=(1, 2))[:, None])
    exact = batched.symmetric_eigenvalues_3(np.tile(0.3 * np.eye(3), (4, 1, 1)))  # p = 0 exactly
    np.testing.assert_allclose(exact, 0.3, rtol=0, atol=1e-15)
