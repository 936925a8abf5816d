"""Baseline: the exact discrete DP of MATH §5b as one compiled (numba ``@njit``) Riccati sweep.

This is the same mathematics as the project's paper method with ``integrator: zoh``
(``core/riccati.solve_paper``), written with explicit loops and a hand-rolled
Cholesky solve so that nothing but compiled code runs inside the sweep. It is a
timing yardstick, not a second implementation to maintain: the benchmark asserts
that it agrees with the project's result to rounding before it times anything.

The recursion (``h`` the step, ``A, B`` the zero-order-hold matrices ``A_d, B_d``,
``Γ = Σ_b γ_b``, ``c_k = Σ_b γ_b q_b(t_k)``, ``s_k = Σ_b γ_b ‖q_b(t_k)‖²``)::

    P_N = λ_q I,  p_N = −λ_q q_T,  κ_N = λ_q ‖q_T‖²
    H   = h α I + Bᵀ P B               (escape when H is not positive definite, MATH §5b)
    K   = H⁻¹ Bᵀ P A,   k = H⁻¹ Bᵀ p,   u_k = −K q − k
    P⁻  = −h Γ I + Aᵀ P A − (Bᵀ P A)ᵀ K
    p⁻  = h c_k + Aᵀ p − (Bᵀ P A)ᵀ k
    κ⁻  = −h s_k + κ − (Bᵀ p)ᵀ k

and the same for the shape factor, column by column, with ``S, R, m``,
``G = h β I + Bᵀ S B``, ``U_k = −L X − L_ff`` and the ``γ_X`` tracking term.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

try:  # the baseline needs numba; callers that cannot run without it say so themselves
    from numba import njit
except ImportError:  # pragma: no cover - exercised only without the bench extras
    njit = None

__all__ = ["NUMBA_AVAILABLE", "SweepResult", "prepare_inputs", "riccati_sweep"]

NUMBA_AVAILABLE = njit is not None


def _jit(function: Callable[..., Any]) -> Callable[..., Any]:
    """Compile with numba when it is there (plain Python otherwise, so the module always imports)."""
    return njit(cache=False, fastmath=False)(function) if njit is not None else function


@_jit
def _cholesky_solve(H, rhs, out):  # type: ignore[no-untyped-def]
    """Solve ``H Y = rhs`` (``H`` symmetric, ``(m, m)``; ``rhs (m, r)``) by Cholesky into ``out``.

    Returns ``False`` when ``H`` is not positive definite (the escape of MATH §4/§5b).
    """
    m = H.shape[0]
    r = rhs.shape[1]
    L = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1):
            s = H[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= 0.0:
                    return False
                L[i, i] = np.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    for c in range(r):
        for i in range(m):  # forward: L y = rhs
            s = rhs[i, c]
            for k in range(i):
                s -= L[i, k] * out[k, c]
            out[i, c] = s / L[i, i]
        for i in range(m - 1, -1, -1):  # backward: Lᵀ x = y
            s = out[i, c]
            for k in range(i + 1, m):
                s -= L[k, i] * out[k, c]
            out[i, c] = s / L[i, i]
    return True


@_jit
def _sweep(  # type: ignore[no-untyped-def]
    A,
    B,
    h,
    alpha,
    beta,
    gamma_shape,
    lambda_center,
    lambda_shape,
    q_target,
    X_target,
    X_ref,
    obstacle_centers,
    gammas,
    q0,
    X0,
    q_out,
    X_out,
    u_out,
    U_out,
):
    """Backward Riccati sweep, forward closed-loop rollout and ``J_h``; returns ``(cost, value, k_fail)``.

    ``obstacle_centers`` has shape ``(N, nb, n)`` (the centres at ``t_0 … t_{N−1}``).
    ``k_fail`` is −1 on success, else the step whose stage Hessian is not positive definite.
    """
    N = u_out.shape[0]
    n = A.shape[0]
    m = B.shape[1]
    nb = gammas.shape[0]
    Gamma = 0.0
    for b in range(nb):
        Gamma += gammas[b]
    # Gains of every step: u_k = −K[k] q − kff[k], U_k = −L[k] X − Lff[k].
    K = np.zeros((N, m, n))
    kff = np.zeros((N, m))
    Lg = np.zeros((N, m, n))
    Lff = np.zeros((N, m, n))
    P = np.zeros((n, n))
    p = np.zeros(n)
    S = np.zeros((n, n))
    R = np.zeros((n, n))
    for i in range(n):
        P[i, i] = lambda_center
        S[i, i] = lambda_shape
        p[i] = -lambda_center * q_target[i]
        for j in range(n):
            R[i, j] = -lambda_shape * X_target[i, j]
    kappa = 0.0
    mval = 0.0
    for i in range(n):
        kappa += lambda_center * q_target[i] * q_target[i]
        for j in range(n):
            mval += lambda_shape * X_target[i, j] * X_target[i, j]
    PB = np.zeros((n, m))
    H = np.zeros((m, m))
    rhs = np.zeros((m, n + 1))
    sol = np.zeros((m, n + 1))
    rhsS = np.zeros((m, 2 * n))
    solS = np.zeros((m, 2 * n))
    PA = np.zeros((n, n))
    Pn = np.zeros((n, n))
    pn = np.zeros(n)
    Rn = np.zeros((n, n))
    for k in range(N - 1, -1, -1):
        # ---- centre: H = hαI + BᵀPB, rhs = [BᵀPA | Bᵀp]
        for i in range(n):
            for c in range(m):
                s = 0.0
                for j in range(n):
                    s += P[i, j] * B[j, c]
                PB[i, c] = s
        for a in range(m):
            for c in range(m):
                s = 0.0
                for j in range(n):
                    s += B[j, a] * PB[j, c]
                H[a, c] = s
            H[a, a] += h * alpha
        for a in range(m):
            for c in range(n):
                s = 0.0
                for j in range(n):
                    s += PB[j, a] * A[j, c]
                rhs[a, c] = s
            s = 0.0
            for j in range(n):
                s += B[j, a] * p[j]
            rhs[a, n] = s
        if not _cholesky_solve(H, rhs, sol):
            return np.nan, np.nan, k
        for a in range(m):
            for c in range(n):
                K[k, a, c] = sol[a, c]
            kff[k, a] = sol[a, n]
        # P⁻ = −hΓI + AᵀPA − (BᵀPA)ᵀK
        for i in range(n):
            for c in range(n):
                s = 0.0
                for j in range(n):
                    s += P[i, j] * A[j, c]
                PA[i, c] = s
        for i in range(n):
            for c in range(n):
                s = 0.0
                for j in range(n):
                    s += A[j, i] * PA[j, c]
                for a in range(m):
                    s -= rhs[a, i] * sol[a, c]
                Pn[i, c] = s
            Pn[i, i] -= h * Gamma
        # p⁻ = h c_k + Aᵀp − (BᵀPA)ᵀk ;  κ⁻ = −h s_k + κ − (Bᵀp)ᵀk
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += A[j, i] * p[j]
            for a in range(m):
                s -= rhs[a, i] * sol[a, n]
            for b in range(nb):
                s += h * gammas[b] * obstacle_centers[k, b, i]
            pn[i] = s
        for a in range(m):
            kappa -= rhs[a, n] * sol[a, n]
        for b in range(nb):
            s = 0.0
            for i in range(n):
                s += obstacle_centers[k, b, i] * obstacle_centers[k, b, i]
            kappa -= h * gammas[b] * s
        for i in range(n):
            p[i] = pn[i]
            for c in range(n):
                P[i, c] = 0.5 * (Pn[i, c] + Pn[c, i])
        # ---- shape: G = hβI + BᵀSB, rhs = [BᵀSA | BᵀR]
        for i in range(n):
            for c in range(m):
                s = 0.0
                for j in range(n):
                    s += S[i, j] * B[j, c]
                PB[i, c] = s
        for a in range(m):
            for c in range(m):
                s = 0.0
                for j in range(n):
                    s += B[j, a] * PB[j, c]
                H[a, c] = s
            H[a, a] += h * beta
        for a in range(m):
            for c in range(n):
                s = 0.0
                for j in range(n):
                    s += PB[j, a] * A[j, c]
                rhsS[a, c] = s
                s = 0.0
                for j in range(n):
                    s += B[j, a] * R[j, c]
                rhsS[a, n + c] = s
        if not _cholesky_solve(H, rhsS, solS):
            return np.nan, np.nan, k
        for a in range(m):
            for c in range(n):
                Lg[k, a, c] = solS[a, c]
                Lff[k, a, c] = solS[a, n + c]
        for i in range(n):
            for c in range(n):
                s = 0.0
                for j in range(n):
                    s += S[i, j] * A[j, c]
                PA[i, c] = s
        for i in range(n):
            for c in range(n):
                s = 0.0
                for j in range(n):
                    s += A[j, i] * PA[j, c]
                for a in range(m):
                    s -= rhsS[a, i] * solS[a, c]
                Pn[i, c] = s
                s = 0.0
                for j in range(n):
                    s += A[j, i] * R[j, c]
                for a in range(m):
                    s -= rhsS[a, i] * solS[a, n + c]
                Rn[i, c] = s - h * gamma_shape * X_ref[i, c]
            Pn[i, i] += h * gamma_shape
        for a in range(m):
            for c in range(n):
                mval -= rhsS[a, n + c] * solS[a, n + c]
        s = 0.0
        for i in range(n):
            for c in range(n):
                s += X_ref[i, c] * X_ref[i, c]
        mval += h * gamma_shape * s
        for i in range(n):
            for c in range(n):
                S[i, c] = 0.5 * (Pn[i, c] + Pn[c, i])
                R[i, c] = Rn[i, c]
    # V(t0, q0, X0) = q0ᵀPq0 + 2pᵀq0 + κ + tr(X0ᵀSX0) + 2tr(RᵀX0) + m
    value = kappa + mval
    for i in range(n):
        value += 2.0 * p[i] * q0[i]
        for j in range(n):
            value += q0[i] * P[i, j] * q0[j]
            value += 2.0 * R[i, j] * X0[i, j]
            for c in range(n):
                value += X0[i, c] * S[i, j] * X0[j, c]
    # ---- forward rollout with the feedback and the sampled cost J_h
    for i in range(n):
        q_out[0, i] = q0[i]
        for j in range(n):
            X_out[0, i, j] = X0[i, j]
    cost = 0.0
    for k in range(N):
        stage = 0.0
        for a in range(m):
            s = -kff[k, a]
            for c in range(n):
                s -= K[k, a, c] * q_out[k, c]
            u_out[k, a] = s
            stage += alpha * s * s
            for c in range(n):
                s = -Lff[k, a, c]
                for j in range(n):
                    s -= Lg[k, a, j] * X_out[k, j, c]
                U_out[k, a, c] = s
                stage += beta * s * s
        for b in range(nb):
            s = 0.0
            for i in range(n):
                d = q_out[k, i] - obstacle_centers[k, b, i]
                s += d * d
            stage -= gammas[b] * s
        if gamma_shape != 0.0:
            s = 0.0
            for i in range(n):
                for c in range(n):
                    d = X_out[k, i, c] - X_ref[i, c]
                    s += d * d
            stage += gamma_shape * s
        cost += h * stage
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += A[i, j] * q_out[k, j]
            for a in range(m):
                s += B[i, a] * u_out[k, a]
            q_out[k + 1, i] = s
            for c in range(n):
                s = 0.0
                for j in range(n):
                    s += A[i, j] * X_out[k, j, c]
                for a in range(m):
                    s += B[i, a] * U_out[k, a, c]
                X_out[k + 1, i, c] = s
    s = 0.0
    for i in range(n):
        d = q_out[N, i] - q_target[i]
        s += d * d
    cost += lambda_center * s
    s = 0.0
    for i in range(n):
        for c in range(n):
            d = X_out[N, i, c] - X_target[i, c]
            s += d * d
    cost += lambda_shape * s
    return cost, value, -1


@dataclass(frozen=True)
class SweepResult:
    """Closed-loop trajectory, its ``J_h`` and ``V(t0, q0, X0)`` from one sweep.

    ``q (N+1, n)``, ``X (N+1, n, n)``, ``u (N, m)``, ``U (N, m, n)``.
    """

    q: np.ndarray
    X: np.ndarray
    u: np.ndarray
    U: np.ndarray
    cost: float
    value: float
    failed_step: int


def prepare_inputs(scenario, zoh: tuple | None = None) -> tuple:  # type: ignore[no-untyped-def]
    """The sweep's arguments for a scenario (ZOH matrices, obstacle centres on the grid, weights).

    ``zoh``: precomputed ``(A_d, B_d)`` (the project memoises ``dynamics.discretize`` for
    repeated ``(A, B, h)``; the benchmark does the same for this baseline, so neither
    pays the matrix exponential on every call).
    """
    from ellipsoid_ros.core.dynamics import discretize

    target = scenario.require_target()
    A_d, B_d = zoh if zoh is not None else discretize(scenario.A, scenario.B, scenario.h)
    times = scenario.times[:-1]
    nb = len(scenario.obstacles)
    centers = np.zeros((scenario.steps, nb, scenario.n))
    for b, ob in enumerate(scenario.obstacles):
        centers[:, b, :] = ob.center_at(times, scenario.t0)
    w = scenario.weights
    return (
        np.ascontiguousarray(A_d),
        np.ascontiguousarray(B_d),
        float(scenario.h),
        float(w.alpha),
        float(w.beta),
        float(w.gamma_shape),
        float(w.lambda_center),
        float(w.lambda_shape),
        np.ascontiguousarray(target.center),
        np.ascontiguousarray(target.shape),
        np.ascontiguousarray(scenario.X_ref),
        centers,
        np.ascontiguousarray(scenario.obstacle_gammas()),
        np.ascontiguousarray(scenario.q0),
        np.ascontiguousarray(scenario.X0),
    )


def _outputs(args: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    A, B = args[0], args[1]
    N = args[11].shape[0]
    n, m = B.shape
    del A
    return np.zeros((N + 1, n)), np.zeros((N + 1, n, n)), np.zeros((N, m)), np.zeros((N, m, n))


def riccati_sweep(args: tuple, out: tuple | None = None) -> SweepResult:
    """Run the compiled sweep on :func:`prepare_inputs` output (compile once beforehand: call it twice).

    Raises
    ------
    RuntimeError
        When numba is not installed (run ``bash scripts/setup.sh --bench``).
    """
    if not NUMBA_AVAILABLE:
        raise RuntimeError(
            "numba is not installed: run `bash scripts/setup.sh --bench` (requirements/bench.txt)"
        )
    q, X, u, U = out if out is not None else _outputs(args)
    cost, value, k_fail = _sweep(*args, q, X, u, U)
    return SweepResult(q, X, u, U, float(cost), float(value), int(k_fail))
