"""Constraints (3)–(6) of MATH §3 as smooth inequalities ``c(z, w) ≤ 0``, batched over many points.

These are the functions the constrained method (MATH §6, :mod:`.ilqr`) linearises:
values and gradients with respect to the state ``(q, X)`` (through ``Q = X Xᵀ``)
and the controls, evaluated for whole stacks of points at once so that one numpy
call serves every step of a trajectory.

Scalings: every constraint is written in length units near its boundary, so that
one tolerance means the same thing for all of them:

- controls: ``(‖u‖² − μ²) / (2μ)`` (equals ``‖u‖ − μ`` to first order at the bound),
- size: ``(λ(Q) − r²) / (2r)`` per eigenvalue (``σ(X) − r`` to first order),
- clearance: ``δ − sd``, with the exact signed distance of MATH §3.

The state vector is ``z = (q, vec X)`` with ``vec`` stacking columns (MATH §2),
:func:`to_vector` and :func:`from_vector` convert.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .batched import det, inverse, largest_eigenvalue, matvec, outer_products
from .ellipsoid import STALLED_STEP, ascend_circle
from .validation import FloatArray

BoolArray = NDArray[np.bool_]

__all__ = [
    "eigen_constraints",
    "from_vector",
    "norm_constraint",
    "obstacle_constraint",
    "signed_distance_batch",
    "signed_distance_hessian",
    "support_curvature",
    "to_vector",
]


def to_vector(q: FloatArray, X: FloatArray) -> FloatArray:
    """``z = (q, vec X)`` for stacks: ``q (..., n)``, ``X (..., n, k)`` → ``(..., n + n k)``.

    ``vec`` stacks columns, so ``vec(A X) = (I ⊗ A) vec X`` (MATH §2).
    """
    lead = X.shape[:-2]
    return np.concatenate([q, np.swapaxes(X, -1, -2).reshape(*lead, -1)], axis=-1)


def from_vector(z: FloatArray, n: int, k: int | None = None) -> tuple[FloatArray, FloatArray]:
    """Inverse of :func:`to_vector`: ``(q (..., n), X (..., n, k))``; ``k`` defaults to ``n``."""
    k = n if k is None else k
    lead = z.shape[:-1]
    q = z[..., :n]
    X = np.swapaxes(z[..., n : n + n * k].reshape(*lead, k, n), -1, -2)
    return q, X


def _support_terms(
    l: FloatArray, d: FloatArray, Q: FloatArray, Qb: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """``f(l) = ⟨l, d⟩ − sqrt(lᵀQl) − sqrt(lᵀQ_b l)`` and its pieces; ``l`` may carry a leading axis."""
    Ql = matvec(Q, l)
    Qbl = matvec(Qb, l)
    s1 = np.sqrt(np.maximum(np.einsum("...i,...i->...", l, Ql), 1e-300))
    s2 = np.sqrt(np.maximum(np.einsum("...i,...i->...", l, Qbl), 1e-300))
    f = np.einsum("...i,...i->...", l, d) - s1 - s2
    return f, Ql, Qbl, s1, s2, d - Ql / s1[..., None] - Qbl / s2[..., None]


def _sample_directions(n: int) -> FloatArray:
    """Fixed unit directions that cover the sphere coarsely (starting points for the overlap case)."""
    if n == 2:
        angles = np.linspace(0.0, 2.0 * np.pi, 24, endpoint=False)
        return np.stack([np.cos(angles), np.sin(angles)], axis=1)
    grid = np.array(np.meshgrid(*([[-1.0, 0.0, 1.0]] * min(n, 3)), indexing="ij")).reshape(min(n, 3), -1).T
    grid = grid[np.any(grid != 0.0, axis=1)]
    points = np.zeros((grid.shape[0], n))
    points[:, : grid.shape[1]] = grid
    points = np.concatenate([points, np.eye(n), -np.eye(n)])
    return np.asarray(points / np.linalg.norm(points, axis=1)[:, None])


def signed_distance_batch(
    d: FloatArray,
    Q: FloatArray,
    Qb: FloatArray,
    l0: FloatArray | None = None,
    *,
    max_iter: int = 60,
    tol: float = 1e-13,
) -> tuple[FloatArray, FloatArray]:
    """Signed distances ``sd(E(q, Q), E(q_b, Q_b))`` for a stack of pairs (MATH §3).

    ``sd = max_{‖l‖=1} ⟨l, d⟩ − sqrt(lᵀ Q l) − sqrt(lᵀ Q_b l)`` with ``d = q − q_b``:
    the signed distance from ``d`` to the boundary of the Minkowski sum
    ``E(0, Q) ⊕ E(0, Q_b)``. Solved by Newton's method on the unit sphere: the
    Riemannian Hessian ``∇²f − f (I − l lᵀ)`` is negative definite on the tangent space
    whenever ``sd > 0``, where every local maximum is the global one, so the iteration
    converges quadratically to the exact value. In the overlapping case (``sd < 0``) a
    shift that makes that Hessian negative definite (eigenvalue clipping in 2-D, where it is
    a number) and backtracking keep it an ascent method;
    the maximum found there is a local one at worst, which under-estimates ``sd`` (the
    safe side).

    Parameters
    ----------
    d : ndarray, shape (K, n)
        ``q − q_b``.
    Q, Qb : ndarray, shape (K, n, n)
        Configuration matrices of the container and the obstacle.
    l0 : ndarray, shape (K, n), optional
        Starting directions (e.g. the maximisers of a nearby problem). With ``l0`` the
        start is the better of ``l0`` and ``d / ‖d‖``; without, the best of ``d / ‖d‖``,
        the axes of ``Q + Q_b`` and a coarse cover of the sphere.

    Returns
    -------
    sd : ndarray, shape (K,)
    l : ndarray, shape (K, n)
        The maximisers ``l*`` (unit vectors): ``∂sd/∂q = l*``.
    """
    K, n = d.shape
    if K == 0:
        return np.zeros(0), np.zeros((0, n))
    norm_d = np.linalg.norm(d, axis=1)
    trace = np.abs(np.trace(Q, axis1=1, axis2=2)) + np.abs(np.trace(Qb, axis1=1, axis2=2))
    scale = 1.0 + norm_d + np.sqrt(trace)
    safe = norm_d > 1e-12 * scale
    fallback = np.zeros((K, n))
    fallback[:, 0] = 1.0
    along = np.where(safe[:, None], d / np.where(safe, norm_d, 1.0)[:, None], fallback)
    if l0 is not None:
        n0 = np.linalg.norm(l0, axis=1)
        ok = n0 > 0.5
        cands = np.stack([along, np.where(ok[:, None], l0 / np.where(ok, n0, 1.0)[:, None], along)])
        values = _support_terms(cands, d, Q, Qb)[0]
        l = cands[np.argmax(values, axis=0), np.arange(K)]
    else:
        _, vecs = np.linalg.eigh(Q + Qb)
        axes = np.moveaxis(vecs, 2, 0)  # (n, K, n)
        cands = np.concatenate([along[None], axes, -axes])
        values = _support_terms(cands, d, Q, Qb)[0]
        l = cands[np.argmax(values, axis=0), np.arange(K)]
        best = np.max(values, axis=0)
        # The fixed cover of the sphere, the same for every row: its quadratic forms are one
        # product of the flattened matrices with the directions' outer products.
        sample = _sample_directions(n)
        outer = (sample[:, :, None] * sample[:, None, :]).reshape(-1, n * n).T  # (n², S)
        forms_Q = np.maximum(Q.reshape(K, n * n) @ outer, 1e-300)
        forms_Qb = np.maximum(Qb.reshape(K, n * n) @ outer, 1e-300)
        sampled = d @ sample.T - np.sqrt(forms_Q) - np.sqrt(forms_Qb)  # (K, S)
        pick = np.argmax(sampled, axis=1)
        better = sampled[np.arange(K), pick] > best
        l = np.where(better[:, None], sample[pick], l)

    if n == 2:
        return ascend_circle(l, d, Q, Qb, scale, max_iter, tol)
    return _ascend_sphere(l, d, Q, Qb, scale, max_iter, tol)


#: Consecutive stalled steps (no move or no gain beyond :data:`.ellipsoid.STALLED_STEP`) after
#: which a row of :func:`_ascend_sphere` stops.
_STALLS = 3


def _columns_terms(
    l: FloatArray, d: FloatArray, QQ: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`_support_terms` with the rows as the last axis: ``l, d (n, K)``, ``QQ (2, n, n, K)``.

    ``QQ`` stacks ``Q`` and ``Q_b``. Returns ``f (K,)``, ``Y = [Ql, Q_b l] (2, n, K)``, their
    square roots ``s (2, K)`` and the Euclidean gradient ``d − Ql / s₁ − Q_b l / s₂ (n, K)``.
    """
    Y = QQ[:, :, 0] * l[0]
    for j in range(1, l.shape[0]):
        Y += QQ[:, :, j] * l[j]
    s = np.sqrt(np.maximum((Y * l).sum(axis=1), 1e-300))
    f = (l * d).sum(axis=0) - s[0] - s[1]
    return f, Y, s, d - (Y / s[:, None]).sum(axis=0)


