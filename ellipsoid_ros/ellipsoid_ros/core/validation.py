"""Boundary checks: each returns a clean float64 array or raises with what was expected and what came.

The ``name`` argument is put at the front of the message, so callers pass the field
(``"obstacles[1].configuration"``) or the topic and the message reads on its own.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import EllipsoidError

FloatArray = NDArray[np.float64]

#: Relative tolerance for symmetry, ``‖Q − Qᵀ‖ ≤ SYMMETRY_RTOL · max(1, ‖Q‖)``.
SYMMETRY_RTOL = 1e-9


def _as_float_array(value: Any, name: str, error: type[ValueError]) -> FloatArray:
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise error(f"{name}: expected numbers, got {value!r}") from None
    if not np.all(np.isfinite(array)):
        raise error(f"{name}: contains a non-finite number (NaN or inf)")
    return array


def check_scalar(
    value: Any,
    name: str,
    *,
    minimum: float | None = None,
    strict: bool = False,
    allow_inf: bool = False,
    error: type[ValueError] = EllipsoidError,
) -> float:
    """A finite float (or +inf if ``allow_inf``), optionally ``≥ minimum`` (``> minimum`` if ``strict``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise error(f"{name}: expected a number, got {value!r}")
    number = float(value)
    if np.isnan(number) or (np.isinf(number) and not (allow_inf and number > 0)):
        raise error(f"{name}: expected a finite number, got {number}")
    if minimum is not None:
        if strict and not number > minimum:
            raise error(f"{name}: expected a number > {minimum:g}, got {number:g}")
        if not strict and not number >= minimum:
            raise error(f"{name}: expected a number >= {minimum:g}, got {number:g}")
    return number


def check_vector(
    value: Any, name: str, dim: int | None = None, *, error: type[ValueError] = EllipsoidError
) -> FloatArray:
    """A finite vector of shape ``(dim,)``."""
    array = _as_float_array(value, name, error)
    if array.ndim != 1 or (dim is not None and array.shape[0] != dim):
        expected = f"({dim},)" if dim is not None else "(n,)"
        raise error(f"{name}: expected shape {expected}, got {array.shape}")
    return array


def check_matrix(
    value: Any,
    name: str,
    shape: tuple[int | None, int | None] | None = None,
    *,
    error: type[ValueError] = EllipsoidError,
) -> FloatArray:
    """A finite 2-D array, of ``shape`` if given (``None`` entries match any size)."""
    array = _as_float_array(value, name, error)
    if array.ndim != 2 or (
        shape is not None
        and any(want is not None and got != want for got, want in zip(array.shape, shape, strict=True))
    ):
        expected = "(" + ", ".join("n" if s is None else str(s) for s in (shape or (None, None))) + ")"
        raise error(f"{name}: expected shape {expected}, got {array.shape}")
    return array


def check_spd(
    value: Any, name: str, dim: int | None = None, *, error: type[ValueError] = EllipsoidError
) -> FloatArray:
    """A symmetric positive definite ``(dim, dim)`` matrix, returned exactly symmetrised."""
    array = check_matrix(value, name, (dim, dim), error=error)
    if array.shape[0] != array.shape[1]:
        raise error(f"{name}: expected a square matrix, got shape {array.shape}")
    scale = max(1.0, float(np.max(np.abs(array))))
    if np.max(np.abs(array - array.T)) > SYMMETRY_RTOL * scale:
        raise error(f"{name}: not symmetric")
    array = 0.5 * (array + array.T)
    eigenvalues = np.linalg.eigvalsh(array)
    if not eigenvalues[0] > 0.0:
        raise error(f"{name}: not positive definite (smallest eigenvalue {eigenvalues[0]:.3g})")
    return array


def check_shape_factor(
    value: Any, name: str, dim: int | None = None, *, error: type[ValueError] = EllipsoidError
) -> FloatArray:
    """A square shape factor ``X`` with ``det X > 0`` (MATH §1)."""
    array = check_matrix(value, name, (dim, dim), error=error)
    if array.shape[0] != array.shape[1]:
        raise error(f"{name}: expected a square matrix, got shape {array.shape}")
    if not np.linalg.det(array) > 0.0:
        raise error(f"{name}: shape factor must have a positive determinant")
    return array
