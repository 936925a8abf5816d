"""Container dynamics (MATH §2, seed equations 1 and 2) and their exact discretisation (MATH §5b).

The centre and every column of the shape factor obey the same plant
``ẋ = A x + B w``, so one pair ``(A_d, B_d)`` serves ``q`` and ``X`` alike.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from .validation import FloatArray


def discretize(A: FloatArray, B: FloatArray, h: float) -> tuple[FloatArray, FloatArray]:
    """Zero-order hold: ``A_d = e^{A h}``, ``B_d = ∫₀ʰ e^{Aσ} dσ B`` from one block exponential.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    h : float
        Step length (may be a fraction of a grid step, for checks between samples).

    Returns
    -------
    A_d : ndarray, shape (n, n)
    B_d : ndarray, shape (n, m)
    """
    n, m = B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = A * h
    block[:n, n:] = B * h
    E = expm(block)
    return E[:n, :n], E[:n, n:]


def step_exact(
    A_d: FloatArray, B_d: FloatArray, q: FloatArray, X: FloatArray, u: FloatArray, U: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """One exact step with controls held: ``q⁺ = A_d q + B_d u``, ``X⁺ = A_d X + B_d U``."""
    return A_d @ q + B_d @ u, A_d @ X + B_d @ U


def vectorized_system(A: FloatArray, B: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``𝒜 = blkdiag(A, I_n ⊗ A)``, ``ℬ = blkdiag(B, I_n ⊗ B)`` for ``z = (q, vec X)`` (MATH §2)."""
    n, m = B.shape
    big_A = np.zeros((n + n * n, n + n * n))
    big_B = np.zeros((n + n * n, m + m * n))
    big_A[:n, :n] = A
    big_A[n:, n:] = np.kron(np.eye(n), A)
    big_B[:n, :m] = B
    big_B[n:, m:] = np.kron(np.eye(n), B)
    return big_A, big_B
