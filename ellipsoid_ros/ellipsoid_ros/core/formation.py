"""Formation geometry (MATH §7): members at fixed body coordinates inside the container.

Member ``i`` has body coordinates ``ℓ_i`` in the unit ball and position
``x_i = q + X ℓ_i``. With member radius ``ρ`` and separation margin ``δ_m``,
constraint (5) ``σmin(X) ≥ r_min`` keeps every member's sphere inside the
container and the members apart as long as

    r_min ≥ max( (2ρ + δ_m) / min_{i≠j} ‖ℓ_i − ℓ_j‖ ,  ρ / (1 − max_i ‖ℓ_i‖) ).

Layouts are arrays of shape ``(N, n)``, one row per member.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import EllipsoidError
from .validation import FloatArray, check_matrix, check_scalar, check_shape_factor, check_vector

__all__ = [
    "GOLDEN_ANGLE",
    "best_margin",
    "check_layout",
    "check_layout_array",
    "estimate_container",
    "generate_layout",
    "member_positions",
    "member_velocities",
    "min_separation",
    "required_r_min",
]

GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))

# Repulsion settings for generate_layout: a high power of 1/d approximates the
# max-min distance packing; the step shrinks geometrically so the result is a
# fixed, deterministic function of (count, dimension).
_REPULSION_POWER = 8.0
_REPULSION_ITERATIONS = 400
_REPULSION_STEP = 0.1
_REPULSION_DECAY = 0.99


def check_layout_array(layout: object, dimension: int | None = None, name: str = "layout") -> FloatArray:
    """A finite ``(N, n)`` layout with ``N ≥ 1`` (raises :class:`EllipsoidError` otherwise)."""
    array = check_matrix(layout, name, (None, dimension))
    if array.shape[0] < 1:
        raise EllipsoidError(f"{name}: expected at least one member, got none")
    return array


def _seed_points(count: int, n: int) -> FloatArray:
    """Deterministic, roughly uniform starting points in the unit ball."""
    k = np.arange(count, dtype=np.float64)
    if n == 2:  # sunflower (Vogel) spiral
        r = np.sqrt((k + 0.5) / count)
        theta = k * GOLDEN_ANGLE
        return np.column_stack([r * np.cos(theta), r * np.sin(theta)])
    if n == 3:  # Fibonacci sphere directions at radii uniform in volume
        z = 1.0 - 2.0 * (k + 0.5) / count
        rho = np.sqrt(np.maximum(0.0, 1.0 - z * z))
        theta = k * GOLDEN_ANGLE
        directions = np.column_stack([rho * np.cos(theta), rho * np.sin(theta), z])
        return directions * np.cbrt((k + 0.5) / count)[:, None]
    # n > 3: the R_n quasi-random sequence in the cube, kept where it falls in the ball
    phi = 2.0
    for _ in range(50):  # root of x^(n+1) = x + 1 by fixed-point iteration
        phi = (1.0 + phi) ** (1.0 / (n + 1))
    alpha = (1.0 / phi) ** np.arange(1, n + 1)
    points: list[FloatArray] = []
    i = 0
    while len(points) < count:
        candidate = np.asarray(2.0 * ((0.5 + alpha * (i + 1)) % 1.0) - 1.0, dtype=np.float64)
        if candidate @ candidate <= 1.0:
            points.append(candidate)
        i += 1
    return np.array(points)


def _unit_layout(count: int, n: int) -> FloatArray:
    """Well spread points in the unit ball with ``max ‖ℓ_i‖ = 1`` (a repulsion from a deterministic seed)."""
    if count == 1:
        return np.zeros((1, n))
    if count == 2:
        return np.vstack([np.eye(n)[0], -np.eye(n)[0]])
    P = _seed_points(count, n)
    step = _REPULSION_STEP
    for _ in range(_REPULSION_ITERATIONS):
        D = P[:, None, :] - P[None, :, :]
        d = np.linalg.norm(D, axis=2)
        np.fill_diagonal(d, np.inf)
        d_min = float(d.min())
        # force of 1/d^s scaled by the closest distance so the step is scale free
        force = np.sum(D * ((d_min / d) ** (_REPULSION_POWER + 2))[:, :, None], axis=1)
        largest = float(np.max(np.linalg.norm(force, axis=1)))
        if largest > 0.0:
            P = P + (step * d_min / largest) * force
        norms = np.linalg.norm(P, axis=1)
        P = P / np.maximum(norms, 1.0)[:, None]
        step *= _REPULSION_DECAY
    return P / float(np.max(np.linalg.norm(P, axis=1)))


def generate_layout(count: int, dimension: int, margin: float = 0.3) -> FloatArray:
    """Deterministic, well spread body coordinates in the ball of radius ``1 − margin``.

    Parameters
    ----------
    count : int
        Number of members ``N ≥ 1``.
    dimension : int
        ``n ≥ 2``.
    margin : float
        ``0 ≤ margin < 1``; the members' largest ``‖ℓ_i‖`` is ``1 − margin``
        (``0`` for a single member, which sits at the centre).

    Returns
    -------
    layout : ndarray, shape (count, dimension)
        Close to a max-min distance packing of the ball (repulsion from a
        sunflower / Fibonacci seed), so ``n + 1`` or more members are affinely
        independent.
    """
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
        raise EllipsoidError(f"member_count: expected a positive integer, got {count!r}")
    if isinstance(dimension, bool) or not isinstance(dimension, (int, np.integer)) or dimension < 2:
        raise EllipsoidError(f"dimension: expected an integer >= 2, got {dimension!r}")
    margin = check_scalar(margin, "margin", minimum=0.0)
    if not margin < 1.0:
        raise EllipsoidError(f"margin: expected a number in [0, 1), got {margin:g}")
    return (1.0 - margin) * _unit_layout(int(count), int(dimension))


def min_separation(points: FloatArray) -> float:
    """``min_{i≠j} ‖p_i − p_j‖`` of the rows of ``points`` (``inf`` for fewer than two)."""
    P = np.asarray(points, dtype=np.float64)
    if P.shape[0] < 2:
        return math.inf
    d = np.linalg.norm(P[:, None, :] - P[None, :, :], axis=2)
    np.fill_diagonal(d, np.inf)
    return float(d.min())


def required_r_min(layout: FloatArray, rho: float, delta_m: float = 0.0) -> float:
    """The smallest ``r_min`` for which (5) keeps the members inside and apart (MATH §7).

    ``max((2ρ + δ_m) / min ‖ℓ_i − ℓ_j‖, ρ / (1 − max ‖ℓ_i‖))``; ``inf`` when a
    member is on or outside the unit sphere or two members coincide.
    """
    L = check_layout_array(layout)
    rho = check_scalar(rho, "member_radius", minimum=0.0)
    delta_m = check_scalar(delta_m, "separation_margin", minimum=0.0)
    outer = float(np.max(np.linalg.norm(L, axis=1)))
    if rho == 0.0:  # points need only be in the unit ball
        inside = 0.0 if outer <= 1.0 else math.inf
    else:
        inside = math.inf if outer >= 1.0 else rho / (1.0 - outer)
    separation = min_separation(L)
    if L.shape[0] < 2:
        apart = 0.0
    elif separation == 0.0:
        apart = math.inf
    else:
        apart = (2.0 * rho + delta_m) / separation
    return max(inside, apart)


def best_margin(count: int, dimension: int, rho: float, delta_m: float = 0.0) -> float:
    """The ``margin`` of :func:`generate_layout` that makes :func:`required_r_min` smallest.

    With the unit layout's closest pair at distance ``d₁`` and scale ``s = 1 − margin``,
    the two terms ``(2ρ + δ_m)/(s d₁)`` and ``ρ/(1 − s)`` are equal at
    ``s = (2ρ + δ_m) / (2ρ + δ_m + ρ d₁)``. With ``ρ = 0`` the margin is 0.
    """
    rho = check_scalar(rho, "member_radius", minimum=0.0)
    delta_m = check_scalar(delta_m, "separation_margin", minimum=0.0)
    unit = generate_layout(count, dimension, 0.0)
    if count == 1 or rho == 0.0:  # points on the unit sphere are then as good as any
        return 0.0
    d1 = min_separation(unit)
    s = (2.0 * rho + delta_m) / (2.0 * rho + delta_m + rho * d1)
    return 1.0 - s


def check_layout(layout: FloatArray, rho: float, r_min: float, delta_m: float = 0.0) -> list[str]:
    """Warnings (empty if safe) on whether ``r_min`` keeps members inside the container and apart.

    Parameters
    ----------
    layout : ndarray, shape (N, n)
    rho : float
        Member radius ``ρ ≥ 0``.
    r_min : float
        The planner's lower bound on ``σmin(X)`` (constraint 5).
    delta_m : float
        Required gap between member spheres.
    """
    L = check_layout_array(layout)
    r_min = check_scalar(r_min, "r_min", minimum=0.0)
    warnings: list[str] = []
    norms = np.linalg.norm(L, axis=1)
    for i in np.flatnonzero(norms > 1.0):  # on the sphere is only unsafe with ρ > 0: the r_min rule says so
        warnings.append(f"member {i}: body coordinates outside the unit ball (norm {norms[i]:.3g})")
    d = np.linalg.norm(L[:, None, :] - L[None, :, :], axis=2)
    for i, j in zip(*np.nonzero(np.triu(d == 0.0, k=1)), strict=True):
        warnings.append(f"members {i} and {j}: same body coordinates")
    required = required_r_min(L, rho, delta_m)
    if r_min < required:
        warnings.append(
            f"r_min {r_min:g} is below {required:.4g}, the value that keeps members of radius {rho:g} "
            f"inside the container and {delta_m:g} apart (MATH §7)"
        )
    return warnings


def member_positions(q: FloatArray, X: FloatArray, layout: FloatArray) -> FloatArray:
    """``x_i = q + X ℓ_i`` for every member, shape ``(N, n)`` (MATH §1, §7)."""
    q = check_vector(q, "center")
    X = check_matrix(X, "shape", (q.shape[0], q.shape[0]))
    L = check_layout_array(layout, q.shape[0])
    return q[None, :] + L @ X.T


def member_velocities(q_dot: FloatArray, X_dot: FloatArray, layout: FloatArray) -> FloatArray:
    """Feedforward velocities ``ẋ_i = q̇ + Ẋ ℓ_i``, shape ``(N, n)`` (MATH §7)."""
    q_dot = check_vector(q_dot, "center velocity")
    X_dot = check_matrix(X_dot, "shape velocity", (q_dot.shape[0], q_dot.shape[0]))
    L = check_layout_array(layout, q_dot.shape[0])
    return q_dot[None, :] + L @ X_dot.T


def estimate_container(points: FloatArray, layout: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Least-squares ``(q, X)`` from measured member positions ``y_i ≈ q + X ℓ_i`` (MATH §7).

    Minimises ``Σ ‖q + X ℓ_i − y_i‖²`` over ``q`` and ``X`` (rows ``[1, ℓ_iᵀ]`` against ``y_iᵀ``).

    Parameters
    ----------
    points : ndarray, shape (N, n)
        Measured positions ``y_i``, in the order of the layout.
    layout : ndarray, shape (N, n)

    Returns
    -------
    q : ndarray, shape (n,)
    X : ndarray, shape (n, n)

    Raises
    ------
    EllipsoidError
        Shapes that do not match, fewer than ``n + 1`` affinely independent
        ``ℓ_i``, or an estimate with ``det X ≤ 0`` (mirrored or collapsed members).
    """
    L = check_layout_array(layout)
    n = L.shape[1]
    Y = check_matrix(points, "member positions", (None, n))
    if Y.shape[0] != L.shape[0]:
        raise EllipsoidError(f"member positions: expected {L.shape[0]} members, got {Y.shape[0]}")
    M = np.hstack([np.ones((L.shape[0], 1)), L])
    if L.shape[0] < n + 1 or np.linalg.matrix_rank(M) < n + 1:
        raise EllipsoidError(
            f"layout: estimating the container needs {n + 1} affinely independent body coordinates "
            f"(got {L.shape[0]} members of rank {np.linalg.matrix_rank(M) - 1} in {n}-D)"
        )
    solution = np.asarray(np.linalg.lstsq(M, Y, rcond=None)[0], dtype=np.float64)
    q = solution[0]
    X = np.ascontiguousarray(solution[1:].T)
    check_shape_factor(X, "estimated shape", n)
    return q, X