def _solve_columns(H: FloatArray, g: FloatArray) -> FloatArray:
    """``H_k⁻¹ g_k`` for ``H (n, n, K)``, ``g (n, K)`` (rows last); by cofactors for ``n = 3``."""
    n = g.shape[0]
    if n != 3:
        out = np.linalg.solve(np.moveaxis(H, 2, 0), g.T[:, :, None])[:, :, 0].T
        return np.asarray(out, dtype=np.float64)
    adj = np.empty_like(H)
    for i in range(3):
        for j in range(3):
            # adj[j, i] = cofactor (i, j): the rows and columns other than i and j, cyclically.
            r0, r1, c0, c1 = (i + 1) % 3, (i + 2) % 3, (j + 1) % 3, (j + 2) % 3
            adj[j, i] = H[r0, c0] * H[r1, c1] - H[r0, c1] * H[r1, c0]
    determinant = H[0, 0] * adj[0, 0] + H[0, 1] * adj[1, 0] + H[0, 2] * adj[2, 0]
    x: FloatArray = (adj * g[None]).sum(axis=1) / determinant
    return x


def _largest_tangent_eigenvalue(H: FloatArray, scale: FloatArray) -> FloatArray:
    """The largest eigenvalue of ``H (n, n, K)`` on the tangent space of ``l``, where ``H l = −scale l``.

    ``f`` is homogeneous of degree one, so ``∇²f l = 0`` and ``l`` is an eigenvector of the
    Riemannian Hessian of :func:`_ascend_sphere` with the eigenvalue ``−scale``. For ``n = 3`` the
    two others have the sum ``tr H + scale`` and the product ``−det H / scale`` (closed form, no
    LAPACK call per row); for ``n > 3`` the largest of all (``−scale`` only wins when every tangent
    eigenvalue is below it, and then no shift is due).
    """
    if H.shape[0] != 3:
        return np.asarray(np.linalg.eigvalsh(np.moveaxis(H, 2, 0))[:, -1], dtype=np.float64)
    # (the view's rows [:, i, j] are H's contiguous rows H[i, j])
    determinant = det(np.moveaxis(H, 2, 0))
    half = 0.5 * (H[0, 0] + H[1, 1] + H[2, 2] + scale)
    top: FloatArray = half + np.sqrt(np.maximum(half * half + determinant / scale, 0.0))
    return top


