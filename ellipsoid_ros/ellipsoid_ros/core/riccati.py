"""The paper's method (MATH §4, §5): the Riccati equations (seed 16–18), Theorem 1, the closed loop.

The value function ``V(t, q, X) = qᵀPq + 2pᵀq + k + tr(XᵀSX) + 2tr(RᵀX) + m`` (seed 16)
separates into a centre part ``(P, p, k)`` and a shape part ``(S, R, m)``; both are
``n × n`` Riccati problems for the same plant ``(A, B)`` with different weights
(MATH §4). Three schemes compute them on the grid ``t_k = t0 + k h``:

``zoh`` (default, MATH §5b)
    The exact discrete dynamic programme of the zero-order-hold system: it minimises
    the sampled cost ``J_h`` exactly, so ``J_h`` along the closed loop equals
    ``V_0(q0, X0)`` to rounding. Escape (MATH §4) shows as a stage Hessian
    ``h α I + B_dᵀ P_{k+1} B_d`` that is not positive definite. For speed (the planner
    re-solves live) the recursion runs as a log-depth scan: with the time and the target
    terms as extra, uncontrolled states the quadratic and the linear part are one
    time-invariant Riccati recursion, whose step is a linear-fractional map, so all
    ``[P_k | L_k]`` come from powers of one ``4n × 4n`` matrix (by doubling), and the closed
    loop follows from the same powers. Every step of the result is checked against the
    one-step recursion and the closed loop against the dynamics; if a check fails, or a
    stage Hessian is not positive definite, the plain loop runs instead (and reports the escape).
``euler`` (the seed's Algorithm A1, MATH §5a)
    Explicit Euler in reverse time for the Riccati ODEs, then explicit Euler for (1), (2)
    with Theorem 1's controls. Warns (:class:`~.errors.CoarseStepWarning`) when the step
    is too coarse for the weights.
``rk4`` (MATH §5c)
    Classical Runge–Kutta in reverse time for the Riccati ODEs, a grid step split into
    equal substeps where the solution is stiff (a large ``λ`` at ``t1``: with ``λ = 1000``,
    ``h = 0.01`` plain RK4 is unstable); the arrays are reported on the grid. The closed
    loop holds Theorem 1's controls over each step and steps the state exactly (ZOH),
    which is the sampled-data system on which ``J_h`` is measured.

Internally the two parts run as one batch of two: index 0 is the centre (weight ``α``,
state weight ``−Γ = −Σ_b γ_b``), index 1 the shape (``β``, ``γ_X``); the centre's
``p`` rides as the first column of an ``n × n`` block, so ``[P | p 0 … 0]`` and
``[S | R]`` obey the same recursion and one numpy call serves both.
"""

from __future__ import annotations

import functools
import math
import threading
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .batched import prefix_compose
from .certificate import certify, unchecked_certificate
from .cost import sampled_cost
from .dynamics import discretize, vectorized_system
from .errors import CoarseStepWarning, NoSolutionError
from .results import SolveResult, Trajectory
from .scenario import Scenario
from .validation import FloatArray

__all__ = [
    "EULER_STIFFNESS_LIMIT",
    "RK4_SUBSTEP_LIMIT",
    "ZOH_SCHEMES",
    "PaperPolicy",
    "RiccatiEscapeError",
    "RiccatiSolution",
    "VectorizedRiccati",
    "closed_loop",
    "riccati_sweep",
    "riccati_vectorized",
    "solve_paper",
]

#: Explicit Euler warns when ``h · max_k ‖A − w⁻¹ B Bᵀ P_k‖₂`` exceeds this (MATH §5a, "well below 1").
EULER_STIFFNESS_LIMIT = 0.1

#: A stage Hessian counts as positive definite when ``λmin > _PD_RTOL · h w`` (``h w``: its floor).
_PD_RTOL = 1e-12

#: RK4 substeps keep ``h_sub · (2‖A‖_F + 2‖w⁻¹BBᵀ‖_F ‖P‖_F)`` at or below this.
RK4_SUBSTEP_LIMIT = 0.25

#: More substeps than this in one grid step means the solution is escaping (or absurdly stiff).
RK4_MAX_SUBSTEPS = 4096

_INTEGRATORS = ("euler", "zoh", "rk4")

#: ``zoh`` sweep implementations: ``auto`` tries the log-depth scan and falls back to the loop.
ZOH_SCHEMES = ("auto", "sequential")

#: The scan is accepted when, at every step and in every row, ``|[P | L]_k − Riccati([P | L]_{k+1})|``
#: is at most this times the row's terms (the sum over the row of ``|[P | L]_k|`` and of the
#: subtracted ``|(B_dᵀP_{k+1}A)ᵀK_k|``, which bound ``|hQ + AᵀP_{k+1}A|``).
ZOH_SCAN_RTOL = 1e-11

#: The scan's closed loop is kept when ``max_k |x_{k+1} − A_d x_k − B_d w_k| ≤ ROLLOUT_RTOL · max(1, max|x|)``
#: (``x`` the centre or the shape factor, ``w`` its control); the prefix scan of the other
#: integrators uses the same test on ``Y_{k+1} − F_k Y_k − e_k``.
ROLLOUT_RTOL = 1e-13


class RiccatiEscapeError(NoSolutionError):
    """The Riccati solution escapes (MATH §4): the cost is unbounded below, no minimum exists.

    Attributes
    ----------
    time : float
        The grid time at which the escape is detected (backward from ``t1``).
    part : str
        ``"center"`` (the obstacle weights ``γ_b``) or ``"shape"``.
    weights : dict[str, float]
        The weights involved, by the scenario's field names.
    """

    def __init__(self, message: str, *, time: float, part: str, weights: dict[str, float]) -> None:
        super().__init__(message)
        self.time = time
        self.part = part
        self.weights = weights


@dataclass(frozen=True)
class RiccatiSolution:
    """The Riccati arrays on the grid and the affine feedback gains of every step.

    Shapes use ``N`` steps. The value at grid point ``i`` is
    ``V_i(q, X) = qᵀP_i q + 2p_iᵀq + k_i + tr(XᵀS_i X) + 2tr(R_iᵀX) + m_i`` (seed 16):
    the discrete value function of MATH §5b for ``zoh``, the continuous one sampled on
    the grid for ``euler`` and ``rk4``. The controls on ``[t_i, t_{i+1})`` are
    ``u = −K_center[i] q − k_center[i]`` and ``U = −K_shape[i] X − k_shape[i]``; for
    ``euler``/``rk4`` these are Theorem 1's ``u* = −α⁻¹Bᵀ(P q + p)``,
    ``U* = −β⁻¹Bᵀ(S X + R)`` at ``t_i``, for ``zoh`` the discrete DP's
    ``K = H⁻¹B_dᵀP_{i+1}A_d``, ``k = H⁻¹B_dᵀp_{i+1}``.

    Attributes
    ----------
    integrator : str
    t : ndarray, shape (N + 1,)
    P, S : ndarray, shape (N + 1, n, n)
    p : ndarray, shape (N + 1, n)
    R : ndarray, shape (N + 1, n, n)
    k, m : ndarray, shape (N + 1,)
    K_center : ndarray, shape (N, m, n)
    k_center : ndarray, shape (N, m)
    K_shape, k_shape : ndarray, shape (N, m, n)
    stiffness : float
        ``h · max_i max(‖A − α⁻¹BBᵀP_i‖₂, ‖A − β⁻¹BBᵀS_i‖₂)`` for ``euler``/``rk4`` (what the
        Euler warning tests against :data:`EULER_STIFFNESS_LIMIT`); NaN for ``zoh``.
    A_d, B_d : ndarray or None
        The zero-order-hold matrices of one step (``zoh`` and ``rk4``).
    """

    integrator: str
    t: FloatArray
    P: FloatArray
    p: FloatArray
    k: FloatArray
    S: FloatArray
    R: FloatArray
    m: FloatArray
    K_center: FloatArray
    k_center: FloatArray
    K_shape: FloatArray
    k_shape: FloatArray
    stiffness: float = math.nan
    A_d: FloatArray | None = None
    B_d: FloatArray | None = None

    @property
    def steps(self) -> int:
        return int(self.K_center.shape[0])

    def value(self, index: int, q: FloatArray, X: FloatArray) -> float:
        """``V_i(q, X)`` at grid point ``index`` (seed 16)."""
        i = index
        return float(
            q @ self.P[i] @ q
            + 2.0 * self.p[i] @ q
            + self.k[i]
            + np.sum(X * (self.S[i] @ X))
            + 2.0 * np.sum(self.R[i] * X)
            + self.m[i]
        )

    def policy(self) -> PaperPolicy:
        """The feedback law of these gains (:class:`PaperPolicy`)."""
        h = float(self.t[1] - self.t[0])
        return PaperPolicy(
            t0=float(self.t[0]),
            h=h,
            K_center=self.K_center,
            k_center=self.k_center,
            K_shape=self.K_shape,
            k_shape=self.k_shape,
        )


