"""Ellipsoids ``E(c, Q) = {x : (x − c)ᵀ Q⁻¹ (x − c) ≤ 1}`` and their shape factors (MATH §1, §3).

Conventions: ``Q`` is the configuration matrix (symmetric positive definite),
``X`` a shape factor with ``Q = X Xᵀ`` and ``det X > 0``, and the polar form
``X = Q^{1/2} W`` with ``W`` a rotation (the attitude).

The signed distance of MATH §3,

    sd = max over ‖l‖ = 1 of  f(l) = ⟨l, c1 − c2⟩ − sqrt(lᵀ Q1 l) − sqrt(lᵀ Q2 l),

is the signed distance from ``d = c1 − c2`` to the Minkowski sum ``K`` of the two
centred ellipsoids: the Euclidean distance between the sets when they are disjoint,
minus the penetration depth when they overlap. It is computed by a safeguarded
Riemannian Newton ascent of ``f`` on the unit sphere (plain floats in ``θ`` in 2-D and on a
tangent basis in 3-D, numpy with a bordered system in higher dimensions and for batches):

* ``f`` is positively 1-homogeneous, so ``⟨l, ∇f(l)⟩ = f(l)`` and the Riemannian
  Hessian on the sphere is ``P ∇²f P − f(l) P`` (``P = I − l lᵀ``). ``∇²f ≼ 0``
  (``f`` is concave on Rⁿ) and ``P ∇²f P ≺ 0`` on the tangent space, so wherever
  ``f > 0`` the Hessian is negative definite. A stationary point with ``f > 0`` is
  therefore a local maximum on the sphere, hence a local (so global) maximum of the
  concave ``f`` over the unit ball: **in the disjoint case the maximiser is unique and
  Newton from any start with ``f > 0`` finds it**.
* When the local ascent ends with ``f ≤ 0`` the sets touch or overlap, and ``−f`` is
  minimised over the sphere, which can have several local optima. Then ``f`` is
  evaluated on a fixed dense set of directions (2-D: 128 angles; 3-D: 400 Fibonacci
  points; n-D: ``±eᵢ`` and seeded quasi-uniform points), and the ascent is restarted
  from every discrete local maximum of the grid (the best four in n ≥ 3, the best three
  per row in the batched variant), from ``d/‖d‖`` and the warm start; the best wins. Because every ascent
  is monotone and starts from the best grid point among others, the result is at
  least the grid maximum, which is within ``M ρ² / 2`` of ``sd`` (``ρ`` the covering
  radius of the grid, ``M`` a bound on the Riemannian Hessian); in practice the basin
  of the global maximiser is always found and the result is exact to rounding
  (``tests/core/test_ellipsoid.py`` compares with brute force).

Precision: the ascent stops when the tangential gradient ``‖P ∇f(l)‖`` is at most
:data:`SD_GRADIENT_RTOL` ``· (‖d‖ + sqrt(tr Q1) + sqrt(tr Q2))``, so the direction is
optimal to about that relative accuracy and the value to its square. The value
returned is always ``f(l*)`` for a unit ``l*``, hence **never larger than the true
signed distance** (a lower bound up to rounding), which is what a safety check needs.
In the disjoint case the witnesses ``x1 = c1 − Q1 l*/sqrt(l*ᵀQ1l*)`` and
``x2 = c2 + Q2 l*/sqrt(l*ᵀQ2l*)`` lie on the two boundaries and ``‖x1 − x2‖ − value ≥ 0``
bounds the error from above.

Degenerate (positive semidefinite) configurations, such as a container flattened to a
segment, give finite values: ``lᵀQl`` is floored at 1e-300, and the value is still a
lower bound. The gradient with respect to ``Q`` is then unbounded (``sqrt`` at 0), as it
should be.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.linalg import solve_triangular

from .batched import matvec
from .errors import EllipsoidError
from .validation import FloatArray, check_shape_factor, check_spd, check_vector

__all__ = [
    "SD_GRADIENT_RTOL",
    "Ellipsoid",
    "SignedDistance",
    "SignedDistanceBatch",
    "ascend_circle",
    "ball_radii",
    "configuration_from_axes",
    "configuration_from_shape",
    "containment_ratio",
    "contains",
    "contains_point",
    "polar",
    "semi_axes",
    "shape_from_axes",
    "shape_from_configuration",
    "signed_distance",
    "signed_distance_shape_gradient",
    "signed_distances",
    "spd_sqrt",
    "support",
]

#: Stopping test of the ascent: ``‖P ∇f(l)‖ ≤ SD_GRADIENT_RTOL · (‖d‖ + sqrt(tr Q1) + sqrt(tr Q2))``.
SD_GRADIENT_RTOL = 1e-11

_MAX_ITERATIONS = 60
_MAX_STEP = 0.6  # radians per Newton step: keeps the retraction well inside a hemisphere
_ARMIJO = 1e-4
_ROUNDING = 8.0 * np.finfo(np.float64).eps
#: An ascent step on the sphere that moves the unit direction by no more than this (largest entry)
#: has stalled at rounding: :func:`_ascend_batch` stops the row at once, the solver's ascent
#: (:func:`.constraints.signed_distance_batch`) after a few such steps in a row.
STALLED_STEP = 8.0 * float(np.finfo(np.float64).eps)
_TINY = 1e-300  # floor under lᵀQl: a degenerate (positive semidefinite) Q gives finite values
_GRID_2D = 128
_GRID_3D = 400
_MULTI_STARTS = 4  # discrete local maxima refined per problem in n ≥ 3
_MULTI_STARTS_BATCH = 3  # per row in :func:`signed_distances`


def spd_sqrt(Q: FloatArray) -> FloatArray:
    """The symmetric positive definite square root ``Q^{1/2}`` of an SPD matrix."""
    eigenvalues, vectors = np.linalg.eigh(Q)
    root: FloatArray = (vectors * np.sqrt(np.maximum(eigenvalues, 0.0))) @ vectors.T
    return 0.5 * (root + root.T)


def configuration_from_shape(X: FloatArray) -> FloatArray:
    """``Q = X Xᵀ`` (MATH §1), exactly symmetric."""
    Q = X @ X.T
    return 0.5 * (Q + Q.T)


def shape_from_configuration(Q: FloatArray, W: FloatArray | None = None) -> FloatArray:
    """``X = Q^{1/2} W``; ``W`` defaults to the identity (the symmetric root)."""
    root = spd_sqrt(Q)
    return root if W is None else root @ W


def polar(X: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``(Q, W)`` with ``Q = X Xᵀ`` and the rotation ``W = Q^{-1/2} X`` (polar decomposition)."""
    Q = configuration_from_shape(X)
    U, _, Vt = np.linalg.svd(X)
    W = U @ Vt
    return Q, W