def _ascend_sphere(
    l: FloatArray, d: FloatArray, Q: FloatArray, Qb: FloatArray, scale: FloatArray, max_iter: int, tol: float
) -> tuple[FloatArray, FloatArray]:
    """``(f, l)``: the maxima and maximisers of :func:`signed_distance_batch` for ``n ≥ 3`` from ``l``.

    Newton on the unit sphere with backtracking; rows drop out when their Riemannian gradient is
    below ``tol · scale``, their line search fails or :data:`_STALLS` accepted steps in a row
    have stalled: moved ``l`` by no more than :data:`.ellipsoid.STALLED_STEP`, or raised ``f``
    by no more than that times ``scale`` (at rounding: a container squashed to a disc or a
    segment has a Hessian so large that the gradient test sits below the rounding of the
    gradient, and such a row would run all ``max_iter`` iterations, of up to 40 halvings each).
    The arrays hold the rows along their last axis (``l (n, K)``, ``H (n, n, K)``), so that every
    operation runs along contiguous rows of length ``K`` and the sums over the ``n`` components
    add whole rows (numpy's reductions over a short last axis cost several times more). The rows
    still running are kept as their own compact arrays between iterations. ``f`` is the value at
    the returned ``l``, from the evaluation that accepted it.
    """
    K, n = d.shape
    eye = np.eye(n)[:, :, None]
    l_all = np.ascontiguousarray(l.T)  # (n, K)
    f_all = np.empty(K)
    QQ = np.empty((2, n, n, K))
    QQ[0] = np.moveaxis(Q, 0, 2)
    QQ[1] = np.moveaxis(Qb, 0, 2)
    active = np.arange(K)
    la, da, QQa, sa = l_all.copy(), np.ascontiguousarray(d.T), QQ, scale
    stalls = np.zeros(K, dtype=int)  # consecutive stalled steps of each row
    # The terms at ``la``: those of the accepted trial points of the last line search.
    pieces = _columns_terms(la, da, QQa)
    f_all[:] = pieces[0]
    for _ in range(max_iter):
        f, Y, s, grad = pieces
        g_r = grad - f * la
        keep = ~(np.sqrt((g_r * g_r).sum(axis=0)) <= tol * sa)  # (NaN rows run on, as before)
        if not keep.all():
            if not keep.any():
                break
            active, la, da, QQa, sa = active[keep], la[:, keep], da[:, keep], QQa[..., keep], sa[keep]
            f, Y, s, g_r = f[keep], Y[..., keep], s[:, keep], g_r[:, keep]
            stalls = stalls[keep]
        # ∇²f = Σ (Y Yᵀ / s³ − Q / s) over the two matrices; the Riemannian Hessian on the tangent
        # space, with −scale along l so that H is invertible.
        Z = Y * (s**-1.5)[:, None]
        hess = (Z[:, :, None] * Z[:, None, :]).sum(axis=0)
        hess -= (QQa / s[:, None, None]).sum(axis=0)
        outer_l = la[:, None] * la[None, :]
        H = hess - f * (eye - outer_l) - outer_l * sa
        inside = f < 0.0
        if np.any(inside):
            # Overlap: the exact Hessian may be indefinite; shift its tangent block below zero.
            Hi, li, si = H[..., inside], la[:, inside], sa[inside]
            shift = np.maximum(_largest_tangent_eigenvalue(Hi, si) + 1e-8 * si, 0.0)
            H[..., inside] = Hi - shift * (eye - li[:, None] * li[None, :])
        step = -_solve_columns(H, g_r)
        step -= (step * la).sum(axis=0) * la
        snorm = np.sqrt((step * step).sum(axis=0))
        step *= np.minimum(1.0, 0.5 / np.maximum(snorm, 1e-300))
        t = np.ones(active.size)
        accepted = np.zeros(active.size, dtype=bool)
        new_l = la
        new_pieces: tuple[FloatArray, ...] | None = None
        for _ in range(40):
            trial = la + t * step
            trial /= np.sqrt((trial * trial).sum(axis=0))
            trial_pieces = _columns_terms(trial, da, QQa)
            good = ~accepted & (trial_pieces[0] >= f - 1e-15 * sa)
            if new_pieces is None:
                if good.all():  # every row took its step at once (the usual case)
                    new_l, new_pieces, accepted = trial, trial_pieces, good
                    break
                new_l = la.copy()
                new_pieces = tuple(np.empty_like(x) for x in trial_pieces)
            new_l[:, good] = trial[:, good]
            for kept, tried in zip(new_pieces, trial_pieces, strict=True):
                kept[..., good] = tried[..., good]
            accepted |= good
            if accepted.all():
                break
            t = np.where(accepted, t, 0.5 * t)
        assert new_pieces is not None
        l_all[:, active] = new_l
        # (rows that took no step keep their values: they stop anyway)
        new_f = new_pieces[0] if accepted.all() else np.where(accepted, new_pieces[0], f)
        f_all[active] = new_f
        # No move, or no gain beyond rounding: a stalled step (a converging row takes one or two).
        stalled = np.abs(new_l - la).max(axis=0) <= STALLED_STEP
        stalled |= new_f - f <= STALLED_STEP * sa
        stalls = np.where(stalled, stalls + 1, 0)
        going = accepted & (stalls < _STALLS)
        la, pieces = new_l, new_pieces  # type: ignore[assignment]
        if not going.all():
            if not going.any():
                break
            active, la, da, QQa, sa, stalls = (
                active[going],
                la[:, going],
                da[:, going],
                QQa[..., going],
                sa[going],
                stalls[going],
            )
            pieces = tuple(x[..., going] for x in pieces)  # type: ignore[assignment]
    return f_all, np.ascontiguousarray(l_all.T)