@dataclass(frozen=True)
class PaperPolicy:
    """Theorem 1's feedback, zero-order held on the grid (implements :class:`~.results.Policy`).

    On ``[t_i, t_{i+1})`` the gains of step ``i`` apply: ``u = −K_center[i] q − k_center[i]``,
    ``U = −K_shape[i] X − k_shape[i]``. Before ``t0`` the first gains and from ``t1`` on
    the last gains (step ``N − 1``) are held.
    """

    t0: float
    h: float
    K_center: FloatArray
    k_center: FloatArray
    K_shape: FloatArray
    k_shape: FloatArray

    def index(self, t: float) -> int:
        """The step whose gains apply at ``t`` (clamped to ``0 … N − 1``)."""
        # A relative nudge so that t_i computed as t0 + i h lands on step i, not i − 1.
        i = math.floor((t - self.t0) / self.h + 1e-9)
        return min(max(i, 0), int(self.K_center.shape[0]) - 1)

    def control(self, t: float, q: FloatArray, X: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(u, U)`` with shapes ``(m,)`` and ``(m, n)`` at time ``t`` from state ``(q, X)``."""
        i = self.index(t)
        u = -(self.K_center[i] @ q + self.k_center[i])
        U = -(self.K_shape[i] @ X + self.k_shape[i])
        return np.asarray(u, dtype=np.float64), np.asarray(U, dtype=np.float64)


@dataclass(frozen=True)
class VectorizedRiccati:
    """The Riccati solution of the full vectorised system ``z = (q, vec X)`` (MATH §2, §4).

    ``V = zᵀ 𝒫 z + 2 𝓅ᵀ z + c``; shapes ``P (N + 1, d, d)``, ``p (N + 1, d)``, ``c (N + 1,)``
    with ``d = n + n²``. For the collapsed solution ``𝒫 = blkdiag(P, I_n ⊗ S)``,
    ``𝓅 = (p, vec R)``, ``c = k + m``.
    """

    integrator: str
    t: FloatArray
    P: FloatArray
    p: FloatArray
    c: FloatArray


# --------------------------------------------------------------------------- problem data


@dataclass(frozen=True)
class _Data:
    """The scenario in the batched layout (index 0 centre, 1 shape)."""

    n: int
    m: int
    N: int
    h: float
    t: FloatArray
    A: FloatArray
    B: FloatArray
    w: FloatArray  # (2,) control weights α, β
    state_weight: FloatArray  # (2,) −Γ, γ_X
    c_terminal: FloatArray  # (2,) λ_q ‖q_T‖², λ_X ‖X_T‖²
    scenario: Scenario = field(repr=False)

    @functools.cached_property
    def Z_terminal(self) -> FloatArray:
        """``(2, n, 2n)``: ``[λ_q I | −λ_q q_T e₁ᵀ]``, ``[λ_X I | −λ_X X_T]`` (the terminal ``[P | L]``)."""
        s, n = self.scenario, self.n
        target = s.require_target()
        w = s.weights
        I = np.eye(n)
        Z = np.zeros((2, n, 2 * n))
        Z[0, :, :n] = w.lambda_center * I
        Z[0, :, n] = -w.lambda_center * target.center
        Z[1, :, :n] = w.lambda_shape * I
        Z[1, :, n:] = -w.lambda_shape * target.shape
        return Z

    def forcing_polynomial(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """The forcing as polynomials in ``t − t0`` (see :func:`_forcing_polynomial`), for RK4 substeps."""
        return _forcing_polynomial(self)

    def forcing(self, times: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Linear and constant forcing at ``times``: ``C (T, 2, n, n)``, ``d (T, 2)``.

        ``C[:, 0, :, 0] = Σ_b γ_b q_b(t)``, ``C[:, 1] = −γ_X X_ref``,
        ``d[:, 0] = −Σ_b γ_b ‖q_b(t)‖²``, ``d[:, 1] = γ_X ‖X_ref‖²`` (seed 17, 18 right-hand sides).
        """
        s = self.scenario
        T = times.shape[0]
        C = np.zeros((T, 2, self.n, self.n))
        d = np.zeros((T, 2))
        for ob in s.obstacles:
            if ob.gamma == 0.0:
                continue
            qb = ob.center_at(times, s.t0)
            C[:, 0, :, 0] += ob.gamma * qb
            d[:, 0] -= ob.gamma * np.einsum("ti,ti->t", qb, qb)
        gx = s.weights.gamma_shape
        if gx != 0.0:
            X_ref = s.X_ref
            C[:, 1] = -gx * X_ref
            d[:, 1] = gx * float(np.sum(X_ref * X_ref))
        return C, d


def _forcing_polynomial(data: _Data) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """``[sI | C(t)] = Cz0 + s Cz1``, ``d(t) = d0 + s d1 + s² d2`` with ``s = t − t0`` (``q_b`` is affine)."""
    s = data.scenario
    n = data.n
    Cz0 = np.zeros((2, n, 2 * n))
    Cz1 = np.zeros((2, n, 2 * n))
    Cz0[:, :, :n] = data.state_weight[:, None, None] * np.eye(n)
    d0, d1, d2 = np.zeros(2), np.zeros(2), np.zeros(2)
    for ob in s.obstacles:
        g = ob.gamma
        Cz0[0, :, n] += g * ob.center
        Cz1[0, :, n] += g * ob.velocity
        d0[0] -= g * float(ob.center @ ob.center)
        d1[0] -= 2.0 * g * float(ob.center @ ob.velocity)
        d2[0] -= g * float(ob.velocity @ ob.velocity)
    gx = s.weights.gamma_shape
    if gx != 0.0:
        Cz0[1, :, n:] = -gx * s.X_ref
        d0[1] = gx * float(np.sum(s.X_ref * s.X_ref))
    return Cz0, Cz1, d0, d1, d2


def _data(scenario: Scenario) -> _Data:
    target = scenario.require_target()
    n, m, N = scenario.n, scenario.m, scenario.steps
    w = scenario.weights
    Gamma = float(sum(o.gamma for o in scenario.obstacles))
    qT, XT = target.center, target.shape
    c = np.array(
        [w.lambda_center * float(qT @ qT), w.lambda_shape * float(np.vdot(XT, XT))],
    )
    return _Data(
        n=n,
        m=m,
        N=N,
        h=scenario.h,
        t=scenario.times,
        A=scenario.A,
        B=scenario.B,
        w=np.array([w.alpha, w.beta]),
        state_weight=np.array([-Gamma, w.gamma_shape]),
        c_terminal=c,
        scenario=scenario,
    )


@dataclass(frozen=True)
class _Sweep:
    """Batched sweep output: ``Z (N+1, 2, n, 2n) = [P|L]``, ``c (N+1, 2)``, gains ``KK (N, 2, m, 2n)``.

    ``F (N, 2, n, n)``, ``e (N, 2, n, n)``: the closed-loop step ``Y_{k+1} = F_k Y_k + e_k``.
    """

    integrator: str
    Z: FloatArray
    c: FloatArray
    KK: FloatArray
    F: FloatArray
    e: FloatArray
    stiffness: float
    A_d: FloatArray | None
    B_d: FloatArray | None
    scheme: str = "sequential"


# --------------------------------------------------------------------------- escape and messages


def _obstacle_weights(scenario: Scenario) -> dict[str, float]:
    return {f"obstacle '{o.name}' gamma": o.gamma for o in scenario.obstacles if o.gamma != 0.0}


def _escape_error(data: _Data, part: int, k: int, how: str, magnitude: float = math.nan) -> NoSolutionError:
    """The error for a stage Hessian that is not positive definite at step ``k`` (one line).

    With obstacle weights (``Γ > 0``) the centre part can escape (MATH §4): a
    :class:`RiccatiEscapeError` naming the weights and the time. Without them (and always for
    the shape part, whose weights are nonnegative) it cannot, so the failure is rounding in a
    badly conditioned recursion: a plain :class:`NoSolutionError` that says so.
    """
    s = data.scenario
    t_k = float(data.t[k])
    before = s.t1 - t_k
    w = s.weights
    gamma_total = -float(data.state_weight[0])
    size = f" (‖P‖ reaches {magnitude:.3g}, so rounding may share the blame)" if magnitude > 1e12 else ""
    if part == 0 and gamma_total > 0.0:
        weights = _obstacle_weights(s)
        listed = ", ".join(f"{o.name!r} gamma={o.gamma:g}" for o in s.obstacles if o.gamma != 0.0)
        message = (
            f"{s.name}: Riccati escape (MATH §4): the obstacle weights gamma "
            f"(Γ = Σ gamma_b = {gamma_total:g}: "
            f"{listed}) make the centre cost unbounded below with alpha={w.alpha:g}, "
            f"lambda_center={w.lambda_center:g}: {how} at t={t_k:.6g} ({before:.6g} s before t1={s.t1:g})"
            f"{size}; lower weights.gamma_obstacle (or the obstacles' gamma), raise weights.alpha, "
            "or shorten the horizon"
        )
        weights.update({"gamma_total": gamma_total, "alpha": w.alpha, "lambda_center": w.lambda_center})
        return RiccatiEscapeError(message, time=t_k, part="center", weights=weights)
    which = "centre" if part == 0 else "shape"
    return NoSolutionError(
        f"{s.name}: the {which} Riccati recursion lost positive definiteness in rounding at t={t_k:.6g}: "
        f"its weights are nonnegative, so it cannot escape (MATH §4), but {how}"
        f"{size}; the plant is too unstable over this horizon for double precision: shorten the horizon"
    )


def _first_failure(H: FloatArray, scale: FloatArray, finite: FloatArray) -> tuple[int, int] | None:
    """The first step in backward time (largest ``k``) where a stage Hessian is not positive definite.

    ``H (N, 2, m, m)``, ``scale (2,)`` (the control weight: ``h w`` for the discrete Hessian,
    ``w`` for the continuous analogue), ``finite (N, 2)``. A Hessian fails when its smallest
    eigenvalue is at or below ``_PD_RTOL · scale``: with positive semidefinite weights it is at
    least ``scale``, and the escape drives it through zero (MATH §4, §5b).
    Returns ``(k, part)`` or ``None``.
    """
    Hs = np.where(np.isfinite(H), H, 0.0)
    Hs = 0.5 * (Hs + np.swapaxes(Hs, -1, -2))
    eig = np.linalg.eigvalsh(Hs)
    bad = (eig[..., 0] <= _PD_RTOL * scale[None, :]) | np.logical_not(finite)
    if not np.any(bad):
        return None
    ks, parts = np.nonzero(bad)
    j = int(np.argmax(ks))
    return int(ks[j]), int(parts[j])


# --------------------------------------------------------------------------- the sweeps


def _sweep_zoh(data: _Data, scheme: str = "auto") -> _Sweep | _Scan:
    """The exact discrete DP of MATH §5b: the log-depth scan, else (or when asked) the plain loop.

    ``scheme``: ``"auto"`` (scan, falling back to the loop when its residual check fails or a
    stage Hessian is not positive definite, so errors are always reported by the loop),
    ``"sequential"`` (the loop only).
    """
    if scheme not in ZOH_SCHEMES:
        raise ValueError(f"zoh_scheme: expected one of {', '.join(ZOH_SCHEMES)}, got {scheme!r}")
    if scheme == "auto":
        scan = _sweep_zoh_scan(data)
        if scan is not None:
            return scan
    return _sweep_zoh_sequential(data)


_DISCRETIZATIONS_LOCK = threading.Lock()
_DISCRETIZATIONS: dict[tuple[bytes, bytes, tuple[int, int], float], tuple[FloatArray, FloatArray]] = {}


def _discretize_cached(A: FloatArray, B: FloatArray, h: float) -> tuple[FloatArray, FloatArray]:
    """:func:`.dynamics.discretize`, remembered for the last few ``(A, B, h)``.

    A planner re-solves the same plant on the same step many times; the block matrix
    exponential is then the largest single cost of a ``zoh`` sweep. The arrays returned
    are read-only so that no caller can corrupt the memo.
    """
    key = (A.tobytes(), B.tobytes(), B.shape, float(h))
    hit = _DISCRETIZATIONS.get(key)
    if hit is None:
        A_d, B_d = discretize(A, B, h)
        A_d.setflags(write=False)
        B_d.setflags(write=False)
        hit = (A_d, B_d)
        with _DISCRETIZATIONS_LOCK:  # the planner solves in a worker thread
            if len(_DISCRETIZATIONS) >= 16:
                _DISCRETIZATIONS.pop(next(iter(_DISCRETIZATIONS)))
            _DISCRETIZATIONS[key] = hit
    return hit


# 2×2 and 3×3 adjugates as gathers from the row-major entries: adj_flat = M[a]·M[b] − M[c]·M[d].
_ADJ2 = (np.array([3, 1, 2, 0]), np.array([1.0, -1.0, -1.0, 1.0]))
_ADJ3 = tuple(
    np.array(index)
    for index in zip(
        *[
            (
                ((i + 1) % 3) * 3 + (j + 1) % 3,
                ((i + 2) % 3) * 3 + (j + 2) % 3,
                ((i + 1) % 3) * 3 + (j + 2) % 3,
                ((i + 2) % 3) * 3 + (j + 1) % 3,
            )
            for j in range(3)  # adj[j, i] = cofactor[i, j]; row-major position j·3 + i
            for i in range(3)
        ],
        strict=True,
    )
)


@functools.cache
def _eye(n: int) -> FloatArray:
    """``np.eye(n)``, read-only and made once."""
    eye = np.eye(n)
    eye.setflags(write=False)
    return eye


# The scan's per-step matrices are stored batch-last, ``(2, r, c, K)``: entry ``(i, j)`` of step
# ``k`` at ``[:, i, j, k]``, so that a product of ``K`` small matrices is one ``einsum`` whose inner
# loop runs along contiguous rows of ``K``, and an inverse a few elementwise operations on them
# (numpy's batched ``matmul`` makes one BLAS call per matrix: for the 2 × 2 by 2 × 4 products of
# the paper case, 101 of them per part, it takes about three times as long).


def _bmm(a: FloatArray, b: FloatArray, out: FloatArray | None = None) -> FloatArray:
    """``a (2, i, j, K) @ b (2, j, l, K) → (2, i, l, K)``, matrix by matrix along the last axis."""
    return np.asarray(np.einsum("pijk,pjlk->pilk", a, b, out=out), dtype=np.float64)


def _inv_small(M: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Inverses and determinants (``(2, K)``) of the batch-last ``M (2, r, r, K)``; adjugates for ``r ≤ 3``.

    Used only where a residual check follows, so the adjugate's weaker conditioning is caught
    (and a singular matrix, whose inverse has non-finite entries here, fails it).
    """
    r, K = M.shape[1], M.shape[-1]
    if r > 3:
        stack = np.moveaxis(M, -1, 1)
        try:
            inverse = np.asarray(np.moveaxis(np.linalg.inv(stack), 1, -1), dtype=np.float64)
            return inverse, np.asarray(np.linalg.det(stack), dtype=np.float64)
        except np.linalg.LinAlgError:
            return np.full(M.shape, np.nan), np.full((2, K), np.nan)
    if r == 1:
        return np.asarray(1.0 / M, dtype=np.float64), np.asarray(M[:, 0, 0], dtype=np.float64)
    flat = M.reshape(2, r * r, K)
    if r == 2:
        det = flat[:, 0] * flat[:, 3] - flat[:, 1] * flat[:, 2]
        adj = flat[:, _ADJ2[0]] * _ADJ2[1][:, None]
    else:
        a, b, c, d = _ADJ3
        adj = flat[:, a] * flat[:, b] - flat[:, c] * flat[:, d]
        det = np.sum(flat[:, :3] * adj[:, ::3], axis=1)
    adj /= det[:, None]
    return adj.reshape(M.shape), det


def _positive_definite(H: FloatArray, det: FloatArray, floor: FloatArray) -> bool:
    """Whether every batch-last ``H (2, r, r, K)`` is positive definite with a margin ``floor (2,)``.

    For ``r ≤ 3``: its LDLᵀ pivots, ratios of successive leading minors (the last one is
    ``det (2, K)``), are above ``floor``; for ``r > 3``: its smallest eigenvalue is. A non-finite
    entry fails either way.
    """
    r = H.shape[1]
    floor = floor[:, None]
    if r > 3:
        if not np.isfinite(H).all():  # (LAPACK's eigenvalue solver raises on NaN)
            return False
        return bool(np.all(np.linalg.eigvalsh(np.moveaxis(H, -1, 1))[..., 0] > floor))
    m1 = H[:, 0, 0]
    ok = m1 > floor  # NaN fails every comparison
    if r == 2:
        ok &= det > floor * m1
    elif r == 3:
        m2 = m1 * H[:, 1, 1] - H[:, 0, 1] * H[:, 1, 0]
        ok &= m2 > floor * m1
        ok &= det > floor * m2
    return bool(ok.all())


@dataclass(frozen=True)
class _Plant:
    """What the log-depth scan needs from ``(A, B, h)`` alone (memoised like the discretisation).

    The scan works with the augmented state ``z = (x, a)`` of ``D = 2n`` entries: ``x`` the
    centre or one column of the shape factor, ``a`` exogenous and uncontrolled, ``a⁺ = E a``:
    for the centre ``a = (1, t − t0, 0, …)`` (``E`` adds ``h`` to the time), for the shape
    ``a = e_c``, the column's unit vector (``E = I``). Index 0 of every stack is the centre, 1
    the shape. ``vec`` is row-major, so ``vec(L P R) = vec(P) @ kron(Lᵀ, R)``.
    """

    A_d: FloatArray
    B_d: FloatArray
    #: ``(2, 2D, D)``: ``[A_aug⁻ᵀ; G A_aug⁻ᵀ]`` with ``B_dB_dᵀ`` for ``G`` (divided by ``h w`` per call).
    left: FloatArray
    #: ``(2, D, D)``: ``A_aug``.
    A_aug: FloatArray
    #: ``(2, nD + mD + m², nD)``: ``vec(P̂_{k+1}) ↦ [vec(−A_dᵀP_{k+1}A_aug); vec(B_dᵀP_{k+1}A_aug);
    #: vec(B_dᵀP_{k+1}B̃)]`` on the rows ``x`` of ``P_aug`` (``B̃ = [B_d; 0]``): ``P̂`` as computed,
    #: ``P`` with its block ``xx`` symmetrised.
    sandwich: FloatArray
    #: ``−B_d``.
    neg_B_d: FloatArray


@functools.cache
def _row_symmetriser(n: int) -> FloatArray:
    """``vec(P̂) ↦ vec(P)`` on the rows ``x`` (``n × 2n``) of ``P_aug``: ``xx`` symmetrised, ``xa`` kept."""
    D = 2 * n
    sym = np.zeros((n, D, n, D))
    for i in range(n):
        for j in range(D):
            if j < n:
                sym[i, j, i, j] += 0.5
                sym[j, i, i, j] += 0.5
            else:
                sym[i, j, i, j] = 1.0
    flat: FloatArray = sym.reshape(n * D, n * D)
    flat.setflags(write=False)
    return flat


def _kron(a: FloatArray, b: FloatArray) -> FloatArray:
    """``np.kron`` of two matrices, without its general-purpose overhead."""
    out = a[:, None, :, None] * b[None, :, None, :]
    return np.asarray(out.reshape(a.shape[0] * b.shape[0], a.shape[1] * b.shape[1]), dtype=np.float64)


_PLANTS_LOCK = threading.Lock()
_PLANTS: dict[tuple[bytes, bytes, tuple[int, int], float], _Plant] = {}


def _plant_cached(A: FloatArray, B: FloatArray, h: float) -> _Plant:
    """:class:`_Plant` for ``(A, B, h)``, remembered for the last few (as :func:`_discretize_cached`)."""
    key = (A.tobytes(), B.tobytes(), B.shape, float(h))
    hit = _PLANTS.get(key)
    if hit is not None:
        return hit
    A_d, B_d = _discretize_cached(A, B, h)
    n, m = B_d.shape
    D, nD = 2 * n, 2 * n * n
    A_aug = np.zeros((2, D, D))
    A_aug[:, :n, :n] = A_d
    A_aug[:, n:, n:] = np.eye(n)
    A_aug[0, n + 1, n] = h
    with np.errstate(all="ignore"):
        A_aug_inv = np.linalg.inv(A_aug)
    left = np.zeros((2, 2 * D, D))
    left[:, :D] = np.swapaxes(A_aug_inv, -1, -2)
    left[:, D : D + n, :n] = (B_d @ B_d.T) @ A_aug_inv[0, :n, :n].T
    B_aug = np.zeros((D, m))
    B_aug[:n] = B_d
    sym = _row_symmetriser(n)
    sandwich = np.zeros((2, nD, nD + m * D + m * m))
    for part, Aa in enumerate(A_aug):
        sandwich[part] = sym @ np.concatenate([-_kron(A_d, Aa), _kron(B_d, Aa), _kron(B_d, B_aug)], axis=1)
    plant = _Plant(
        A_d=A_d,
        B_d=B_d,
        left=left,
        A_aug=A_aug,
        sandwich=np.ascontiguousarray(np.swapaxes(sandwich, 1, 2)),
        neg_B_d=-B_d,
    )
    for array in (plant.left, plant.A_aug, plant.sandwich, plant.neg_B_d):
        array.setflags(write=False)
    with _PLANTS_LOCK:
        if len(_PLANTS) >= 16:
            _PLANTS.pop(next(iter(_PLANTS)))
        _PLANTS[key] = plant
    return plant


def _augmented_weights(data: _Data) -> tuple[FloatArray, FloatArray]:
    """Stage weight ``h Q_aug`` (``(2, D, D)``) and the rows ``x`` of the terminal weight (``(2, n, D)``).

    Centre, ``a = (1, s)`` with ``s = t − t0``: ``−Σ_b h γ_b ‖q − c_b − s v_b‖²`` and ``λ_q ‖q − q_T‖²``;
    shape, ``a = e_c``: ``h γ_X ‖x − X_ref e_c‖²`` and ``λ_X ‖x − X_T e_c‖²``.
    """
    s = data.scenario
    n, h = data.n, data.h
    D = 2 * n
    w = s.weights
    target = s.require_target()
    C0, C1 = [0.0] * n, [0.0] * n
    d0 = d1 = d2 = 0.0
    for ob in s.obstacles:
        g = h * ob.gamma
        if g == 0.0:
            continue
        c, v = ob.center.tolist(), ob.velocity.tolist()
        for i in range(n):
            C0[i] += g * c[i]
            C1[i] += g * v[i]
            d0 -= g * c[i] * c[i]
            d1 -= g * c[i] * v[i]
            d2 -= g * v[i] * v[i]
    hG = h * float(data.state_weight[0])
    pad = [0.0] * (n - 2)
    centre = [[hG if i == j else 0.0 for j in range(n)] + [C0[i], C1[i], *pad] for i in range(n)]
    centre.append([*C0, d0, d1, *pad])
    centre.append([*C1, d1, d2, *pad])
    centre.extend([[0.0] * D] * (n - 2))
    hQ = np.empty((2, D, D))
    hQ[0] = centre
    J = np.empty((n, D))  # ‖J (x, e_c)‖² = ‖x − X e_c‖²
    J[:, :n] = _eye(n)
    J[:, n:] = -s.X_ref
    np.matmul(J.T, J * (h * w.gamma_shape), out=hQ[1])
    lq = w.lambda_center
    Lam = np.empty((2, n, D))
    Lam[0] = [
        [lq if i == j else 0.0 for j in range(n)] + [-lq * qi, *([0.0] * (n - 1))]
        for i, qi in enumerate(target.center.tolist())
    ]
    J[:, n:] = -target.shape
    np.multiply(J, w.lambda_shape, out=Lam[1])
    return hQ, Lam


@dataclass(frozen=True)
class _Scan:
    """The log-depth scan's output: the solution, the closed loop (``None`` if its check failed), ``V_0``."""

    solution: RiccatiSolution
    trajectory: Trajectory | None
    value: float
    integrator: str = "zoh"
    scheme: str = "scan"
    stiffness: float = math.nan


def _sweep_zoh_scan(data: _Data) -> _Scan | None:
    """The discrete DP of MATH §5b in ``O(log N)`` numpy calls; ``None`` when it cannot vouch for it.

    The obstacle and target terms are affine in ``(1, t − t0)`` (the shape's in the column's unit
    vector), so with those as extra, uncontrolled states ``a`` (:class:`_Plant`) the DP is one
    time-invariant Riccati recursion for ``P_aug`` (``D × D``, ``D = 2n``): ``V_k(x) = (x, a_k)ᵀ
    P_aug,k (x, a_k)``, whose rows ``x`` are ``[P_k | L_k]`` (the quadratic and the linear part).
    With ``A_d`` invertible its step is the linear-fractional map ``P = hQ + A_augᵀ P'(I + G P')⁻¹
    A_aug`` (``G = B̃B̃ᵀ/(h w)``, Woodbury), so ``P_aug,k = Y X⁻¹`` with ``[X; Y] = 𝐌^{N−k}[I; Λ]``,
    ``𝐌 = [[A⁻¹, A⁻¹G], [hQ A⁻¹, hQ A⁻¹G + Aᵀ]]``: all powers by doubling, and only the rows ``x``
    of ``[Xᵀ | Yᵀ]`` are needed, since ``X`` is block triangular: ``[P | L] = X_xx⁻ᵀ (Y_x)ᵀ``. The
    constants ``k, m`` (seed 18) are the backward sums of their increments, as in the loop. The
    closed loop is ``x_{k+1} = F_k x_k + e_k`` with ``F_k = X_xx,k+1 X_xx,k⁻¹`` and ``e_k = −B_d k_k``,
    summed by variation of constants. The result is accepted only if every step satisfies the
    one-step recursion of ``[P | L]`` to ``ZOH_SCAN_RTOL`` (row by row, relative to that row's
    terms) and every stage Hessian is positive definite; otherwise the caller runs the plain loop
    (which also reports an escape). The closed loop is kept if it satisfies the dynamics with the
    reported controls to ``ROLLOUT_RTOL``; else ``trajectory`` is ``None`` (and the caller steps it).
    """
    n, m, N, h = data.n, data.m, data.N, data.h
    D, nD = 2 * n, 2 * n * n
    pl = _plant_cached(data.A, data.B, h)
    hw = h * data.w
    hQ, Lam = _augmented_weights(data)
    s = data.scenario
    with np.errstate(all="ignore"):
        # 𝐌ᵀ = [[A⁻ᵀ, A⁻ᵀhQ], [GA⁻ᵀ, GA⁻ᵀhQ + A]] (all blocks augmented).
        MT = np.empty((2, 2 * D, 2 * D))
        MT[:, :, :D] = pl.left
        MT[:, D : D + n, :n] /= hw[:, None, None]
        np.matmul(MT[:, :, :D], hQ, out=MT[:, :, D:])
        MT[:, D:, D:] += pl.A_aug
        # V[:, i, :, k]: the row x_i of [Xᵀ | Yᵀ] at grid point k, as a column (batch-last, see
        # _bmm); 𝐌 applied to every column at once, doubling from k = N down.
        V = np.zeros((2, n, 2 * D, N + 1))
        V[:, :, :n, N] = _eye(n)
        V[:, :, D:, N] = Lam
        L, power = 1, np.swapaxes(MT, -1, -2)
        while L <= N:
            lo = max(0, N - 2 * L + 1)
            np.matmul(power[:, None], V[..., lo + L :], out=V[..., lo : N - L + 1])
            L *= 2
            if L <= N:
                power = power @ power
        Xi_T, _ = _inv_small(V[:, :, :n])  # X_xx⁻ᵀ
        Ph = _bmm(Xi_T, V[:, :, D:])  # P̂: [P | L]_k as computed
        Ps = Ph.copy()  # [P | L]_k with P symmetrised
        np.add(Ph[:, :, :n], np.swapaxes(Ph[:, :, :n], 1, 2), out=Ps[:, :, :n])
        Ps[:, :, :n] *= 0.5
        # Column k: −(A_dᵀ P A_aug)_x, B_dᵀ P A_aug, B_dᵀ P B̃ at P = P_aug,k+1, one GEMM per part.
        out = np.matmul(pl.sandwich, Ph[..., 1:].reshape(2, nD, N))
        out[:, nD + m * D :: m + 1] += hw[:, None, None]  # the diagonal of H
        BPA = out[:, nD : nD + m * D].reshape(2, m, D, N)  # B_dᵀ P_{k+1} A_aug
        H = out[:, nD + m * D :].reshape(2, m, m, N)  # h w I + B_dᵀ P_{k+1} B_d
        H_inv, det = _inv_small(H)
        if not _positive_definite(H, det, _PD_RTOL * hw):
            return None
        K = _bmm(H_inv, BPA)  # (2, m, D, N): u = −K (x, a)
        C = _bmm(np.swapaxes(BPA, 1, 2), K)  # (B̃ᵀP'A)ᵀ K
        # [P | L]_k = (hQ + A_augᵀ P_aug,k+1 A_aug)_x − C_x, row by row relative to the row's terms.
        residual = out[:, :nD].reshape(2, n, D, N) - hQ[:, :n, :, None]
        residual += Ps[..., :N]
        residual += C[:, :n]
        np.abs(residual, out=residual)
        scale = np.abs(C[:, :n])
        scale += np.abs(Ps[..., :N])
        row_scale = np.sum(scale, axis=2)
        row_scale *= ZOH_SCAN_RTOL
        finite = math.isfinite(float(row_scale.sum()))
        if not (finite and (residual <= row_scale[:, :, None]).all()):
            return None

        ts = data.t - s.t0
        # Constants: c_k = c_{k+1} + a_kᵀ (hQ_aa − C_aa,k) a_k (for the shape, the trace).
        increments = np.empty((2, N + 1))
        increments[:, N] = data.c_terminal
        t = ts[:N]
        q00, q01, q11 = float(hQ[0, n, n]), float(hQ[0, n, n + 1]), float(hQ[0, n + 1, n + 1])
        inc = increments[0, :N]
        np.multiply(C[0, n + 1, n + 1], t, out=inc)
        inc += 2.0 * C[0, n, n + 1]
        inc *= t
        inc += C[0, n, n]
        if q01 != 0.0 or q11 != 0.0:  # a moving obstacle: d(s) = d0 + d1 s + d2 s²
            inc -= t * (2.0 * q01 + t * q11)
        np.subtract(q00, inc, out=inc)
        inc = increments[1, :N]
        np.add(C[1, n, n], C[1, n + 1, n + 1], out=inc)
        for i in range(n + 2, D):
            inc += C[1, i, i]
        np.subtract(sum(hQ[1, n:, n:].diagonal().tolist()), inc, out=inc)
        constants = np.cumsum(increments[:, ::-1], axis=1)[:, ::-1]

        # Feed-forward k_k = K_a a_k: the centre's in column 0 (a = (1, s)), the shape's K_a (a = e_c).
        kff = np.zeros((2, m, n, N))
        k_center = kff[0, :, 0]
        np.multiply(K[0, :, n + 1], t, out=k_center)
        k_center += K[0, :, n]
        kff[1] = K[1, :, n:]
        e = np.matmul(pl.neg_B_d, kff.reshape(2, m, n * N)).reshape(2, n, n, N)  # −B_d k
        # x_k = X_xx,k (X_xx,0⁻¹ x_0 + Σ_{i<k} X_xx,i+1⁻¹ e_i)
        Xi = np.swapaxes(Xi_T, 1, 2)
        acc = np.empty((2, n, n, N + 1))
        # z0 = (x0, 2 a0): for the centre x0 = q0 e_1ᵀ, a0 = e_1 e_1ᵀ; for the shape x0 = X0, a0 = I.
        z0 = np.zeros((2, D, n))
        z0[0, :n, 0] = s.q0
        z0[0, n, 0] = 2.0
        z0[1, :n] = s.X0
        z0[1, n:] = 2.0 * _eye(n)
        x0 = z0[:, :n]
        np.matmul(Xi[..., 0], x0, out=acc[..., 0])
        _bmm(Xi[..., 1:], e, out=acc[..., 1:])
        np.cumsum(acc, axis=-1, out=acc)
        x = _bmm(np.swapaxes(V[:, :, :n], 1, 2), acc)
        W = _bmm(K[:, :, :n], x[..., :N])
        W += kff
        np.negative(W, out=W)
        # The closed loop must start at x0 and satisfy x_{k+1} = A_d x_k + B_d w_k with the
        # controls reported.
        step = np.matmul(pl.A_d, x.reshape(2, n, n * (N + 1))).reshape(2, n, n, N + 1)[..., :N]
        step += np.matmul(pl.B_d, W.reshape(2, m, n * N)).reshape(2, n, n, N)
        step -= x[..., 1:]
        miss = max(float(np.abs(step).max()), float(np.abs(x[..., 0] - x0).max()))
        size = float(np.abs(x).max())
        exact = math.isfinite(size) and miss <= ROLLOUT_RTOL * max(size, 1.0)
        # V_0 = tr(x0ᵀ P x0) + 2 tr(x0ᵀ L a0) + c_0, summed over the two parts.
        value = float(np.vdot(x0, np.matmul(Ps[..., 0], z0))) + float(constants[:, 0].sum())

    # Back to step-first layouts for the tables.
    Pc, Px = Ps.transpose(0, 3, 1, 2).copy()
    KA = K.transpose(0, 3, 1, 2).copy()
    solution = RiccatiSolution(
        integrator="zoh",
        t=data.t,
        P=Pc[:, :, :n],
        p=Pc[:, :, n] + ts[:, None] * Pc[:, :, n + 1],
        k=constants[0],
        S=Px[:, :, :n],
        R=Px[:, :, n:],
        m=constants[1],
        K_center=KA[0, :, :, :n],
        k_center=np.ascontiguousarray(k_center.T),
        K_shape=KA[1, :, :, :n],
        k_shape=KA[1, :, :, n:],
        A_d=pl.A_d,
        B_d=pl.B_d,
    )
    trajectory = None
    if exact:
        trajectory = Trajectory(
            t=data.t,
            q=np.ascontiguousarray(x[0, :, 0].T),
            X=x[1].transpose(2, 0, 1).copy(),
            u=np.ascontiguousarray(W[0, :, 0].T),
            U=W[1].transpose(2, 0, 1).copy(),
        )
    return _Scan(solution, trajectory, value)


def _sweep_zoh_sequential(data: _Data) -> _Sweep:
    """The exact discrete DP of MATH §5b (seed 16–18 in discrete time): one small step per grid point."""
    n, m, N, h = data.n, data.m, data.N, data.h
    A_d, B_d = _discretize_cached(data.A, data.B, h)
    A_dT = np.ascontiguousarray(A_d.T)
    B_dT = np.ascontiguousarray(B_d.T)
    I = np.eye(n)
    # G @ Dm = [B_dᵀP A_d | B_dᵀL | B_dᵀP B_d] from G = B_dᵀ[P | L] in one product.
    Dm = np.zeros((2 * n, 2 * n + m))
    Dm[:n, :n] = A_d
    Dm[n:, n : 2 * n] = I
    Dm[:n, 2 * n :] = B_d
    Dz = np.zeros((2 * n, 2 * n))  # [P | L] @ Dz = [P A_d | L]
    Dz[:n, :n] = A_d
    Dz[n:, n:] = I
    hW = h * data.w[:, None, None] * np.eye(m)[None, :, :]
    C, d = data.forcing(data.t[:-1])
    Cst = np.zeros((N, 2, n, 2 * n))
    Cst[:, :, :, :n] = h * data.state_weight[None, :, None, None] * I
    Cst[:, :, :, n:] = h * C

    Z = np.empty((N + 1, 2, n, 2 * n))
    Z[N] = data.Z_terminal
    G2 = np.zeros((N, 2, m, 2 * n + m))
    KK = np.zeros((N, 2, m, 2 * n))
    G = np.empty((2, m, 2 * n))
    Y = np.empty((2, n, 2 * n))
    failed = -1
    with np.errstate(all="ignore"):
        for k in range(N - 1, -1, -1):
            Zn = Z[k + 1]
            np.matmul(B_dT, Zn, out=G)
            g2 = G2[k]
            np.matmul(G, Dm, out=g2)
            try:
                KK[k] = np.linalg.solve(g2[:, :, 2 * n :] + hW, g2[:, :, : 2 * n])
            except np.linalg.LinAlgError:
                failed = k
                break
            np.matmul(Zn, Dz, out=Y)
            zk = Z[k]
            np.matmul(A_dT, Y, out=zk)
            zk -= np.swapaxes(g2[:, :, :n], -1, -2) @ KK[k]
            zk += Cst[k]
    H = G2[:, :, :, 2 * n :] + hW
    finite = np.all(np.isfinite(Z[:N]), axis=(-1, -2)) & np.all(np.isfinite(KK), axis=(-1, -2))
    if failed >= 0:
        finite[: failed + 1] = False
    fail = _first_failure(H, h * data.w, finite)
    if fail is not None:
        k, part = fail
        with np.errstate(all="ignore"):
            magnitude = float(np.nanmax(np.abs(Z[k + 1, part, :, :n])))
        how = "the stage Hessian h·w·I + B_dᵀ P B_d is not positive definite"
        raise _escape_error(data, part, k, how, magnitude)
    # The recursion is symmetric in exact arithmetic; remove the rounding asymmetry of the stored P, S.
    P = Z[:, :, :, :n]
    P[...] = 0.5 * (P + np.swapaxes(P, -1, -2))
    # Constants k, m (seed 18): c_k = c_{k+1} + h d_k − tr(L_{k+1}ᵀ B_d kff_k), summed backwards.
    trace = np.einsum("kbij,kbij->kb", G2[:, :, :, n : 2 * n], KK[:, :, :, n:])
    increments = h * d - trace
    c = np.empty((N + 1, 2))
    c[N] = data.c_terminal
    c[:N] = data.c_terminal[None, :] + np.cumsum(increments[::-1], axis=0)[::-1]
    F = A_d[None, None] - B_d[None, None] @ KK[:, :, :, :n]
    e = -(B_d[None, None] @ KK[:, :, :, n:])
    return _Sweep("zoh", Z, c, KK, F, e, math.nan, A_d, B_d)


def _rhs(
    Z: FloatArray, A: FloatArray, AT: FloatArray, Gw: FloatArray, Cz: FloatArray, d: FloatArray, n: int
) -> tuple[FloatArray, FloatArray]:
    """Reverse-time right-hand sides ``(−Ż, −ċ)`` of seed 16–18 for the batch ``Z = [P | L]``.

    ``−Ṗ = PA + AᵀP − P G P + s I``, ``−L̇ = (A − G P)ᵀ L + C``, ``−ċ = −tr(Lᵀ G L) + d``
    with ``G = w⁻¹ B Bᵀ`` per part; ``Cz = [s I | C]``.
    """
    P = Z[:, :, :n]
    GZ = Gw @ Z
    dZ = AT @ Z - P @ GZ + Cz
    dZ[:, :, :n] += P @ A
    dc = d - np.einsum("bij,bij->b", Z[:, :, n:], GZ[:, :, n:])
    return dZ, dc


def _sweep_continuous(data: _Data, integrator: str) -> _Sweep:
    """Explicit Euler (Algorithm A1) or RK4 in reverse time for the Riccati ODEs (MATH §5a, §5c).

    RK4 splits a grid step into the fewest equal substeps with
    ``h_sub · (2‖A‖ + 2‖G P‖) ≤ RK4_SUBSTEP_LIMIT`` (norms Frobenius, ``P`` at the step's
    start), so the stiff start that a large ``λ`` causes is resolved; on non-stiff problems
    that is one substep and the scheme is plain RK4 on the grid. Euler never substeps: it
    is the seed's scheme, and it warns instead.
    """
    n, N, h = data.n, data.N, data.h
    A, B = data.A, data.B
    AT = np.ascontiguousarray(A.T)
    BBT = B @ B.T
    Gw = BBT[None, :, :] / data.w[:, None, None]
    G_norm = np.linalg.norm(Gw, axis=(-2, -1))
    A_norm = float(np.linalg.norm(A))
    I = np.eye(n)
    t = data.t
    Cz0, Cz1, d0, d1, d2 = data.forcing_polynomial()
    t0 = data.scenario.t0

    def cz(tk: float) -> FloatArray:
        return Cz0 + (tk - t0) * Cz1

    def dd(tk: float) -> FloatArray:
        s = tk - t0
        return d0 + s * (d1 + s * d2)

    Z = np.empty((N + 1, 2, n, 2 * n))
    c = np.empty((N + 1, 2))
    Z[N] = data.Z_terminal
    c[N] = data.c_terminal
    broke = -1
    with np.errstate(all="ignore"):
        for k in range(N - 1, -1, -1):
            z, cc = Z[k + 1], c[k + 1]
            t_hi = float(t[k + 1])
            if integrator == "euler":
                # Seed Algorithm A1: the right-hand side at the known point t_{k+1}.
                dz, dc = _rhs(z, A, AT, Gw, cz(t_hi), dd(t_hi), n)
                Z[k] = z + h * dz
                c[k] = cc + h * dc
                continue
            rate = 2.0 * A_norm + 2.0 * float(np.max(G_norm * np.linalg.norm(z[:, :, :n], axis=(-2, -1))))
            if not math.isfinite(rate):
                broke = k
                break
            substeps = max(1, math.ceil(h * rate / RK4_SUBSTEP_LIMIT))
            if substeps > RK4_MAX_SUBSTEPS:
                broke = k
                break
            hs = h / substeps
            for j in range(substeps):
                ta = t_hi - j * hs
                tm, tb = ta - 0.5 * hs, ta - hs
                c_mid, d_mid = cz(tm), dd(tm)
                k1z, k1c = _rhs(z, A, AT, Gw, cz(ta), dd(ta), n)
                k2z, k2c = _rhs(z + 0.5 * hs * k1z, A, AT, Gw, c_mid, d_mid, n)
                k3z, k3c = _rhs(z + 0.5 * hs * k2z, A, AT, Gw, c_mid, d_mid, n)
                k4z, k4c = _rhs(z + hs * k3z, A, AT, Gw, cz(tb), dd(tb), n)
                z = z + (hs / 6.0) * (k1z + 2.0 * k2z + 2.0 * k3z + k4z)
                cc = cc + (hs / 6.0) * (k1c + 2.0 * k2c + 2.0 * k3c + k4c)
            Z[k] = z
            c[k] = cc
        if broke >= 0:
            Z[: broke + 1] = np.nan
            c[: broke + 1] = np.nan
        P = Z[:, :, :, :n]
        P[...] = 0.5 * (P + np.swapaxes(P, -1, -2))
        closed = A[None, None] - Gw[None] @ P
    finite_rows = np.all(np.isfinite(Z), axis=(-1, -2)) & np.all(np.isfinite(c), axis=-1)[:, None]
    # The continuous analogue of the stage Hessian (MATH §5b): w I + h Bᵀ P_k B ≻ 0 on the grid.
    with np.errstate(all="ignore"):
        Hc = data.w[:, None, None] * np.eye(data.m) + h * (B.T[None, None] @ P[:N] @ B[None, None])
    fail = _first_failure(Hc, data.w, finite_rows[:N])
    norms = np.linalg.norm(np.where(np.isfinite(closed), closed, 0.0), ord=2, axis=(-2, -1))
    if fail is None:
        rate = float(np.max(norms))
    else:  # the arrays are garbage: judge the step by the terminal weights
        rate = float(np.max(norms[N]))
    stiffness = h * rate

    if integrator == "euler" and stiffness > EULER_STIFFNESS_LIMIT:
        scheme = "explicit Euler (integrator euler, the seed's Algorithm A1)"
        warnings.warn(_coarse_message(data, scheme, stiffness, rate), CoarseStepWarning, 4)
    if fail is not None:
        try:
            _sweep_zoh_sequential(data)
        except RiccatiEscapeError:
            how = f"the {integrator} Riccati sweep blows up (w I + h Bᵀ P B not positive definite)"
            raise _escape_error(data, 0, fail[0], how) from None
        raise NoSolutionError(
            f"{data.scenario.name}: the {integrator} Riccati sweep diverged at "
            f"t={float(data.t[fail[0]]):.6g} "
            f"although the problem has a solution (the zoh scheme finds one): "
            + _coarse_message(data, f"integrator {integrator}", stiffness, rate)
        )

    KK = (B.T[None, None] @ Z[:N]) / data.w[None, :, None, None]
    if integrator == "euler":
        F = I[None, None] + h * (A[None, None] - B[None, None] @ KK[:, :, :, :n])
        e = -h * (B[None, None] @ KK[:, :, :, n:])
        return _Sweep("euler", Z, c, KK, F, e, stiffness, None, None)
    A_d, B_d = _discretize_cached(A, B, h)
    F = A_d[None, None] - B_d[None, None] @ KK[:, :, :, :n]
    e = -(B_d[None, None] @ KK[:, :, :, n:])
    return _Sweep("rk4", Z, c, KK, F, e, stiffness, A_d, B_d)


def _coarse_message(data: _Data, scheme: str, stiffness: float, rate: float) -> str:
    s = data.scenario
    h_max = EULER_STIFFNESS_LIMIT / rate if rate > 0 else math.inf
    steps_min = math.ceil((s.t1 - s.t0) / h_max) if math.isfinite(h_max) else s.steps
    others = "zoh" if "rk4" in scheme else "zoh or rk4"
    return (
        f"{scheme} with step h={data.h:g} is too coarse for the weights (alpha={s.weights.alpha:g}, "
        f"beta={s.weights.beta:g}, lambda_center={s.weights.lambda_center:g}, "
        f"lambda_shape={s.weights.lambda_shape:g}): h·max‖A − w⁻¹BBᵀP‖₂ = {stiffness:.3g} "
        f"(should stay below {EULER_STIFFNESS_LIMIT:g}, MATH §5a); use integrator {others}, "
        f"or a step below {h_max:.3g} (time.steps >= {steps_min})"
    )


def _sweep(
    scenario: Scenario, integrator: str | None = None, zoh_scheme: str = "auto"
) -> tuple[_Data, _Sweep | _Scan]:
    integrator = integrator or scenario.integrator
    if integrator not in _INTEGRATORS:
        raise ValueError(f"integrator: expected one of {', '.join(_INTEGRATORS)}, got {integrator!r}")
    data = _data(scenario)
    if integrator == "zoh":
        return data, _sweep_zoh(data, zoh_scheme)
    return data, _sweep_continuous(data, integrator)


def _solution(data: _Data, sw: _Sweep | _Scan) -> RiccatiSolution:
    if isinstance(sw, _Scan):
        return sw.solution
    n = data.n
    Z, KK = sw.Z, sw.KK
    return RiccatiSolution(
        integrator=sw.integrator,
        t=data.t,
        P=Z[:, 0, :, :n],
        p=Z[:, 0, :, n],
        k=sw.c[:, 0],
        S=Z[:, 1, :, :n],
        R=Z[:, 1, :, n:],
        m=sw.c[:, 1],
        K_center=KK[:, 0, :, :n],
        k_center=KK[:, 0, :, n],
        K_shape=KK[:, 1, :, :n],
        k_shape=KK[:, 1, :, n:],
        stiffness=sw.stiffness,
        A_d=sw.A_d,
        B_d=sw.B_d,
    )


def _rollout(data: _Data, sw: _Sweep | _Scan) -> Trajectory:
    if isinstance(sw, _Scan):
        if sw.trajectory is not None:
            return sw.trajectory
        sw = _gains_sweep(data, sw.solution)
    n, N = data.n, data.N
    s = data.scenario
    Y = np.zeros((N + 1, 2, n, n))
    Y[0, 0, :, 0] = s.q0
    Y[0, 1] = s.X0
    F, e = sw.F, sw.e
    with np.errstate(all="ignore"):
        # Y_{k+1} = F_k Y_k + e_k for all k at once (prefix scan), kept if it satisfies every step.
        Ms, bs = prefix_compose(F, e)
        Y[1:] = Ms @ Y[0] + bs
        residual = Y[1:] - (F @ Y[:-1] + e)
        scale = float(np.max(np.abs(Y)))
        exact = math.isfinite(scale) and float(np.max(np.abs(residual))) <= ROLLOUT_RTOL * max(scale, 1.0)
        if not exact:
            for k in range(N):
                y = Y[k + 1]
                np.matmul(F[k], Y[k], out=y)
                y += e[k]
    W = -(sw.KK[:, :, :, :n] @ Y[:N] + sw.KK[:, :, :, n:])
    return Trajectory(
        t=data.t,
        q=np.ascontiguousarray(Y[:, 0, :, 0]),
        X=np.ascontiguousarray(Y[:, 1]),
        u=np.ascontiguousarray(W[:, 0, :, 0]),
        U=np.ascontiguousarray(W[:, 1]),
    )


# --------------------------------------------------------------------------- public functions


def riccati_sweep(
    scenario: Scenario, integrator: str | None = None, *, zoh_scheme: str = "auto"
) -> RiccatiSolution:
    """Solve the Riccati equations of MATH §4 (seed 16–18) backward from ``t1`` on the scenario's grid.

    Parameters
    ----------
    scenario : Scenario
        Needs a target. ``A (n, n)``, ``B (n, m)``, any ``n ≥ 2``; obstacles may move.
    integrator : {"zoh", "euler", "rk4"}, optional
        Default ``scenario.integrator`` (MATH §5).
    zoh_scheme : {"auto", "sequential"}
        How ``zoh`` runs the recursion: ``"auto"`` uses the log-depth scan (same numbers to
        rounding, checked step by step) and falls back to the plain loop; ``"sequential"`` forces
        the loop. Ignored for ``euler`` and ``rk4``.

    Raises
    ------
    RiccatiEscapeError
        (a :class:`~.errors.NoSolutionError`) when the solution escapes (MATH §4); the message
        names the weights and the time.
    NoSolutionError
        When ``euler``/``rk4`` diverge on a problem that has a solution (step too coarse);
        the message names the fix.

    Warns
    -----
    CoarseStepWarning
        ``euler`` with ``h · max‖A − w⁻¹BBᵀP‖₂ > EULER_STIFFNESS_LIMIT`` (MATH §5a).
    """
    data, sw = _sweep(scenario, integrator, zoh_scheme)
    return _solution(data, sw)


def closed_loop(scenario: Scenario, solution: RiccatiSolution) -> Trajectory:
    """The closed-loop trajectory of ``solution``'s gains from ``(q0, X0)`` (MATH §5).

    ``zoh`` and ``rk4``: controls held over each step, state stepped exactly
    (``q⁺ = A_d q + B_d u``); ``euler``: explicit Euler for (1), (2) as in Algorithm A1.
    """
    data = _data(scenario)
    return _rollout(data, _gains_sweep(data, solution))


def _gains_sweep(data: _Data, solution: RiccatiSolution) -> _Sweep:
    """The closed-loop steps ``Y_{k+1} = F_k Y_k + e_k`` of ``solution``'s gains, for :func:`_rollout`."""
    n, N = data.n, data.N
    KK = np.empty((N, 2, data.m, 2 * n))
    KK[:, 0, :, :n] = solution.K_center
    KK[:, 0, :, n] = solution.k_center
    KK[:, 0, :, n + 1 :] = 0.0
    KK[:, 1, :, :n] = solution.K_shape
    KK[:, 1, :, n:] = solution.k_shape
    if solution.integrator == "euler":
        A, B, h = data.A, data.B, data.h
        F = np.eye(n)[None, None] + h * (A[None, None] - B[None, None] @ KK[:, :, :, :n])
        e = -h * (B[None, None] @ KK[:, :, :, n:])
    else:
        A_d, B_d = _discretize_cached(data.A, data.B, data.h)
        F = A_d[None, None] - B_d[None, None] @ KK[:, :, :, :n]
        e = -(B_d[None, None] @ KK[:, :, :, n:])
    return _Sweep(solution.integrator, np.empty(0), np.empty(0), KK, F, e, solution.stiffness, None, None)


def solve_paper(scenario: Scenario, *, certify_result: bool = True, zoh_scheme: str = "auto") -> SolveResult:
    """Problem 1 by the paper's method (MATH §4, §5; seed Theorem 1), integrator ``scenario.integrator``.

    Returns a :class:`~.results.SolveResult` with the closed-loop trajectory, the
    :class:`PaperPolicy`, ``cost`` = ``J_h`` of MATH §5b along the trajectory,
    ``value_at_t0`` = ``V(t0, q0, X0)`` (the discrete value for ``zoh``, the continuous
    one for ``euler``/``rk4``) and ``details``: ``"riccati"`` (:class:`RiccatiSolution`),
    ``"stiffness"``, ``"cost_minus_value"``, ``"zoh_scheme"``. ``solve_time_s`` covers the sweep, the closed
    loop and the cost, not the certificate.

    Parameters
    ----------
    certify_result : bool
        Run the exact certificate (:func:`.certificate.certify`) on the trajectory. When
        false, the certificate is a placeholder with ``certified=False`` that says so.
    zoh_scheme : {"auto", "sequential"}
        See :func:`riccati_sweep`; ``details["zoh_scheme"]`` says which ran (``"scan"`` or ``"sequential"``).

    Raises
    ------
    NoSolutionError
        On the Riccati escape (MATH §4) or a diverged ``euler``/``rk4`` sweep.
    """
    start = time.perf_counter()
    data, sw = _sweep(scenario, None, zoh_scheme)
    trajectory = _rollout(data, sw)
    solution = _solution(data, sw)
    cost = sampled_cost(scenario, trajectory)
    value = sw.value if isinstance(sw, _Scan) else solution.value(0, scenario.q0, scenario.X0)
    elapsed = time.perf_counter() - start
    if certify_result:
        certificate = certify(scenario, trajectory)
    else:
        certificate = unchecked_certificate(scenario, trajectory, "certify_result=False")
    message = f"Riccati sweep ({sw.integrator}), {data.N} steps"
    if not certificate.certified:
        reasons = "; ".join(certificate.failures[:3])
        message += f"; not certified: {reasons}" if reasons else "; not certified"
    details: dict[str, Any] = {
        "riccati": solution,
        "stiffness": sw.stiffness,
        "cost_minus_value": cost - value,
        "zoh_scheme": sw.scheme if sw.integrator == "zoh" else None,
    }
    return SolveResult(
        method="paper",
        integrator=sw.integrator,
        trajectory=trajectory,
        policy=solution.policy(),
        certificate=certificate,
        cost=cost,
        value_at_t0=value,
        converged=True,
        iterations=1,
        solve_time_s=elapsed,
        message=message,
        details=details,
    )


# --------------------------------------------------------------------------- the vectorised system


def riccati_vectorized(scenario: Scenario, integrator: str | None = None) -> VectorizedRiccati:
    """The Riccati equations of the full system ``z = (q, vec X) ∈ R^{n+n²}`` (MATH §2, §4).

    A plain, unbatched implementation for ``ż = 𝒜 z + ℬ w`` with
    ``𝒜 = blkdiag(A, I ⊗ A)``, ``ℬ = blkdiag(B, I ⊗ B)``, control weight
    ``blkdiag(α I_m, β I_{mn})`` and state weight ``blkdiag(−Γ I_n, γ_X I_{n²})``: the
    ``(n + n²)``-dimensional problem that MATH §4 says collapses to the ``n × n`` one.
    ``zoh`` discretises the big system itself (``dynamics.discretize(𝒜, ℬ, h)``).
    Meant for tests and small ``n``: it costs ``O(N n⁶)``.
    """
    integrator = integrator or scenario.integrator
    if integrator not in _INTEGRATORS:
        raise ValueError(f"integrator: expected one of {', '.join(_INTEGRATORS)}, got {integrator!r}")
    target = scenario.require_target()
    n, m, N, h = scenario.n, scenario.m, scenario.steps, scenario.h
    w = scenario.weights
    dz = n + n * n
    bigA, bigB = vectorized_system(scenario.A, scenario.B)
    gammas = scenario.obstacle_gammas() if scenario.obstacles else np.zeros(0)
    Gamma = float(np.sum(gammas))
    Qs = np.diag(np.concatenate([np.full(n, -Gamma), np.full(n * n, w.gamma_shape)]))
    Rw = np.diag(np.concatenate([np.full(m, w.alpha), np.full(m * n, w.beta)]))
    X_ref_vec = scenario.X_ref.flatten(order="F")

    def forcing(tk: float) -> tuple[FloatArray, float]:
        ell = np.zeros(dz)
        d = 0.0
        for ob in scenario.obstacles:
            qb = ob.center_at(tk, scenario.t0)
            ell[:n] += ob.gamma * qb
            d -= ob.gamma * float(qb @ qb)
        ell[n:] = -w.gamma_shape * X_ref_vec
        d += w.gamma_shape * float(X_ref_vec @ X_ref_vec)
        return ell, d

    t = scenario.times
    P = np.empty((N + 1, dz, dz))
    p = np.empty((N + 1, dz))
    c = np.empty(N + 1)
    P[N] = np.diag(np.concatenate([np.full(n, w.lambda_center), np.full(n * n, w.lambda_shape)]))
    p[N] = np.concatenate(
        [-w.lambda_center * target.center, -w.lambda_shape * target.shape.flatten(order="F")]
    )
    c[N] = w.lambda_center * float(target.center @ target.center) + w.lambda_shape * float(
        np.sum(target.shape**2)
    )
    if integrator == "zoh":
        Ad, Bd = discretize(bigA, bigB, h)
        for k in range(N - 1, -1, -1):
            Pn, pn = P[k + 1], p[k + 1]
            H = h * Rw + Bd.T @ Pn @ Bd
            K = np.linalg.solve(H, Bd.T @ Pn @ Ad)
            kff = np.linalg.solve(H, Bd.T @ pn)
            ell, d = forcing(float(t[k]))
            P[k] = h * Qs + Ad.T @ Pn @ Ad - Ad.T @ Pn @ Bd @ K
            p[k] = h * ell + (Ad - Bd @ K).T @ pn
            c[k] = h * d + c[k + 1] - pn @ Bd @ kff
        return VectorizedRiccati(integrator, t, P, p, c)

    G = bigB @ np.linalg.solve(Rw, bigB.T)

    def f(tk: float, Pk: FloatArray, pk: FloatArray) -> tuple[FloatArray, FloatArray, float]:
        ell, d = forcing(tk)
        dP = Pk @ bigA + bigA.T @ Pk - Pk @ G @ Pk + Qs
        dp = (bigA - G @ Pk).T @ pk + ell
        dc = -float(pk @ G @ pk) + d
        return dP, dp, dc

    for k in range(N - 1, -1, -1):
        Pn, pn, cn = P[k + 1], p[k + 1], c[k + 1]
        t1, tm, t0 = float(t[k + 1]), 0.5 * float(t[k] + t[k + 1]), float(t[k])
        if integrator == "euler":
            dP, dp, dc = f(t1, Pn, pn)
            P[k], p[k], c[k] = Pn + h * dP, pn + h * dp, cn + h * dc
            continue
        a1 = f(t1, Pn, pn)
        a2 = f(tm, Pn + 0.5 * h * a1[0], pn + 0.5 * h * a1[1])
        a3 = f(tm, Pn + 0.5 * h * a2[0], pn + 0.5 * h * a2[1])
        a4 = f(t0, Pn + h * a3[0], pn + h * a3[1])
        P[k] = Pn + h / 6.0 * (a1[0] + 2 * a2[0] + 2 * a3[0] + a4[0])
        p[k] = pn + h / 6.0 * (a1[1] + 2 * a2[1] + 2 * a3[1] + a4[1])
        c[k] = cn + h / 6.0 * (a1[2] + 2 * a2[2] + 2 * a3[2] + a4[2])
    return VectorizedRiccati(integrator, t, P, p, c)
