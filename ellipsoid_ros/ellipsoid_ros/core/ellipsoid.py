"""Ellipsoids ``E(c, Q) = {x : (x − c)ᵀ Q⁻¹ (x − c) ≤ 1}`` and their shape factors (MATH §1, §3).

Conventions: ``Q`` is the configuration matrix (symmetric positive definite),
``X`` a shape factor with ``Q = X Xᵀ`` and ``det X > 0``, and the polar form
``X = Q^{1/2} W`` with ``W`` a rotation (the attitude).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .validation import FloatArray, check_shape_factor, check_spd, check_vector

__all__ = [
    "Ellipsoid",
    "spd_sqrt",
    "configuration_from_shape",
    "shape_from_configuration",
    "polar",
    "semi_axes",
    "configuration_from_axes",
    "ball_radii",
]


def spd_sqrt(Q: FloatArray) -> FloatArray:
    """The symmetric positive definite square root ``Q^{1/2}`` of an SPD matrix."""
    eigenvalues, vectors = np.linalg.eigh(Q)
    root = (vectors * np.sqrt(np.maximum(eigenvalues, 0.0))) @ vectors.T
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
        d = np.asarray(x, dtype=np.float64) - self.center
        return bool(d @ np.linalg.solve(self.configuration, d) <= 1.0 + tol)