def obstacle_constraint(
    q: FloatArray,
    X: FloatArray,
    q_b: FloatArray,
    Q_b: FloatArray,
    delta: float,
    l0: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Clearance constraint (6) ``c = δ − sd(E(q, XXᵀ), E(q_b, Q_b)) ≤ 0`` and its gradients.

    Envelope theorem (MATH §3): ``∂sd/∂q = l*``, ``∂sd/∂X = −l* l*ᵀ X / sqrt(l*ᵀ Q l*)``.

    Parameters
    ----------
    q : ndarray, shape (K, n)
    X : ndarray, shape (K, n, n)
    q_b : ndarray, shape (K, n)
    Q_b : ndarray, shape (K, n, n)
    delta : float
    l0 : ndarray, shape (K, n), optional
        Starting directions for the signed distance.

    Returns
    -------
    c : ndarray, shape (K,)
    grad_q : ndarray, shape (K, n)
    grad_X : ndarray, shape (K, n, n)
    l : ndarray, shape (K, n)
        The maximising directions ``l*``.
    """
    Q = outer_products(X)
    sd, l = signed_distance_batch(q - q_b, Q, Q_b, l0)
    root = np.sqrt(np.einsum("ki,ki->k", l, np.einsum("kij,kj->ki", Q, l)))
    lX = np.einsum("ki,kij->kj", l, X)
    grad_X = np.einsum("ki,kj->kij", l, lX) / root[:, None, None]
    return delta - sd, -l, grad_X, l


def norm_constraint(v: FloatArray, bound: float) -> tuple[FloatArray, FloatArray]:
    """Control bound (3) as ``c = (‖v‖² − b²) / (2b) ≤ 0`` for a stack ``v (K, ...)``; gradient ``v / b``.

    For ``U`` the norm is the Frobenius norm over the trailing axes.
    """
    flat = v.reshape(v.shape[0], -1)
    c = (np.einsum("ki,ki->k", flat, flat) - bound**2) / (2.0 * bound)
    return c, v / bound


def eigen_constraints(X: FloatArray, radius: float, upper: bool) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Size bounds (4)/(5) per eigenvalue of ``Q = X Xᵀ``: ``±(λ_i(Q) − r²) / (2r) ≤ 0``.

    ``upper=True`` gives (4) ``λ_i ≤ r_max²``; ``upper=False`` gives (5) ``λ_i ≥ r_min²``.
    With ``v_i`` the unit eigenvectors, ``∂λ_i/∂X = 2 v_i v_iᵀ X`` (for simple eigenvalues).

    Returns
    -------
    c : ndarray, shape (K, n)
    grad_X : ndarray, shape (K, n, n, n)
        ``grad_X[k, i]`` is the gradient of ``c[k, i]`` with respect to ``X_k``.
    V : ndarray, shape (K, n, n)
        Eigenvectors as columns.
    """
    lam, V = np.linalg.eigh(outer_products(X))
    sign = 1.0 if upper else -1.0
    c = sign * (lam - radius**2) / (2.0 * radius)
    vX = np.einsum("kai,kab->kib", V, X)  # row i: v_iᵀ X
    grad = sign * np.einsum("kai,kib->kiab", V, vX) / radius
    return c, grad, V


def signed_distance_hessian(
    d: FloatArray, X: FloatArray, Qb: FloatArray, l: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """Hessian of ``sd(E(q, XXᵀ), E(q_b, Q_b))`` in ``z = (q, vec X)`` at the maximisers ``l`` (MATH §3).

    With ``f(l; θ) = ⟨l, d⟩ − ‖Xᵀl‖ − sqrt(lᵀ Q_b l)`` and ``θ = (q, vec X)``, the envelope and
    implicit function theorems give ``∇²sd = ∇²_θθ f − Bᵀ H⁺ B``: ``∇²_θθ f = −∇²_X ‖Xᵀl‖`` (only
    in ``X``), ``H = P (∇²_ll f − f I) P`` the Hessian of ``f`` on the sphere (``P = I − llᵀ``,
    negative definite on the tangent space at a strict maximum) and ``B = P ∂(∇_l f)/∂θ``. The
    second term is positive semidefinite (``sd`` is convex in ``q``); it is the curvature of the
    obstacle's boundary as the container slides along it.

    Parameters
    ----------
    d : ndarray, shape (K, n)
        ``q − q_b``.
    X : ndarray, shape (K, n, n)
    Qb : ndarray, shape (K, n, n)
    l : ndarray, shape (K, n)
        The maximisers (unit vectors), from :func:`signed_distance_batch`.

    Returns
    -------
    hessian : ndarray, shape (K, n + n², n + n²)
        ``vec`` in column order, as :func:`to_vector`.
    strict : ndarray of bool, shape (K,)
        Where ``H`` is negative definite on the tangent space (a strict maximum). Elsewhere
        (deep overlaps, ties) only ``∇²_θθ f`` is returned.
    """
    if d.shape[1] == 2:
        return _signed_distance_hessian_2d(d, X, Qb, l)
    return _signed_distance_hessian_nd(d, X, Qb, l)


def _signed_distance_hessian_nd(
    d: FloatArray, X: FloatArray, Qb: FloatArray, l: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """:func:`signed_distance_hessian` in any dimension (the tangent space's Hessian inverted)."""
    K, n = d.shape
    nz = n + n * n
    eye = np.eye(n)
    y = matvec(np.swapaxes(X, 1, 2), l)  # Xᵀ l
    r = np.maximum(np.sqrt(np.sum(y * y, axis=1)), 1e-300)
    Ql = matvec(X, y)  # Q l
    Qbl = matvec(Qb, l)
    s2 = np.sqrt(np.maximum(np.sum(l * Qbl, axis=1), 1e-300))
    f = np.sum(l * d, axis=1) - r - s2
    Q = outer_products(X)
    hess_ll = (
        Ql[:, :, None] * Ql[:, None, :] / (r**3)[:, None, None]
        - Q / r[:, None, None]
        + Qbl[:, :, None] * Qbl[:, None, :] / (s2**3)[:, None, None]
        - Qb / s2[:, None, None]
    )
    P = eye - l[:, :, None] * l[:, None, :]
    H = P @ (hess_ll - f[:, None, None] * eye) @ P
    scale = (
        1.0
        + np.linalg.norm(d, axis=1)
        + np.sqrt(np.abs(np.trace(Q, axis1=1, axis2=2)) + np.abs(np.trace(Qb, axis1=1, axis2=2)))
    )
    H_full = H - (scale[:, None, None] * l[:, :, None] * l[:, None, :])
    top = largest_eigenvalue(H_full)
    strict = top < -1e-9 * scale
    # ∂(∇_l f)_i / ∂X_ab = −([δ_ia y_b + X_ib l_a] / r − (Q l)_i l_a y_b / r³), in vec order (b major).
    J = np.zeros((K, n, nz))
    J[:, :, :n] = eye
    JX = (
        -(eye[None, :, :, None] * y[:, None, None, :] + X[:, :, None, :] * l[:, None, :, None])
        / r[:, None, None, None]
        + (Ql[:, :, None, None] * l[:, None, :, None] * y[:, None, None, :]) / (r**3)[:, None, None, None]
    )  # (K, i, a, b)
    J[:, :, n:] = np.swapaxes(JX, 2, 3).reshape(K, n, n * n)
    B = P @ J
    hessian = np.zeros((K, nz, nz))
    hessian[:, n:, n:] = -support_curvature(l, X)
    if np.any(strict):
        M = inverse(H_full[strict])
        Bs = B[strict]
        hessian[strict] -= np.swapaxes(Bs, 1, 2) @ M @ Bs
    return hessian, strict


def _signed_distance_hessian_2d(
    d: FloatArray, X: FloatArray, Qb: FloatArray, l: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """:func:`signed_distance_hessian` in 2-D, where the tangent space is the line of ``t = l⊥``.

    There ``P = t tᵀ``, so ``H = h t tᵀ`` with ``h = tᵀ(∇²_ll f)t − f``, the maximum is strict
    where ``h < −1e-9 scale`` (``H_full``'s other eigenvalue is ``−scale``), and
    ``Bᵀ H_full⁻¹ B = bbᵀ / h`` with ``b = Jᵀ t``: ``t`` in ``q`` and, in ``X``,
    ``−(t_a y_b + l_a (Xᵀt)_b) / r + (tᵀQl) l_a y_b / r³``. :func:`support_curvature` is rank one
    too, ``vvᵀ / ‖y‖`` with ``v = ŷ⊥ ⊗ l``. So the Hessian is two outer products, formed from the
    components as flat arrays (no inverse, no eigenvalue, no reductions over short axes).
    """
    K = d.shape[0]
    l0, l1 = l[:, 0], l[:, 1]
    X00, X01, X10, X11 = X[:, 0, 0], X[:, 0, 1], X[:, 1, 0], X[:, 1, 1]
    y0, y1 = X00 * l0 + X10 * l1, X01 * l0 + X11 * l1  # Xᵀ l
    u0, u1 = X10 * l0 - X00 * l1, X11 * l0 - X01 * l1  # Xᵀ t, t = (−l1, l0)
    length = np.sqrt(y0 * y0 + y1 * y1)  # ‖Xᵀl‖
    r = np.maximum(length, 1e-300)
    tQl = u0 * y0 + u1 * y1
    Qbl0, Qbl1 = Qb[:, 0, 0] * l0 + Qb[:, 0, 1] * l1, Qb[:, 1, 0] * l0 + Qb[:, 1, 1] * l1
    s2 = np.sqrt(np.maximum(l0 * Qbl0 + l1 * Qbl1, 1e-300))
    tQbl = l0 * Qbl1 - l1 * Qbl0
    tQbt = Qb[:, 0, 0] * l1 * l1 - (Qb[:, 0, 1] + Qb[:, 1, 0]) * l0 * l1 + Qb[:, 1, 1] * l0 * l0
    f = l0 * d[:, 0] + l1 * d[:, 1] - r - s2
    h = tQl * tQl / r**3 - (u0 * u0 + u1 * u1) / r + tQbl * tQbl / s2**3 - tQbt / s2 - f
    trace = np.abs(X00 * X00 + X01 * X01 + X10 * X10 + X11 * X11) + np.abs(Qb[:, 0, 0] + Qb[:, 1, 1])
    scale = 1.0 + np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + np.sqrt(trace)
    strict = h < -1e-9 * scale
    # ∇²_θθ f = −vvᵀ / ‖y‖ in X, v_(j, i) = ŷ⊥_j l_i at vec position 2 + 2 j + i (as support_curvature)
    norm = np.maximum(length, 1e-12)
    root = np.sqrt(norm)
    p0, p1 = -y1 / norm, y0 / norm  # ŷ⊥
    v = np.zeros((K, 6))
    v[:, 2], v[:, 3], v[:, 4], v[:, 5] = p0 * l0 / root, p0 * l1 / root, p1 * l0 / root, p1 * l1 / root
    hessian = -v[:, :, None] * v[:, None, :]
    # − bbᵀ / h where the maximum is strict (h < 0: positive semidefinite)
    c = tQl / r**3
    b = np.empty((K, 6))
    b[:, 0], b[:, 1] = -l1, l0
    b[:, 2] = c * l0 * y0 - (-l1 * y0 + l0 * u0) / r
    b[:, 3] = c * l1 * y0 - (l0 * y0 + l1 * u0) / r
    b[:, 4] = c * l0 * y1 - (-l1 * y1 + l0 * u1) / r
    b[:, 5] = c * l1 * y1 - (l0 * y1 + l1 * u1) / r
    weight = np.zeros(K)
    np.divide(-1.0, h, out=weight, where=strict)
    b *= np.sqrt(np.abs(weight))[:, None]
    hessian += b[:, :, None] * b[:, None, :]
    return hessian, strict


def support_curvature(l: FloatArray, X: FloatArray) -> FloatArray:
    """``∇²_X ‖Xᵀ l‖ = (I − ŷŷᵀ) ⊗ l lᵀ / ‖y‖`` (``y = Xᵀ l``) in ``vec`` order, PSD, ``(K, n², n²)``.

    The support term ``sqrt(lᵀ X Xᵀ l) = ‖Xᵀ l‖`` is convex in ``X``; this is the part of the
    Hessians of (4) and (6) that a Gauss–Newton model keeps.
    """
    K, n = l.shape
    y = matvec(np.swapaxes(X, 1, 2), l)
    norm = np.maximum(np.sqrt(np.sum(y * y, axis=1)), 1e-12)
    yh = y / norm[:, None]
    Aj = np.eye(n)[None] - yh[:, :, None] * yh[:, None, :]
    Bi = l[:, :, None] * l[:, None, :] / norm[:, None, None]
    out = Aj[:, :, None, :, None] * Bi[:, None, :, None, :]  # (k, j, i, l, m) = A_jl B_im
    return np.asarray(out.reshape(K, n * n, n * n), dtype=np.float64)