def semi_axes(Q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Semi-axis lengths (ascending) and the unit axes as columns (right-handed)."""
    eigenvalues, vectors = np.linalg.eigh(Q)
    if np.linalg.det(vectors) < 0:
        vectors[:, 0] = -vectors[:, 0]
    return np.sqrt(eigenvalues), vectors


def configuration_from_axes(radii: FloatArray, axes: FloatArray) -> FloatArray:
    """``Q = V diag(r²) Vᵀ`` from semi-axis lengths ``r`` and unit axes ``V`` (columns)."""
    Q = (axes * np.asarray(radii, dtype=np.float64) ** 2) @ axes.T
    return 0.5 * (Q + Q.T)


def ball_radii(Q: FloatArray) -> tuple[float, float]:
    """``(sqrt(λmin(Q)), sqrt(λmax(Q)))``: the largest inscribed and smallest enclosing ball radii."""
    eigenvalues = np.linalg.eigvalsh(Q)
    return float(np.sqrt(eigenvalues[0])), float(np.sqrt(eigenvalues[-1]))


def shape_from_axes(radii: FloatArray, axes: FloatArray, W: FloatArray | None = None) -> FloatArray:
    """``X = Q^{1/2} W`` with ``Q = V diag(r²) Vᵀ`` (semi-axes ``r`` along the columns of ``V``)."""
    return shape_from_configuration(configuration_from_axes(radii, axes), W)


def support(c: FloatArray, Q: FloatArray, l: FloatArray) -> float:
    """The support function ``h(l) = ⟨l, c⟩ + sqrt(lᵀ Q l)`` of ``E(c, Q)`` (MATH §1)."""
    l = np.asarray(l, dtype=np.float64)
    return float(l @ np.asarray(c, dtype=np.float64) + math.sqrt(float(l @ np.asarray(Q) @ l)))


def contains_point(c: FloatArray, Q: FloatArray, x: FloatArray, tol: float = 0.0) -> bool:
    """Whether ``x ∈ E(c, Q)``, i.e. ``(x − c)ᵀ Q⁻¹ (x − c) ≤ 1 + tol``."""
    d = np.asarray(x, dtype=np.float64) - np.asarray(c, dtype=np.float64)
    return bool(d @ np.linalg.solve(np.asarray(Q, dtype=np.float64), d) <= 1.0 + tol)


def containment_ratio(c1: FloatArray, Q1: FloatArray, c2: FloatArray, Q2: FloatArray) -> float:
    """``max over x ∈ E(c2, Q2) of (x − c1)ᵀ Q1⁻¹ (x − c1)``: ``E(c2, Q2) ⊆ E(c1, Q1)`` iff it is ``≤ 1``.

    Exact, by the S-lemma (strong duality of a quadratic over one quadratic
    constraint). In the coordinates ``z = L⁻¹(x − c1)`` with ``Q1 = L Lᵀ``, ``E1`` is
    the unit ball and ``E2 = E(b, M)``; with ``M = V diag(μ) Vᵀ`` and ``w = (Vᵀ b)²``,

        max over x ∈ E2 of ‖z‖² = min over λ > μmax of ψ(λ) = λ (1 + Σᵢ wᵢ / (λ − μᵢ)),

    and ``ψ`` is convex, so its minimiser (the root of the increasing
    ``ψ'(λ) = 1 − Σ wᵢ μᵢ / (λ − μᵢ)²`` in ``(μmax, μmax + sqrt(Σ wᵢ μᵢ)]``) is found
    by bisection to rounding. Any ``λ`` gives an upper bound, so the value returned
    never understates the ratio.
    """
    c1 = np.asarray(c1, dtype=np.float64)
    L = np.linalg.cholesky(np.asarray(Q1, dtype=np.float64))
    b = solve_triangular(L, np.asarray(c2, dtype=np.float64) - c1, lower=True)
    half = solve_triangular(L, np.asarray(Q2, dtype=np.float64), lower=True)
    M = solve_triangular(L, half.T, lower=True)
    mu, V = np.linalg.eigh(0.5 * (M + M.T))
    w = (V.T @ b) ** 2
    top = float(mu[-1])
    spread = float(np.sum(w * mu))
    if spread <= 0.0:
        return top
    lo, hi = top, top + math.sqrt(spread) * (1.0 + 1e-12) + 1e-300
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if 1.0 - float(np.sum(w * mu / (mid - mu) ** 2)) < 0.0:
            lo = mid
        else:
            hi = mid
    return float(hi * (1.0 + np.sum(w / (hi - mu))))


def contains(c1: FloatArray, Q1: FloatArray, c2: FloatArray, Q2: FloatArray, tol: float = 0.0) -> bool:
    """Whether ``E(c2, Q2) ⊆ E(c1, Q1)`` (exact, see :func:`containment_ratio`), up to ``1 + tol``."""
    return containment_ratio(c1, Q1, c2, Q2) <= 1.0 + tol


# --------------------------------------------------------------------------- signed distance (MATH §3)


@dataclass(frozen=True)
class SignedDistance:
    """The signed distance ``sd(E(c1, Q1), E(c2, Q2))`` of MATH §3 and its gradients (envelope theorem).

    Attributes
    ----------
    value : float
        ``f(l*)``: distance between the sets if ``> 0``, minus the penetration depth if ``< 0``.
    direction : ndarray, shape (n,)
        The unit maximiser ``l*`` (it points from the second ellipsoid towards the first).
    support : float
        ``sqrt(l*ᵀ Q1 l*)``.
    other_support : float
        ``sqrt(l*ᵀ Q2 l*)``.
    iterations : int
        Newton iterations spent (all starts together).

    Notes
    -----
    ``∂sd/∂c1 = l*``, ``∂sd/∂Q1 = −l* l*ᵀ / (2 sqrt(l*ᵀ Q1 l*))``, ``∂sd/∂c2 = −l*``,
    ``∂sd/∂Q2 = −l* l*ᵀ / (2 sqrt(l*ᵀ Q2 l*))``. In the disjoint case ``sd`` is smooth
    (the maximiser is unique); when the sets overlap and several directions tie, these
    are the gradients of the branch of ``l*`` (an element of the superdifferential).
    """

    value: float
    direction: FloatArray
    support: float
    other_support: float
    iterations: int = 0

    @property
    def grad_center(self) -> FloatArray:
        """``∂sd/∂c1 = l*``, shape (n,)."""
        return self.direction

    @property
    def grad_configuration(self) -> FloatArray:
        """``∂sd/∂Q1 = −l* l*ᵀ / (2 sqrt(l*ᵀ Q1 l*))``, shape (n, n)."""
        return np.outer(self.direction, self.direction) * (-0.5 / self.support)

    @property
    def grad_other_center(self) -> FloatArray:
        """``∂sd/∂c2 = −l*``, shape (n,)."""
        return -self.direction

    @property
    def grad_other_configuration(self) -> FloatArray:
        """``∂sd/∂Q2 = −l* l*ᵀ / (2 sqrt(l*ᵀ Q2 l*))``, shape (n, n)."""
        return np.outer(self.direction, self.direction) * (-0.5 / self.other_support)


def signed_distance_shape_gradient(
    result: SignedDistance, X: FloatArray, *, other: bool = False
) -> FloatArray:
    """``∂sd/∂X = −l* l*ᵀ X / sqrt(l*ᵀ Q l*)`` through ``Q = X Xᵀ`` (MATH §3).

    Parameters
    ----------
    result : SignedDistance
        From :func:`signed_distance` with ``Q1 = X Xᵀ`` (or ``Q2`` if ``other``).
    X : ndarray, shape (n, n)
        The shape factor of the first ellipsoid (of the second if ``other``).
    """
    l = result.direction
    s = result.other_support if other else result.support
    return np.outer(l, l @ np.asarray(X, dtype=np.float64)) * (-1.0 / s)


def _as_problem(
    c1: FloatArray, Q1: FloatArray, c2: FloatArray, Q2: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    c1 = np.asarray(c1, dtype=np.float64)
    c2 = np.asarray(c2, dtype=np.float64)
    Q1 = np.asarray(Q1, dtype=np.float64)
    Q2 = np.asarray(Q2, dtype=np.float64)
    shape = c1.shape
    if len(shape) != 1 or shape[0] < 2 or c2.shape != shape or Q1.shape != shape * 2 or Q2.shape != shape * 2:
        raise EllipsoidError(
            "signed_distance: expected c1, c2 of shape (n,) and Q1, Q2 of shape (n, n) with n >= 2, got "
            f"{c1.shape}, {Q1.shape}, {c2.shape}, {Q2.shape}"
        )
    return c1 - c2, Q1, Q2


def signed_distance(
    c1: FloatArray,
    Q1: FloatArray,
    c2: FloatArray,
    Q2: FloatArray,
    direction: FloatArray | None = None,
    *,
    check: bool = False,
) -> SignedDistance:
    """The exact signed distance between ``E(c1, Q1)`` and ``E(c2, Q2)`` (MATH §3), any ``n ≥ 2``.

    Parameters
    ----------
    c1, c2 : ndarray, shape (n,)
    Q1, Q2 : ndarray, shape (n, n)
        Symmetric positive definite (not checked unless ``check``: this is called in
        solver loops; validate at the boundary).
    direction : ndarray, shape (n,), optional
        Warm start for ``l*`` (e.g. the previous iteration's); any nonzero vector.
    check : bool
        Validate the inputs with :func:`~.validation.check_spd` first.

    Returns
    -------
    SignedDistance
        See the module notes for the algorithm and its precision.
    """
    if check:
        c1 = check_vector(c1, "c1")
        n = c1.shape[0]
        Q1 = check_spd(Q1, "Q1", n)
        c2 = check_vector(c2, "c2", n)
        Q2 = check_spd(Q2, "Q2", n)
    d, Q1, Q2 = _as_problem(c1, Q1, c2, Q2)
    if d.shape[0] == 2:
        return _signed_distance_2d(d, Q1, Q2, direction)
    if d.shape[0] == 3:
        return _signed_distance_3d(d, Q1, Q2, direction)
    return _signed_distance_nd(d, Q1, Q2, direction)


# ---- two dimensions: l = (cos θ, sin θ), scalar Newton in plain floats (fast)


def _eval_2d(
    dx: float, dy: float, p1: tuple[float, float, float], p2: tuple[float, float, float], theta: float
) -> tuple[float, float, float, float, float]:
    """``f, f', f''`` in ``θ`` and the two supports.

    ``pᵢ = ((a + c)/2, (a − c)/2, b)`` for ``Qᵢ = [[a, b], [b, c]]``: ``lᵀQl = p0 + p1 cos 2θ + p2 sin 2θ``.
    """
    c = math.cos(theta)
    s = math.sin(theta)
    c2 = c * c - s * s
    s2 = 2.0 * c * s
    v1 = p1[0] + p1[1] * c2 + p1[2] * s2
    v2 = p2[0] + p2[1] * c2 + p2[2] * s2
    r1 = math.sqrt(max(v1, _TINY))
    r2 = math.sqrt(max(v2, _TINY))
    d1 = (p1[2] * c2 - p1[1] * s2) / r1  # s'
    d2 = (p2[2] * c2 - p2[1] * s2) / r2
    dd1 = (-2.0 * (v1 - p1[0]) - d1 * d1) / r1  # s''
    dd2 = (-2.0 * (v2 - p2[0]) - d2 * d2) / r2
    along = dx * c + dy * s
    return along - r1 - r2, dy * c - dx * s - d1 - d2, -along - dd1 - dd2, r1, r2


def _value_2d(
    dx: float, dy: float, p1: tuple[float, float, float], p2: tuple[float, float, float], theta: float
) -> float:
    c = math.cos(theta)
    s = math.sin(theta)
    c2 = c * c - s * s
    s2 = 2.0 * c * s
    return (
        dx * c
        + dy * s
        - math.sqrt(max(p1[0] + p1[1] * c2 + p1[2] * s2, _TINY))
        - math.sqrt(max(p2[0] + p2[1] * c2 + p2[2] * s2, _TINY))
    )


def _ascend_2d(
    dx: float,
    dy: float,
    p1: tuple[float, float, float],
    p2: tuple[float, float, float],
    theta: float,
    scale: float,
) -> tuple[float, float, float, float, int]:
    """Monotone safeguarded Newton ascent in ``θ``; returns ``(θ, f, s1, s2, iterations)``."""
    tol = SD_GRADIENT_RTOL * scale
    slack = _ROUNDING * scale
    f, fp, fpp, r1, r2 = _eval_2d(dx, dy, p1, p2, theta)
    iterations = 0
    while iterations < _MAX_ITERATIONS and abs(fp) > tol:
        iterations += 1
        step = -fp / fpp if fpp < 0.0 else fp / scale
        if step * fp <= 0.0:  # not an ascent direction (cannot happen with fpp < 0; guards NaN)
            step = fp / scale
        if abs(step) > _MAX_STEP:
            step = math.copysign(_MAX_STEP, step)
        slope = step * fp
        t = 1.0
        while True:
            trial = _value_2d(dx, dy, p1, p2, theta + t * step)
            if trial >= f + _ARMIJO * t * slope - slack:
                break
            t *= 0.5
            if t < 1e-12:
                return theta, f, r1, r2, iterations
        theta += t * step
        f, fp, fpp, r1, r2 = _eval_2d(dx, dy, p1, p2, theta)
    return theta, f, r1, r2, iterations


def _signed_distance_2d(
    d: FloatArray, Q1: FloatArray, Q2: FloatArray, direction: FloatArray | None
) -> SignedDistance:
    dx = float(d[0])
    dy = float(d[1])
    a1, b1, e1 = float(Q1[0, 0]), 0.5 * float(Q1[0, 1] + Q1[1, 0]), float(Q1[1, 1])
    a2, b2, e2 = float(Q2[0, 0]), 0.5 * float(Q2[0, 1] + Q2[1, 0]), float(Q2[1, 1])
    p1 = (0.5 * (a1 + e1), 0.5 * (a1 - e1), b1)
    p2 = (0.5 * (a2 + e2), 0.5 * (a2 - e2), b2)
    scale = math.hypot(dx, dy) + math.sqrt(max(a1 + e1, _TINY)) + math.sqrt(max(a2 + e2, _TINY))
    if direction is not None:
        theta0 = math.atan2(float(direction[1]), float(direction[0]))
    else:
        theta0 = math.atan2(dy, dx)
    theta, f, r1, r2, iterations = _ascend_2d(dx, dy, p1, p2, theta0, scale)
    if not f > 0.0:
        # Touching or overlapping: the maximum over the circle may not be the local one.
        grid = _sphere_grid(2)[0]
        values = grid @ d - np.sqrt(np.maximum(_quadratic_forms(grid, Q1), 0.0))
        values -= np.sqrt(np.maximum(_quadratic_forms(grid, Q2), 0.0))
        local = np.flatnonzero((values >= np.roll(values, 1)) & (values >= np.roll(values, -1)))
        starts = [math.atan2(float(grid[j, 1]), float(grid[j, 0])) for j in local]
        starts.append(math.atan2(dy, dx))
        for start in starts:
            cand = _ascend_2d(dx, dy, p1, p2, start, scale)
            iterations += cand[4]
            if cand[1] > f:
                theta, f, r1, r2 = cand[0], cand[1], cand[2], cand[3]
    return SignedDistance(
        value=f,
        direction=np.array([math.cos(theta), math.sin(theta)]),
        support=r1,
        other_support=r2,
        iterations=iterations,
    )


# ---- any dimension: Riemannian Newton on the sphere with a bordered system


def _quadratic_forms(L: FloatArray, Q: FloatArray) -> FloatArray:
    """``lᵀ Q l`` for each row ``l`` of ``L`` (``Q`` shape (n, n) or one per row (K, n, n))."""
    QL = L @ Q.T if Q.ndim == 2 else matvec(Q, L)
    forms: FloatArray = np.sum(L * QL, axis=1)
    return forms


def _ascend_nd(
    d: FloatArray, Q1: FloatArray, Q2: FloatArray, l: FloatArray, scale: float
) -> tuple[FloatArray, float, float, float, int]:
    """Monotone safeguarded Riemannian Newton ascent from unit ``l``; ``(l, f, s1, s2, iterations)``."""
    n = d.shape[0]
    tol = SD_GRADIENT_RTOL * scale
    slack = _ROUNDING * scale
    a1 = Q1 @ l
    a2 = Q2 @ l
    s1 = math.sqrt(max(float(l @ a1), _TINY))
    s2 = math.sqrt(max(float(l @ a2), _TINY))
    f = float(l @ d) - s1 - s2
    bordered = np.zeros((n + 1, n + 1))
    rhs = np.zeros(n + 1)
    diagonal = np.arange(n)
    iterations = 0
    while iterations < _MAX_ITERATIONS:
        g1 = a1 / s1
        g2 = a2 / s2
        r = d - g1 - g2 - f * l  # tangential gradient (⟨l, ∇f⟩ = f)
        rn = math.sqrt(float(r @ r))
        if rn <= tol:
            break
        iterations += 1
        H = (np.outer(g1, g1) - Q1) / s1 + (np.outer(g2, g2) - Q2) / s2
        H[diagonal, diagonal] -= f
        bordered[:n, :n] = H
        bordered[:n, n] = l
        bordered[n, :n] = l
        rhs[:n] = -r
        try:
            xi = np.linalg.solve(bordered, rhs)[:n]
            slope = float(xi @ r)
        except np.linalg.LinAlgError:
            slope = -1.0
        if not slope > 0.0:
            xi = r / scale
            slope = rn * rn / scale
        size = math.sqrt(float(xi @ xi))
        if size > _MAX_STEP:
            xi = xi * (_MAX_STEP / size)
            slope *= _MAX_STEP / size
        t = 1.0
        while True:
            trial = l + t * xi
            trial /= math.sqrt(float(trial @ trial))
            b1 = Q1 @ trial
            b2 = Q2 @ trial
            u1 = math.sqrt(max(float(trial @ b1), _TINY))
            u2 = math.sqrt(max(float(trial @ b2), _TINY))
            ft = float(trial @ d) - u1 - u2
            if ft >= f + _ARMIJO * t * slope - slack:
                break
            t *= 0.5
            if t < 1e-12:
                return l, f, s1, s2, iterations
        l, a1, a2, s1, s2, f = trial, b1, b2, u1, u2, ft
    return l, f, s1, s2, iterations


Vector3 = tuple[float, float, float]
Symmetric3 = tuple[float, float, float, float, float, float]  # (xx, xy, xz, yy, yz, zz)


def _ascend_3d(
    d: Vector3, q1: Symmetric3, q2: Symmetric3, l: Vector3, scale: float
) -> tuple[Vector3, float, float, float, int]:
    """:func:`_ascend_nd` for ``n = 3`` in plain floats: Newton on a 2-D tangent basis (fast).

    Where the tangent Hessian is not negative definite it is shifted until it is
    (a modified Newton step), then the same Armijo backtracking keeps the ascent monotone.
    """
    dx, dy, dz = d
    a, b, c, e, g, k = q1
    A, B, C, E, G, K = q2
    x, y, z = l
    tol = SD_GRADIENT_RTOL * scale
    slack = _ROUNDING * scale

    def value(x: float, y: float, z: float) -> tuple[float, float, float]:
        v1 = a * x * x + e * y * y + k * z * z + 2.0 * (b * x * y + c * x * z + g * y * z)
        v2 = A * x * x + E * y * y + K * z * z + 2.0 * (B * x * y + C * x * z + G * y * z)
        r1 = math.sqrt(max(v1, _TINY))
        r2 = math.sqrt(max(v2, _TINY))
        return dx * x + dy * y + dz * z - r1 - r2, r1, r2

    f, s1, s2 = value(x, y, z)
    iterations = 0
    while iterations < _MAX_ITERATIONS:
        g1x, g1y, g1z = (
            (a * x + b * y + c * z) / s1,
            (b * x + e * y + g * z) / s1,
            (c * x + g * y + k * z) / s1,
        )
        g2x, g2y, g2z = (
            (A * x + B * y + C * z) / s2,
            (B * x + E * y + G * z) / s2,
            (C * x + G * y + K * z) / s2,
        )
        rx = dx - g1x - g2x - f * x
        ry = dy - g1y - g2y - f * y
        rz = dz - g1z - g2z - f * z
        rn = math.sqrt(rx * rx + ry * ry + rz * rz)
        if not rn > tol:
            break
        iterations += 1
        # orthonormal tangent basis (t, w) at l
        if abs(x) <= abs(y) and abs(x) <= abs(z):
            tx, ty, tz = 0.0, z, -y
        elif abs(y) <= abs(z):
            tx, ty, tz = -z, 0.0, x
        else:
            tx, ty, tz = y, -x, 0.0
        size = math.sqrt(tx * tx + ty * ty + tz * tz)
        tx, ty, tz = tx / size, ty / size, tz / size
        wx, wy, wz = y * tz - z * ty, z * tx - x * tz, x * ty - y * tx
        # Riemannian Hessian in the basis: (g gᵀ − Q)/s for both, minus f I
        p1t, p1w = g1x * tx + g1y * ty + g1z * tz, g1x * wx + g1y * wy + g1z * wz
        p2t, p2w = g2x * tx + g2y * ty + g2z * tz, g2x * wx + g2y * wy + g2z * wz
        Q1t = (a * tx + b * ty + c * tz, b * tx + e * ty + g * tz, c * tx + g * ty + k * tz)
        Q1w = (a * wx + b * wy + c * wz, b * wx + e * wy + g * wz, c * wx + g * wy + k * wz)
        Q2t = (A * tx + B * ty + C * tz, B * tx + E * ty + G * tz, C * tx + G * ty + K * tz)
        Q2w = (A * wx + B * wy + C * wz, B * wx + E * wy + G * wz, C * wx + G * wy + K * wz)
        h11 = (p1t * p1t - (tx * Q1t[0] + ty * Q1t[1] + tz * Q1t[2])) / s1
        h11 += (p2t * p2t - (tx * Q2t[0] + ty * Q2t[1] + tz * Q2t[2])) / s2 - f
        h12 = (p1t * p1w - (wx * Q1t[0] + wy * Q1t[1] + wz * Q1t[2])) / s1
        h12 += (p2t * p2w - (wx * Q2t[0] + wy * Q2t[1] + wz * Q2t[2])) / s2
        h22 = (p1w * p1w - (wx * Q1w[0] + wy * Q1w[1] + wz * Q1w[2])) / s1
        h22 += (p2w * p2w - (wx * Q2w[0] + wy * Q2w[1] + wz * Q2w[2])) / s2 - f
        mean = 0.5 * (h11 + h22)
        radius = math.hypot(0.5 * (h11 - h22), h12)
        top = mean + radius
        if not top < 0.0:  # shift to negative definite
            shift = top + radius + 1e-12 * scale
            h11 -= shift
            h22 -= shift
        r1 = rx * tx + ry * ty + rz * tz
        r2 = rx * wx + ry * wy + rz * wz
        det = h11 * h22 - h12 * h12
        if det > 0.0:  # negative definite after the shift, unless it underflowed (coincident centres)
            xi1 = -(h22 * r1 - h12 * r2) / det
            xi2 = -(h11 * r2 - h12 * r1) / det
            slope = xi1 * r1 + xi2 * r2
        else:
            slope = 0.0
        if not slope > 0.0:  # guards NaN, rounding and a singular model: a gradient step
            xi1, xi2, slope = r1 / scale, r2 / scale, rn * rn / scale
        step = math.hypot(xi1, xi2)
        if step > _MAX_STEP:
            xi1, xi2, slope = xi1 * _MAX_STEP / step, xi2 * _MAX_STEP / step, slope * _MAX_STEP / step
        ux, uy, uz = xi1 * tx + xi2 * wx, xi1 * ty + xi2 * wy, xi1 * tz + xi2 * wz
        t = 1.0
        while True:
            nx, ny, nz = x + t * ux, y + t * uy, z + t * uz
            norm = math.sqrt(nx * nx + ny * ny + nz * nz)
            nx, ny, nz = nx / norm, ny / norm, nz / norm
            ft, u1, u2 = value(nx, ny, nz)
            if ft >= f + _ARMIJO * t * slope - slack:
                break
            t *= 0.5
            if t < 1e-12:
                return (x, y, z), f, s1, s2, iterations
        x, y, z, f, s1, s2 = nx, ny, nz, ft, u1, u2
    return (x, y, z), f, s1, s2, iterations


def _symmetric3(Q: FloatArray) -> Symmetric3:
    return (
        float(Q[0, 0]),
        0.5 * float(Q[0, 1] + Q[1, 0]),
        0.5 * float(Q[0, 2] + Q[2, 0]),
        float(Q[1, 1]),
        0.5 * float(Q[1, 2] + Q[2, 1]),
        float(Q[2, 2]),
    )


def _signed_distance_3d(
    d: FloatArray, Q1: FloatArray, Q2: FloatArray, direction: FloatArray | None
) -> SignedDistance:
    dx, dy, dz = d.tolist()
    q1, q2 = _symmetric3(Q1), _symmetric3(Q2)
    dn = math.sqrt(dx * dx + dy * dy + dz * dz)
    scale = dn + math.sqrt(max(q1[0] + q1[3] + q1[5], _TINY)) + math.sqrt(max(q2[0] + q2[3] + q2[5], _TINY))
    toward: Vector3 = (dx / dn, dy / dn, dz / dn) if dn > 0.0 else (1.0, 0.0, 0.0)
    start = toward
    if direction is not None:
        wx, wy, wz = (float(v) for v in direction)
        wn = math.sqrt(wx * wx + wy * wy + wz * wz)
        if wn > 0.0 and math.isfinite(wn):
            start = (wx / wn, wy / wn, wz / wn)
    d3: Vector3 = (dx, dy, dz)
    l, f, s1, s2, iterations = _ascend_3d(d3, q1, q2, start, scale)
    if not f > 0.0:
        starts = [(float(v[0]), float(v[1]), float(v[2])) for v in _global_starts(d, Q1, Q2, _MULTI_STARTS)]
        starts.append(toward)
        for begin in starts:
            cand = _ascend_3d(d3, q1, q2, begin, scale)
            iterations += cand[4]
            if cand[1] > f:
                l, f, s1, s2 = cand[0], cand[1], cand[2], cand[3]
    return SignedDistance(value=f, direction=np.array(l), support=s1, other_support=s2, iterations=iterations)


def _signed_distance_nd(
    d: FloatArray, Q1: FloatArray, Q2: FloatArray, direction: FloatArray | None
) -> SignedDistance:
    n = d.shape[0]
    dn = float(np.linalg.norm(d))
    scale = dn + math.sqrt(max(float(np.trace(Q1)), _TINY)) + math.sqrt(max(float(np.trace(Q2)), _TINY))
    toward = d / dn if dn > 0.0 else np.eye(n)[0]
    start = toward
    if direction is not None:
        w = np.asarray(direction, dtype=np.float64)
        wn = float(np.linalg.norm(w))
        if wn > 0.0 and np.isfinite(wn):
            start = w / wn
    l, f, s1, s2, iterations = _ascend_nd(d, Q1, Q2, start, scale)
    if not f > 0.0:
        starts = _global_starts(d, Q1, Q2, _MULTI_STARTS)
        starts.append(toward)
        for s in starts:
            cand = _ascend_nd(d, Q1, Q2, s, scale)
            iterations += cand[4]
            if cand[1] > f:
                l, f, s1, s2 = cand[0], cand[1], cand[2], cand[3]
    return SignedDistance(value=f, direction=l, support=s1, other_support=s2, iterations=iterations)


@lru_cache(maxsize=8)
def _sphere_grid(n: int) -> tuple[FloatArray, np.ndarray]:
    """A fixed dense set of unit directions in Rⁿ and, per point, the indices of its nearest neighbours."""
    if n == 2:
        angles = 2.0 * np.pi * np.arange(_GRID_2D) / _GRID_2D
        points = np.column_stack([np.cos(angles), np.sin(angles)])
        index = np.arange(_GRID_2D)
        neighbours = np.column_stack([np.roll(index, 1), np.roll(index, -1)])
    else:
        if n == 3:
            k = np.arange(_GRID_3D) + 0.5
            z = 1.0 - 2.0 * k / _GRID_3D
            phi = np.pi * (1.0 + math.sqrt(5.0)) * k
            rho = np.sqrt(1.0 - z * z)
            points = np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])
        else:
            rng = np.random.default_rng(20221003)
            raw = rng.standard_normal((150 * n, n))
            points = np.vstack([np.eye(n), -np.eye(n), raw / np.linalg.norm(raw, axis=1)[:, None]])
        count = 2 * n + 2
        similarity = points @ points.T
        neighbours = np.argsort(-similarity, axis=1)[:, 1 : count + 1]
    points.setflags(write=False)
    neighbours.setflags(write=False)
    return points, neighbours


def _global_starts(d: FloatArray, Q1: FloatArray, Q2: FloatArray, count: int) -> list[FloatArray]:
    """Starts for the overlapping case: the ``count`` best discrete local maxima of ``f`` on the grid."""
    grid, neighbours = _sphere_grid(d.shape[0])
    values = grid @ d - np.sqrt(np.maximum(_quadratic_forms(grid, Q1), 0.0))
    values -= np.sqrt(np.maximum(_quadratic_forms(grid, Q2), 0.0))
    local = np.flatnonzero(values >= values[neighbours].max(axis=1))
    best = local[np.argsort(-values[local])[:count]]
    return [grid[j].copy() for j in best]


# ---- batches: many (c1, Q1) against one obstacle (the certificate's fine grid)


@dataclass(frozen=True)
class SignedDistanceBatch:
    """Signed distances of ``K`` pairs (see :class:`SignedDistance`), shapes ``(K,)`` and ``(K, n)``."""

    values: FloatArray
    directions: FloatArray
    supports: FloatArray
    other_supports: FloatArray


def signed_distances(
    c1s: FloatArray,
    Q1s: FloatArray,
    c2s: FloatArray,
    Q2s: FloatArray,
    directions: FloatArray | None = None,
) -> SignedDistanceBatch:
    """:func:`signed_distance` of ``K`` pairs at once, vectorised (MATH §3).

    Parameters
    ----------
    c1s : ndarray, shape (K, n)
    Q1s : ndarray, shape (K, n, n) or (n, n)
    c2s : ndarray, shape (K, n) or (n,)
        A moving obstacle gives one centre per row.
    Q2s : ndarray, shape (K, n, n) or (n, n)
    directions : ndarray, shape (K, n), optional
        Warm starts.

    Returns
    -------
    SignedDistanceBatch
        Same precision as :func:`signed_distance` (in 2-D the ascent runs on the angle,
        :func:`ascend_circle`, to the same stopping test) except that, in the
        overlapping case, only the best :data:`_MULTI_STARTS_BATCH` discrete local
        maxima of the grid (and ``d/‖d‖``) are refined per row. Every value is
        ``f(l)`` for a unit ``l``, so it never exceeds the true signed distance.
    """
    c1s = np.asarray(c1s, dtype=np.float64)
    if c1s.ndim != 2 or c1s.shape[1] < 2:
        raise EllipsoidError(f"signed_distances: c1s: expected shape (K, n), got {c1s.shape}")
    K, n = c1s.shape
    d = c1s - np.broadcast_to(np.asarray(c2s, dtype=np.float64), (K, n))
    Q1 = np.broadcast_to(np.asarray(Q1s, dtype=np.float64), (K, n, n))
    Q2 = np.broadcast_to(np.asarray(Q2s, dtype=np.float64), (K, n, n))
    dn = np.linalg.norm(d, axis=1)
    scale = dn + np.sqrt(np.maximum(np.trace(Q1, axis1=1, axis2=2), _TINY))
    scale += np.sqrt(np.maximum(np.trace(Q2, axis1=1, axis2=2), _TINY))
    toward = np.zeros((K, n))
    toward[:, 0] = 1.0
    moved = dn > 0.0
    toward[moved] = d[moved] / dn[moved, None]
    start = toward
    if directions is not None:
        w = np.asarray(directions, dtype=np.float64).reshape(K, n)
        wn = np.linalg.norm(w, axis=1)
        ok = (wn > 0.0) & np.isfinite(wn)
        start = toward.copy()
        start[ok] = w[ok] / wn[ok, None]
    l, f, s1, s2 = _ascend_batch(d, Q1, Q2, start, scale)
    rows = np.flatnonzero(~(f > 0.0))
    if rows.size:
        grid, neighbours = _sphere_grid(n)
        dr, Q1r, Q2r = d[rows], Q1[rows], Q2[rows]
        values = (
            dr @ grid.T
            - np.sqrt(np.maximum(np.einsum("gi,kij,gj->kg", grid, Q1r, grid), 0.0))
            - np.sqrt(np.maximum(np.einsum("gi,kij,gj->kg", grid, Q2r, grid), 0.0))
        )
        local = values >= values[:, neighbours].max(axis=2)
        ranked = np.argsort(-np.where(local, values, -np.inf), axis=1)[:, :_MULTI_STARTS_BATCH]
        starts = np.concatenate([grid[ranked], toward[rows, None, :]], axis=1)  # (k, S, n)
        S = starts.shape[1]
        repeat = np.repeat(np.arange(rows.size), S)
        lc, fc, s1c, s2c = _ascend_batch(
            dr[repeat], Q1r[repeat], Q2r[repeat], starts.reshape(-1, n), scale[rows][repeat]
        )
        fc = fc.reshape(rows.size, S)
        pick = np.argmax(fc, axis=1)
        flat = np.arange(rows.size) * S + pick
        better = fc[np.arange(rows.size), pick] > f[rows]
        target = rows[better]
        l[target] = lc[flat[better]]
        f[target] = fc[np.arange(rows.size), pick][better]
        s1[target] = s1c[flat[better]]
        s2[target] = s2c[flat[better]]
    broken = np.flatnonzero(~(np.isfinite(f) & np.isfinite(l).all(axis=1)))
    if broken.size:  # only with degenerate input: fall back to the best grid direction (a lower bound)
        grid = _sphere_grid(n)[0]
        for k in broken:
            a = np.sqrt(np.maximum(_quadratic_forms(grid, Q1[k]), 0.0))
            b = np.sqrt(np.maximum(_quadratic_forms(grid, Q2[k]), 0.0))
            values = grid @ d[k] - a - b
            j = int(np.nanargmax(values)) if np.isfinite(values).any() else 0
            l[k], f[k], s1[k], s2[k] = grid[j], values[j], a[j], b[j]
    return SignedDistanceBatch(values=f, directions=l, supports=s1, other_supports=s2)


def ascend_circle(
    l: FloatArray, d: FloatArray, Q: FloatArray, Qb: FloatArray, scale: FloatArray, max_iter: int, tol: float
) -> tuple[FloatArray, FloatArray]:
    """Newton ascent of ``f(l) = ⟨l, d⟩ − sqrt(lᵀQl) − sqrt(lᵀQ_b l)`` in 2-D, on the angle of ``l``.

    For every row, from ``l (K, 2)`` (unit), until ``|f'(θ)| ≤ tol · scale`` (the norm of the
    projected gradient), steps capped at 0.5 rad, backtracking to no decrease (to rounding).
    Returns ``f`` and the final unit ``l``. The support terms are in closed form,
    ``lᵀQl = a + b cos 2θ + c sin 2θ`` (``a = (Q₁₁ + Q₂₂)/2``, ``b = (Q₁₁ − Q₂₂)/2``,
    ``c = Q₁₂``), so an iteration is a few operations on flat arrays. Where ``f'' ≥ 0`` (only
    when the ellipsoids overlap) the step is a gradient step. The general iterations
    (:func:`_ascend_batch`, :func:`.constraints.signed_distance_batch`) run it in 2-D.
    """
    K = l.shape[0]
    coef = np.empty((3, 2, K))  # a, b, c of Q (row 0) and Q_b (row 1)
    for i, M in enumerate((Q, Qb)):
        coef[0, i] = 0.5 * (M[:, 0, 0] + M[:, 1, 1])
        coef[1, i] = 0.5 * (M[:, 0, 0] - M[:, 1, 1])
        coef[2, i] = 0.5 * (M[:, 0, 1] + M[:, 1, 0])

    def terms(
        theta: FloatArray, coef: FloatArray, dx: FloatArray, dy: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``f, f', f''`` at ``theta``; both matrices' terms in one operation each (rows ``(2, K)``)."""
        a, b, c = coef
        cos, sin = np.cos(theta), np.sin(theta)
        c2, s2 = cos * cos - sin * sin, 2.0 * sin * cos
        wave = b * c2 + c * s2  # lᵀQl − a
        root = np.sqrt(np.maximum(a + wave, 1e-300))
        slope = (c * c2 - b * s2) / root  # of sqrt(lᵀQl)
        linear = dx * cos + dy * sin
        # −(sqrt(lᵀQl))'' = (2 wave + slope²) / root (root ≥ 1e-150: a degenerate Q along l gives a
        # large finite or an infinite bend, and then a gradient step, as f'' ≥ 0 does)
        bend = slope * slope
        bend += wave
        bend += wave
        bend /= root
        return (
            linear - root[0] - root[1],
            dy * cos - dx * sin - slope[0] - slope[1],
            bend[0] + bend[1] - linear,
        )

    theta_all = np.arctan2(l[:, 1], l[:, 0])
    dx, dy = d[:, 0], d[:, 1]
    f_all, f1, f2 = terms(theta_all, coef, dx, dy)
    # The rows still running, as compact arrays (gathering them anew costs more than the step);
    # a row's angle and value go back into theta_all, f_all when it stops. Per row: the gradient
    # test, the curvature's ceiling and the rounding slack of the line search.
    active, theta, f = np.arange(K), theta_all.copy(), f_all.copy()
    limits = np.stack([tol * scale, -1e-8 * scale, 1e-15 * scale])

    def stop(running: np.ndarray) -> bool:
        """Keep the rows ``running``, the others' results stored; False when none runs."""
        nonlocal active, theta, f, f1, f2, coef, dx, dy, limits
        done = ~running
        theta_all[active[done]], f_all[active[done]] = theta[done], f[done]
        if not running.any():
            active, theta, f = active[:0], theta[:0], f[:0]
            return False
        active, theta, f, f1, f2 = active[running], theta[running], f[running], f1[running], f2[running]
        coef, dx, dy, limits = coef[:, :, running], dx[running], dy[running], limits[:, running]
        return True

    for _ in range(max_iter):
        keep = np.abs(f1) > limits[0]
        if not keep.all() and not stop(keep):
            break
        step = np.minimum(f2, limits[1])
        np.divide(f1, step, out=step)
        np.negative(step, out=step)
        np.maximum(step, -0.5, out=step)
        np.minimum(step, 0.5, out=step)
        trial = theta + step
        tried = [trial, *terms(trial, coef, dx, dy)]
        accepted = tried[1] >= f - limits[2]
        if accepted.all():  # every row took its step at once (the usual case)
            new = tried
        else:  # backtracking for the others: up to 40 trials in all, halving t where refused
            new = [theta.copy(), f.copy(), f1.copy(), f2.copy()]
            for kept, value in zip(new, tried, strict=True):
                kept[accepted] = value[accepted]
            t = np.ones(active.size)
            for _ in range(39):
                t = np.where(accepted, t, 0.5 * t)
                trial = theta + t * step
                tried = [trial, *terms(trial, coef, dx, dy)]
                good = ~accepted & (tried[1] >= f - limits[2])
                for kept, value in zip(new, tried, strict=True):
                    kept[good] = value[good]
                accepted |= good
                if accepted.all():
                    break
        # A row whose accepted angle is the old one to the last bit would repeat this iteration
        # exactly until max_iter (a step below rounding of θ: its gradient test sits below the
        # rounding of f', as for a container squashed to a segment), so it stops here as it is.
        going = accepted & (new[0] != theta)
        theta, f, f1, f2 = new
        if not going.all() and not stop(going):
            break
    theta_all[active], f_all[active] = theta, f
    return f_all, np.stack([np.cos(theta_all), np.sin(theta_all)], axis=1)


def _ascend_batch(
    d: FloatArray, Q1: FloatArray, Q2: FloatArray, l: FloatArray, scale: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`_ascend_nd` on every row at once (rows that converge or stall drop out).

    In 2-D the ascent runs on the angle instead (:func:`ascend_circle`), to the same stopping
    test (its line search asks for no decrease rather than Armijo's).
    """
    K, n = d.shape
    if n == 2:
        f, l = ascend_circle(l, d, Q1, Q2, scale, _MAX_ITERATIONS, SD_GRADIENT_RTOL)
        s1 = np.sqrt(np.maximum(_quadratic_forms(l, Q1), _TINY))
        s2 = np.sqrt(np.maximum(_quadratic_forms(l, Q2), _TINY))
        return l, f, s1, s2
    l = l.copy()
    tol = SD_GRADIENT_RTOL * scale
    slack = _ROUNDING * scale

    def evaluate(
        rows: np.ndarray, trial: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        b1 = np.einsum("kij,kj->ki", Q1[rows], trial)
        b2 = np.einsum("kij,kj->ki", Q2[rows], trial)
        u1 = np.sqrt(np.maximum(np.einsum("ki,ki->k", trial, b1), _TINY))
        u2 = np.sqrt(np.maximum(np.einsum("ki,ki->k", trial, b2), _TINY))
        return np.einsum("ki,ki->k", trial, d[rows]) - u1 - u2, b1, b2, u1, u2

    everything = np.arange(K)
    f, a1, a2, s1, s2 = evaluate(everything, l)
    active = np.ones(K, dtype=bool)
    eye = np.eye(n)
    for _ in range(_MAX_ITERATIONS):
        g1 = a1 / s1[:, None]
        g2 = a2 / s2[:, None]
        r = d - g1 - g2 - f[:, None] * l
        rn = np.linalg.norm(r, axis=1)
        active &= rn > tol
        rows = np.flatnonzero(active)
        if rows.size == 0:
            break
        lr, fr, rr, g1r, g2r = l[rows], f[rows], r[rows], g1[rows], g2[rows]
        H = (g1r[:, :, None] * g1r[:, None, :] - Q1[rows]) / s1[rows, None, None]
        H += (g2r[:, :, None] * g2r[:, None, :] - Q2[rows]) / s2[rows, None, None]
        H -= fr[:, None, None] * eye
        bordered = np.zeros((rows.size, n + 1, n + 1))
        bordered[:, :n, :n] = H
        bordered[:, :n, n] = lr
        bordered[:, n, :n] = lr
        rhs = np.zeros((rows.size, n + 1, 1))
        rhs[:, :n, 0] = -rr
        try:
            xi = np.linalg.solve(bordered, rhs)[:, :n, 0]
        except np.linalg.LinAlgError:
            xi = np.zeros_like(rr)
        slope = np.einsum("ki,ki->k", xi, rr)
        bad = ~(slope > 0.0)
        xi[bad] = rr[bad] / scale[rows][bad, None]
        slope[bad] = rn[rows][bad] ** 2 / scale[rows][bad]
        size = np.linalg.norm(xi, axis=1)
        shrink = np.minimum(1.0, _MAX_STEP / np.maximum(size, 1e-300))
        xi *= shrink[:, None]
        slope *= shrink
        t = np.ones(rows.size)
        pending = np.arange(rows.size)
        for _ in range(40):
            trial = lr[pending] + t[pending, None] * xi[pending]
            trial /= np.linalg.norm(trial, axis=1)[:, None]
            ft, b1, b2, u1, u2 = evaluate(rows[pending], trial)
            ok = ft >= fr[pending] + _ARMIJO * t[pending] * slope[pending] - slack[rows[pending]]
            accepted = rows[pending[ok]]
            stalled = np.max(np.abs(trial[ok] - lr[pending[ok]]), axis=1) <= STALLED_STEP
            l[accepted], f[accepted] = trial[ok], ft[ok]
            a1[accepted], a2[accepted], s1[accepted], s2[accepted] = b1[ok], b2[ok], u1[ok], u2[ok]
            active[accepted[stalled]] = False  # no move left but at rounding level
            pending = pending[~ok]
            if pending.size == 0:
                break
            t[pending] *= 0.5
        active[rows[pending]] = False  # stalled: no ascent left at rounding level
    return l, f, s1, s2


@dataclass(frozen=True)
class Ellipsoid:
    """A validated ellipsoid ``E(center, configuration)``.

    Parameters
    ----------
    center : ndarray, shape (n,)
    configuration : ndarray, shape (n, n)
        Symmetric positive definite ``Q``.
    """

    center: FloatArray
    configuration: FloatArray

    def __post_init__(self) -> None:
        center = check_vector(self.center, "center")
        configuration = check_spd(self.configuration, "configuration", center.shape[0])
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "configuration", configuration)

    @classmethod
    def from_shape(cls, center: FloatArray, X: FloatArray) -> Ellipsoid:
        """The ellipsoid ``E(center, X Xᵀ)`` of a shape factor."""
        X = check_shape_factor(X, "shape", np.asarray(center).shape[0])
        return cls(center, configuration_from_shape(X))

    @property
    def dimension(self) -> int:
        return int(self.center.shape[0])

    @property
    def shape_factor(self) -> FloatArray:
        """The symmetric root ``Q^{1/2}``."""
        return spd_sqrt(self.configuration)

    def contains_point(self, x: FloatArray, tol: float = 0.0) -> bool:
        """Whether ``(x − c)ᵀ Q⁻¹ (x − c) ≤ 1 + tol``."""
        return contains_point(self.center, self.configuration, x, tol)

    def contains(self, other: Ellipsoid, tol: float = 0.0) -> bool:
        """Whether ``other ⊆ self`` (exact, :func:`containment_ratio`)."""
        return contains(self.center, self.configuration, other.center, other.configuration, tol)

    def support(self, l: FloatArray) -> float:
        """``h(l) = ⟨l, c⟩ + sqrt(lᵀ Q l)`` (MATH §1)."""
        return support(self.center, self.configuration, l)

    def signed_distance(self, other: Ellipsoid, direction: FloatArray | None = None) -> SignedDistance:
        """:func:`signed_distance` from ``self`` to ``other`` (gradients with respect to ``self``)."""
        return signed_distance(self.center, self.configuration, other.center, other.configuration, direction)
