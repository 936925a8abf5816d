"""Products of stacks of tiny matrices, written as loops over their few entries.

The constrained method evaluates its constraints at hundreds of check points at once, on
``(K, n, n)`` stacks with ``n`` = 2 or 3. For such shapes numpy's batched kernels (``matmul``,
``einsum``, ``linalg.det``) spend 0.1–1 µs on every matrix, while a loop over the ``n²`` entries,
each entry one vector operation over all ``K`` matrices, costs a tenth of that. Above
:data:`LOOP_MAX` the loops grow as ``n³`` and these functions hand over to numpy.

The results equal numpy's to rounding (the sums run in the same order, without BLAS blocking).
"""

from __future__ import annotations

import numpy as np

from .validation import FloatArray

__all__ = [
    "LOOP_MAX",
    "affine_sweep",
    "apply",
    "det",
    "gram",
    "inverse",
    "largest_eigenvalue",
    "matvec",
    "outer_products",
    "prefix_compose",
    "symmetric_eigenvalues_3",
]

#: The largest ``n`` written as loops.
LOOP_MAX = 4


def outer_products(X: FloatArray) -> FloatArray:
    """``X Xᵀ`` for a stack ``X (K, n, k)``: ``(K, n, n)``, symmetric to the last bit."""
    K, n, k = X.shape
    if n > LOOP_MAX or k > LOOP_MAX:
        out: FloatArray = X @ np.swapaxes(X, 1, 2)
        return out
    out = np.empty((K, n, n))
    for i in range(n):
        for j in range(i, n):
            acc = X[:, i, 0] * X[:, j, 0]
            for c in range(1, k):
                acc += X[:, i, c] * X[:, j, c]
            out[:, i, j] = acc
            if j != i:
                out[:, j, i] = acc
    return out


def gram(X: FloatArray) -> FloatArray:
    """``Xᵀ X`` for a stack ``X (K, n, k)``: ``(K, k, k)``, symmetric to the last bit."""
    return outer_products(np.swapaxes(X, 1, 2))


def det(X: FloatArray) -> FloatArray:
    """Determinants of a stack of square ``X (K, n, n)``; closed forms for ``n ≤ 3``."""
    n = X.shape[-1]
    if n == 1:
        return np.array(X[:, 0, 0], dtype=np.float64)
    if n == 2:
        return np.asarray(X[:, 0, 0] * X[:, 1, 1] - X[:, 0, 1] * X[:, 1, 0], dtype=np.float64)
    if n == 3:
        a, b, c = X[:, 0, 0], X[:, 0, 1], X[:, 0, 2]
        d, e, f = X[:, 1, 0], X[:, 1, 1], X[:, 1, 2]
        g, h, i = X[:, 2, 0], X[:, 2, 1], X[:, 2, 2]
        return np.asarray(a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g), dtype=np.float64)
    return np.asarray(np.linalg.det(X), dtype=np.float64)


def apply(A: FloatArray, X: FloatArray) -> FloatArray:
    """``A X_k`` for one matrix ``A (..., r, n)`` and every ``X_k`` of a stack ``X (K, n, c)``.

    Returns ``(K, ..., r, c)``: one BLAS product of ``A`` with the stack laid side by side.
    """
    out: FloatArray = np.moveaxis(np.tensordot(A, X, axes=([-1], [1])), -2, 0)
    return out


def matvec(M: FloatArray, v: FloatArray) -> FloatArray:
    """``M_k v_k`` for ``M (K, n, n)`` and ``v (..., K, n)`` (leading axes broadcast): ``(..., K, n)``."""
    n = M.shape[-1]
    if n > LOOP_MAX:
        out: FloatArray = (M @ v[..., None])[..., 0]
        return out
    out = np.empty(np.broadcast_shapes(v.shape, M.shape[:-1]))
    for i in range(n):
        acc = M[:, i, 0] * v[..., 0]
        for j in range(1, n):
            acc += M[:, i, j] * v[..., j]
        out[..., i] = acc
    return out


def inverse(X: FloatArray) -> FloatArray:
    """Inverses of a stack of square ``X (K, n, n)``; by cofactors for ``n ≤ 3``.

    For well-conditioned matrices (the uses here: definite Hessians on a sphere's tangent space);
    cofactors lose about as much to rounding as LU does, not better.
    """
    n = X.shape[-1]
    if n > 3:
        return np.asarray(np.linalg.inv(X), dtype=np.float64)
    out = np.empty_like(X, dtype=np.float64)
    if n == 1:
        out[:, 0, 0] = 1.0 / X[:, 0, 0]
        return out
    if n == 2:
        out[:, 0, 0], out[:, 1, 1] = X[:, 1, 1], X[:, 0, 0]
        out[:, 0, 1], out[:, 1, 0] = -X[:, 0, 1], -X[:, 1, 0]
    else:
        for i in range(3):
            for j in range(3):
                # adj[j, i] = cofactor (i, j): the rows and columns other than i and j, cyclically.
                r0, r1 = (i + 1) % 3, (i + 2) % 3
                c0, c1 = (j + 1) % 3, (j + 2) % 3
                out[:, j, i] = X[:, r0, c0] * X[:, r1, c1] - X[:, r0, c1] * X[:, r1, c0]
    out /= det(X)[:, None, None]
    return out


