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
    re-solves live) the recursion runs as a log-depth scan: the Riccati step is a
    linear-fractional map, so all ``P_k`` come from powers of one ``2n × 2n`` matrix, and
    the linear part and the closed loop are compositions of affine maps. Every step of the
    result is checked against the one-step recursion; if the check fails, or a stage
    Hessian is not positive definite, the plain loop runs instead (and reports the escape).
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

import math
import threading
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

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

#: The scan is accepted when, at every step, ``‖P_k − Riccati(P_{k+1})‖_max`` is at most this
#: times the largest term of that step (``‖A_dᵀP_{k+1}A_d‖_max + h|s|``).
ZOH_SCAN_RTOL = 1e-11

#: The closed-loop scan is kept when ``max_k ‖Y_{k+1} − F_k Y_k − e_k‖ ≤ ROLLOUT_RTOL · max(1, max ‖Y‖)``.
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
    Z_terminal: FloatArray  # (2, n, 2n): [λ_q I | −λ_q q_T e₁ᵀ], [λ_X I | −λ_X X_T]
    c_terminal: FloatArray  # (2,)
    scenario: Scenario = field(repr=False)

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
    Gamma = float(np.sum(scenario.obstacle_gammas())) if scenario.obstacles else 0.0
    I = np.eye(n)
    Z = np.zeros((2, n, 2 * n))
    Z[0, :, :n] = w.lambda_center * I
    Z[0, :, n] = -w.lambda_center * target.center
    Z[1, :, :n] = w.lambda_shape * I
    Z[1, :, n:] = -w.lambda_shape * target.shape
    c = np.array(
        [
            w.lambda_center * float(target.center @ target.center),
            w.lambda_shape * float(np.sum(target.shape * target.shape)),
        ]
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
        Z_terminal=Z,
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


def _sweep_zoh(data: _Data, scheme: str = "auto") -> _Sweep:
    """The exact discrete DP of MATH §5b: the log-depth scan, else (or when asked) the plain loop.

    ``scheme``: ``"auto"`` (scan, falling back to the loop when its residual check fails or a
    stage Hessian is not positive definite, so errors are always reported by the loop),
    ``"sequential"`` (the loop only).
    """
    if scheme not in ZOH_SCHEMES:
        raise ValueError(f"zoh_scheme: expected one of {', '.join(ZOH_SCHEMES)}, got {scheme!r}")
    if scheme == "auto":
        sw = _sweep_zoh_scan(data)
        if sw is not None:
            return sw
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


def _inv_small(M: FloatArray) -> FloatArray:
    """Inverses of a stack of ``r × r`` matrices; closed forms for ``r ≤ 3`` (no per-matrix LAPACK call).

    Used only where a residual check follows, so the adjugate's weaker conditioning is caught.
    """
    r = M.shape[-1]
    if r == 1:
        return np.asarray(1.0 / M, dtype=np.float64)
    if r == 2:
        a, b, c, d = M[..., 0, 0], M[..., 0, 1], M[..., 1, 0], M[..., 1, 1]
        det = a * d - b * c
        out = np.empty_like(M)
        out[..., 0, 0] = d / det
        out[..., 0, 1] = -b / det
        out[..., 1, 0] = -c / det
        out[..., 1, 1] = a / det
        return out
    if r == 3:
        cof = np.empty_like(M)
        for i in range(3):
            i1, i2 = (i + 1) % 3, (i + 2) % 3
            for j in range(3):
                j1, j2 = (j + 1) % 3, (j + 2) % 3
                cof[..., j, i] = M[..., i1, j1] * M[..., i2, j2] - M[..., i1, j2] * M[..., i2, j1]
        det = np.einsum("...j,...j->...", M[..., 0, :], cof[..., :, 0])
        return np.asarray(cof / det[..., None, None], dtype=np.float64)
    return np.asarray(np.linalg.inv(M), dtype=np.float64)


def _positive_definite(H: FloatArray, floor: FloatArray) -> bool:
    """Whether every ``H (…, 2, r, r)`` has LDLᵀ pivots above ``floor (2,)``, i.e. is positive definite."""
    r = H.shape[-1]
    if not np.all(np.isfinite(H)):
        return False
    if r <= 3:  # the pivots are ratios of successive leading minors
        m1 = H[..., 0, 0]
        pivots = [m1]
        if r >= 2:
            m2 = H[..., 0, 0] * H[..., 1, 1] - H[..., 0, 1] * H[..., 1, 0]
            pivots.append(m2 / m1)
            if r == 3:
                pivots.append(np.linalg.det(H) / m2)
        return all(bool(np.all(pv > floor)) for pv in pivots)
    return bool(np.all(np.linalg.eigvalsh(H)[..., 0] > floor))


def _suffix_compose(M: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """For ``f_k(x) = M_k x + b_k`` (``k < N``) the compositions ``f_k ∘ … ∘ f_{N−1}`` of every ``k``.

    Hillis–Steele scan: ``⌈log₂ N⌉`` batched products instead of ``N`` small ones.
    """
    N, n = M.shape[0], M.shape[-1]
    cur = np.concatenate([M, b], axis=-1)
    nxt = np.empty_like(cur)
    d = 1
    while d < N:
        np.matmul(cur[: N - d, ..., :n], cur[d:], out=nxt[: N - d])
        nxt[: N - d, ..., n:] += cur[: N - d, ..., n:]
        nxt[N - d :] = cur[N - d :]
        cur, nxt = nxt, cur
        d *= 2
    return cur[..., :n], cur[..., n:]


def _prefix_compose(M: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """For ``f_k(x) = M_k x + b_k`` the compositions ``f_k ∘ … ∘ f_0`` of every ``k`` (Hillis–Steele)."""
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


def _sweep_zoh_scan(data: _Data) -> _Sweep | None:
    """The discrete DP of MATH §5b in ``O(log N)`` numpy calls; ``None`` when it cannot vouch for it.

    Quadratic part: with ``A_d`` invertible the Riccati step is the linear-fractional map
    ``P = hsI + A_dᵀ P'(I + G P')⁻¹ A_d`` (``G = B_d B_dᵀ/(h w)``, Woodbury), i.e.
    ``P_k = Y X⁻¹`` with ``[X; Y] = 𝐌^{N−k} [I; λI]`` and
    ``𝐌 = [[A_d⁻¹, A_d⁻¹G], [hs A_d⁻¹, hs A_d⁻¹G + A_dᵀ]]``: all powers by doubling.
    Linear part ``L_k = h C_k + F_kᵀ L_{k+1}`` (``F_k = A_d − B_d K_k``): a suffix scan of affine
    maps. Constants: a cumulative sum. The result is accepted only if every ``P_k`` satisfies
    the one-step recursion to ``ZOH_SCAN_RTOL`` (relative) and every stage Hessian is positive
    definite; otherwise the caller runs the plain loop (which also reports an escape).
    """
    n, m, N, h = data.n, data.m, data.N, data.h
    A_d, B_d = _discretize_cached(data.A, data.B, h)
    I = np.eye(n)
    hs = (h * data.state_weight)[:, None, None] * I
    hW = (h * data.w)[:, None, None] * np.eye(m)
    with np.errstate(all="ignore"):
        A_inv = _inv_small(A_d)
        G = (B_d @ B_d.T)[None] / (h * data.w)[:, None, None]
        Mh = np.empty((2, 2 * n, 2 * n))
        Mh[:, :n, :n] = A_inv
        Mh[:, :n, n:] = A_inv @ G
        Mh[:, n:, :n] = hs @ A_inv
        Mh[:, n:, n:] = hs @ Mh[:, :n, n:] + A_d.T
        lam = data.Z_terminal[:, :, :n]
        XY = np.empty((N + 1, 2, 2 * n, n))
        XY[0, :, :n] = I
        XY[0, :, n:] = lam
        L, power = 1, Mh
        while L <= N:
            top = min(2 * L, N + 1)
            XY[L:top] = power @ XY[: top - L]
            L *= 2
            if L <= N:
                power = power @ power
        P = (XY[::-1, :, n:] @ _inv_small(XY[::-1, :, :n])) if n <= 3 else _yx_inv(XY[::-1])
        P = 0.5 * (P + np.swapaxes(P, -1, -2))
        P[N] = lam
        Pn = P[1:]
        BP = B_d.T @ Pn  # (N, 2, m, n): B_dᵀP_{k+1}
        H = BP @ B_d + hW
        if not _positive_definite(H, _PD_RTOL * h * data.w):
            return None
        H_inv = _inv_small(H)
        BPA = BP @ A_d
        K = H_inv @ BPA
        APA = A_d.T @ Pn @ A_d
        residual = P[:N] - (hs + APA - np.swapaxes(BPA, -1, -2) @ K)
        # Step by step, relative to the largest term of that step's recursion.
        scale = np.max(np.abs(APA), axis=(-1, -2)) + np.abs(h * data.state_weight)[None, :]
        if not np.all(np.max(np.abs(residual), axis=(-1, -2)) <= ZOH_SCAN_RTOL * scale):
            return None
        C, d = data.forcing(data.t[:-1])
        F = A_d - B_d @ K
        Ms, bs = _suffix_compose(np.swapaxes(F, -1, -2), h * C)
        L_N = data.Z_terminal[:, :, n:]
        Z = np.empty((N + 1, 2, n, 2 * n))
        Z[:, :, :, :n] = P
        Z[:N, :, :, n:] = Ms @ L_N + bs
        Z[N, :, :, n:] = L_N
        BL = B_d.T @ Z[1:, :, :, n:]  # B_dᵀL_{k+1}
        KK = np.empty((N, 2, m, 2 * n))
        KK[:, :, :, :n] = K
        KK[:, :, :, n:] = H_inv @ BL
        if not np.all(np.isfinite(Z)) or not np.all(np.isfinite(KK)):
            return None
    trace = np.einsum("kbij,kbij->kb", BL, KK[:, :, :, n:])
    c = np.empty((N + 1, 2))
    c[N] = data.c_terminal
    c[:N] = data.c_terminal[None, :] + np.cumsum((h * d - trace)[::-1], axis=0)[::-1]
    e = -(B_d @ KK[:, :, :, n:])
    return _Sweep("zoh", Z, c, KK, F, e, math.nan, A_d, B_d, "scan")


def _yx_inv(XY: FloatArray) -> FloatArray:
    """``Y X⁻¹`` for a stack of ``[X; Y]`` (``n > 3``), by one batched solve."""
    n = XY.shape[-1]
    X, Y = XY[..., :n, :], XY[..., n:, :]
    sol = np.linalg.solve(np.swapaxes(X, -1, -2), np.swapaxes(Y, -1, -2))
    return np.asarray(np.swapaxes(sol, -1, -2), dtype=np.float64)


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
) -> tuple[_Data, _Sweep]:
    integrator = integrator or scenario.integrator
    if integrator not in _INTEGRATORS:
        raise ValueError(f"integrator: expected one of {', '.join(_INTEGRATORS)}, got {integrator!r}")
    data = _data(scenario)
    if integrator == "zoh":
        return data, _sweep_zoh(data, zoh_scheme)
    return data, _sweep_continuous(data, integrator)


def _solution(data: _Data, sw: _Sweep) -> RiccatiSolution:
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


def _rollout(data: _Data, sw: _Sweep) -> Trajectory:
    n, N = data.n, data.N
    s = data.scenario
    Y = np.zeros((N + 1, 2, n, n))
    Y[0, 0, :, 0] = s.q0
    Y[0, 1] = s.X0
    F, e = sw.F, sw.e
    with np.errstate(all="ignore"):
        # Y_{k+1} = F_k Y_k + e_k for all k at once (prefix scan), kept if it satisfies every step.
        Ms, bs = _prefix_compose(F, e)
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
    sw = _Sweep(solution.integrator, np.empty(0), np.empty(0), KK, F, e, solution.stiffness, None, None)
    return _rollout(data, sw)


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
    value = solution.value(0, scenario.q0, scenario.X0)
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