def largest_eigenvalue(S: FloatArray) -> FloatArray:
    """The largest eigenvalue of each symmetric ``S (K, n, n)``; in closed form for ``n ≤ 2``."""
    n = S.shape[-1]
    if n == 1:
        return np.array(S[:, 0, 0], dtype=np.float64)
    if n == 2:
        half = 0.5 * (S[:, 0, 0] - S[:, 1, 1])
        b = 0.5 * (S[:, 0, 1] + S[:, 1, 0])
        return np.asarray(0.5 * (S[:, 0, 0] + S[:, 1, 1]) + np.hypot(half, b), dtype=np.float64)
    return np.asarray(np.linalg.eigvalsh(S)[:, -1], dtype=np.float64)


def symmetric_eigenvalues_3(S: FloatArray) -> FloatArray:
    """Eigenvalues (ascending) of each symmetric ``S (K, 3, 3)``, in closed form (trigonometric).

    From the characteristic polynomial of ``(S − q I) / p`` (``q`` the mean eigenvalue, ``p`` their
    spread), so a few vector operations over the stack instead of one LAPACK call per matrix.
    Exact to rounding for separated eigenvalues; next to a double one the ``arccos`` costs
    accuracy, up to a few ``1e-8 ‖S‖`` (the square root of the rounding), where LAPACK keeps
    ``1e-16 ‖S‖``: a screen, for sorting out matrices whose eigenvalues are far from a bound.
    """
    a, b, c = S[:, 0, 0], S[:, 1, 1], S[:, 2, 2]
    d = 0.5 * (S[:, 0, 1] + S[:, 1, 0])
    e = 0.5 * (S[:, 1, 2] + S[:, 2, 1])
    f = 0.5 * (S[:, 0, 2] + S[:, 2, 0])
    q = (a + b + c) / 3.0
    aa, bb, cc = a - q, b - q, c - q
    p = np.sqrt((aa * aa + bb * bb + cc * cc + 2.0 * (d * d + e * e + f * f)) / 6.0)
    det_shifted = aa * (bb * cc - e * e) - d * (d * cc - e * f) + f * (d * e - bb * f)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(p > 0.0, det_shifted / (2.0 * p * p * p), 0.0)
    phi = np.arccos(np.clip(r, -1.0, 1.0)) / 3.0
    out = np.empty((S.shape[0], 3))
    out[:, 2] = q + 2.0 * p * np.cos(phi)
    out[:, 0] = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    out[:, 1] = 3.0 * q - out[:, 0] - out[:, 2]
    return out


def prefix_compose(M: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """For ``f_k(x) = M_k x + b_k`` the compositions ``f_k ∘ … ∘ f_0`` of every ``k`` (Hillis–Steele).

    ``M (N, ..., n, n)``, ``b (N, ..., n, c)``; ``⌈log₂ N⌉`` batched products instead of ``N``.
    """
    N, n = M.shape[0], M.shape[-1]
    cur = np.concatenate([M, b], axis=-1)
    nxt = np.empty_like(cur)
    d = 1
    while d < N:
        np.matmul(cur[d:, ..., :n], cur[: N - d], out=nxt[d:])
        nxt[d:, ..., n:] += cur[d:, ..., n:]
        nxt[:d] = cur[:d]
        cur, nxt = nxt, cur
        d *= 2
    return cur[..., :n], cur[..., n:]


#: :func:`affine_sweep` keeps its scan when every step holds to this, relative to the step's terms.
SWEEP_RTOL = 1e-13


def affine_sweep(F: FloatArray, e: FloatArray, x0: FloatArray, *, scan: bool = True) -> FloatArray:
    """``x_0 = x0``, ``x_{k+1} = F_k x_k + e_k`` for ``F (N, n, n)``, ``e (N, n)``: ``x (N + 1, n)``.

    Also for ``c`` columns at once: ``e (N, n, c)``, ``x0 (n, c)``, ``x (N + 1, n, c)``.
    By :func:`prefix_compose`, kept if every step holds to :data:`SWEEP_RTOL` relative to its
    own terms (``max(1, ‖x_k‖∞, ‖x_{k+1}‖∞, ‖e_k‖∞)``, each column's max-norm taken over
    the column's rows); else (a loop so unstable, or so transiently growing, that the products'
    rounding shows) the plain loop, one step after the other. ``scan=False``: the plain loop
    at once (for many columns, whose scan products cost more than the loop's ``N`` small ones).
    """
    columns = e.ndim == 3
    E = e if columns else e[:, :, None]
    N = E.shape[0]
    x = np.empty((N + 1, *E.shape[1:]))
    x[0] = x0 if columns else np.asarray(x0)[:, None]
    if scan:
        with np.errstate(all="ignore"):
            Ms, bs = prefix_compose(F, E)
            np.matmul(Ms, x[0], out=x[1:])
            x[1:] += bs
            residual = np.abs(x[1:] - np.matmul(F, x[:-1]) - E).max(axis=1)
            size = np.abs(x).max(axis=1)
            scale = np.maximum(np.maximum(size[:-1], size[1:]), np.maximum(np.abs(E).max(axis=1), 1.0))
            if bool(np.all(residual <= SWEEP_RTOL * scale)):  # (False for NaN: the loop then says it)
                return x if columns else x[:, :, 0]
    for k in range(N):
        np.matmul(F[k], x[k], out=x[k + 1])
        x[k + 1] += E[k]
    return x if columns else x[:, :, 0]
