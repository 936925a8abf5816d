"""The paper's method (MATH §4, §5; seed 16–18, Theorem 1, Algorithm A1), proved by independent numerics.

Closed forms for ``A = 0, B = I``; an adaptive ``solve_ivp`` reference written here from
MATH §4 (not from the module); observed convergence orders; ``J_h = V(t0)`` along the
closed loop; residuals of the discrete and continuous Riccati equations; the optimum
against one direct linear solve of the same discrete problem; the full Kronecker system
against the collapsed one; the escape and the coarse-Euler warning.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from ellipsoid_ros.core.cost import sampled_cost
from ellipsoid_ros.core.ellipsoid import spd_sqrt
from ellipsoid_ros.core.errors import CoarseStepWarning, NoSolutionError
from ellipsoid_ros.core.results import CONSTRAINT_KEYS
from ellipsoid_ros.core.riccati import (
    EULER_STIFFNESS_LIMIT,
    PaperPolicy,
    RiccatiEscapeError,
    RiccatiSolution,
    closed_loop,
    riccati_sweep,
    riccati_vectorized,
    solve_paper,
)
from ellipsoid_ros.core.scenario import Obstacle, Scenario, Target, Weights

FloatArray = np.ndarray

MILD = Weights(alpha=1.0, beta=0.7, gamma_shape=0.4, lambda_center=1.0, lambda_shape=1.0)


def make_scenario(
    n: int = 2,
    m: int = 2,
    steps: int = 40,
    *,
    seed: int = 0,
    gammas: tuple[float, ...] = (0.8, 0.5),
    moving: bool = True,
    A_scale: float = 0.3,
    weights: Weights = MILD,
    integrator: str = "zoh",
    A: FloatArray | None = None,
    B: FloatArray | None = None,
    t1: float = 1.0,
) -> Scenario:
    """A seeded random problem: ``B`` is ``n × m``, obstacles have their own ``γ_b``, one moves."""
    rng = np.random.default_rng(seed)
    A = A_scale * rng.standard_normal((n, n)) if A is None else np.asarray(A, dtype=float)
    B = np.eye(n, m) + 0.3 * rng.standard_normal((n, m)) if B is None else np.asarray(B, dtype=float)
    QT = np.diag(rng.uniform(0.1, 0.3, n))
    target = Target(center=rng.uniform(2.0, 3.0, n), configuration=QT, shape=spd_sqrt(QT))
    obstacles = tuple(
        Obstacle(
            center=rng.uniform(0.5, 1.5, n),
            configuration=0.05 * np.eye(n),
            velocity=rng.uniform(-1.0, 1.0, n) if (moving and i == 0) else np.zeros(n),
            gamma=g,
            name=f"ob{i}",
        )
        for i, g in enumerate(gammas)
    )
    X0 = 0.5 * np.eye(n) + 0.05 * rng.standard_normal((n, n))
    return Scenario(
        dimension=n,
        t0=0.0,
        t1=t1,
        steps=steps,
        A=A,
        B=B,
        q0=rng.uniform(-0.5, 0.5, n),
        X0=X0,
        target=target,
        obstacles=obstacles,
        weights=weights,
        integrator=integrator,
        name="test",
    )


def simple_scenario(
    *, lam: float, alpha: float = 1.0, gammas: tuple[float, ...] = (), steps: int = 100, t1: float = 1.0
) -> Scenario:
    """``A = 0, B = I`` in 2-D (the closed-form case of MATH §4, §5c)."""
    return make_scenario(
        A=np.zeros((2, 2)),
        B=np.eye(2),
        gammas=gammas,
        moving=False,
        steps=steps,
        t1=t1,
        weights=Weights(alpha=alpha, beta=1.0, gamma_shape=0.0, lambda_center=lam, lambda_shape=lam),
    )


# --------------------------------------------------------------------------- an independent reference


def reference_riccati(s: Scenario, t: float | None = None) -> tuple[FloatArray, ...]:
    """``(P, p, k, S, R, m)`` at ``t`` (default ``t0``) from MATH §4 by ``solve_ivp`` (DOP853, rtol 1e-12)."""
    n, A, B, w = s.n, s.A, s.B, s.weights
    G1, G2 = B @ B.T / w.alpha, B @ B.T / w.beta
    Gamma = sum(o.gamma for o in s.obstacles)
    XT, qT, Xr = s.target.shape, s.target.center, s.X_ref

    def unpack(y: FloatArray) -> tuple[FloatArray, ...]:
        P = y[: n * n].reshape(n, n)
        p = y[n * n : n * n + n]
        k = y[n * n + n]
        o = n * n + n + 1
        S = y[o : o + n * n].reshape(n, n)
        R = y[o + n * n : o + 2 * n * n].reshape(n, n)
        return P, p, k, S, R, y[-1]

    def f(tau: float, y: FloatArray) -> FloatArray:
        P, p, _, S, R, _ = unpack(y)
        qb = [o.center_at(s.t1 - tau, s.t0) for o in s.obstacles]
        dP = P @ A + A.T @ P - P @ G1 @ P - Gamma * np.eye(n)
        dp = (A - G1 @ P).T @ p + sum(
            (o.gamma * q for o, q in zip(s.obstacles, qb, strict=True)), np.zeros(n)
        )
        dk = -p @ G1 @ p - sum(o.gamma * float(q @ q) for o, q in zip(s.obstacles, qb, strict=True))
        dS = S @ A + A.T @ S - S @ G2 @ S + w.gamma_shape * np.eye(n)
        dR = (A - G2 @ S).T @ R - w.gamma_shape * Xr
        dm = -np.trace(R.T @ G2 @ R) + w.gamma_shape * np.sum(Xr**2)
        return np.concatenate([dP.ravel(), dp, [dk], dS.ravel(), dR.ravel(), [dm]])

    lc, ls = w.lambda_center, w.lambda_shape
    y1 = np.concatenate(
        [
            (lc * np.eye(n)).ravel(),
            -lc * qT,
            [lc * qT @ qT],
            (ls * np.eye(n)).ravel(),
            (-ls * XT).ravel(),
            [ls * np.sum(XT**2)],
        ]
    )
    tau_end = s.t1 - (s.t0 if t is None else t)
    sol = solve_ivp(f, (0.0, tau_end), y1, method="DOP853", rtol=1e-12, atol=1e-12)
    assert sol.success
    return unpack(sol.y[:, -1])


def value_of(arrays: tuple[FloatArray, ...], q: FloatArray, X: FloatArray) -> float:
    P, p, k, S, R, m = arrays
    return float(q @ P @ q + 2 * p @ q + k + np.sum(X * (S @ X)) + 2 * np.sum(R * X) + m)


def observed_orders(errors: list[float]) -> list[float]:
    """``log2(e_h / e_{h/2})`` for errors at steps ``h, h/2, h/4, …``."""
    return [math.log2(errors[i] / errors[i + 1]) for i in range(len(errors) - 1)]


# --------------------------------------------------------------------------- closed forms (A = 0, B = I)


def test_zoh_matches_the_closed_form_exactly_without_obstacles() -> None:
    # MATH §4: −Ṗ = −P²/α, P(t1) = λ, so P = λα/(α + λ(t1 − t)). The discrete recursion with
    # A_d = I, B_d = hI gives 1/P_k = 1/P_{k+1} + h/α: the same values on the grid, exactly.
    s = simple_scenario(lam=50.0, alpha=2.0, steps=64)
    sol = riccati_sweep(s, "zoh")
    tau = s.t1 - s.times
    P_exact = 50.0 * 2.0 / (2.0 + 50.0 * tau)
    S_exact = 50.0 * 1.0 / (1.0 + 50.0 * tau)
    I = np.eye(2)
    np.testing.assert_allclose(sol.P, P_exact[:, None, None] * I, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sol.S, S_exact[:, None, None] * I, rtol=1e-12, atol=1e-12)
    # Without obstacles V = (q − q_T)ᵀP(q − q_T) + tr((X − X_T)ᵀS(X − X_T)): p = −P q_T, R = −S X_T.
    qT, XT = s.target.center, s.target.shape
    np.testing.assert_allclose(sol.p, -P_exact[:, None] * qT, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(sol.R, -S_exact[:, None, None] * XT, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(sol.k, P_exact * (qT @ qT), rtol=1e-11)
    np.testing.assert_allclose(sol.m, S_exact * np.sum(XT**2), rtol=1e-11)


@pytest.mark.parametrize("integrator", ["rk4", "zoh"])
def test_escape_free_tangent_closed_form_with_obstacles(integrator: str) -> None:
    # With Γ > 0: −Ṗ = −P²/α − Γ, so P = √(αΓ) tan(atan(λ/√(αΓ)) − √(Γ/α)(t1 − t)) (MATH §4, "Escape").
    alpha, lam, gammas = 1.5, 4.0, (1.0, 1.5)
    Gamma = sum(gammas)
    a, b = math.sqrt(alpha * Gamma), math.sqrt(Gamma / alpha)
    errors = []
    for steps in (100, 200, 400):
        s = simple_scenario(lam=lam, alpha=alpha, gammas=gammas, steps=steps)
        tau = s.t1 - s.times
        P_exact = a * np.tan(math.atan(lam / a) - b * tau)
        assert P_exact.min() < 0 < P_exact.max()  # the solution changes sign: the indefinite case
        sol = riccati_sweep(s, integrator)
        errors.append(float(np.max(np.abs(sol.P[:, 0, 0] - P_exact))))
        np.testing.assert_allclose(sol.P[:, 1, 1], sol.P[:, 0, 0], rtol=1e-13, atol=1e-13)
        assert np.max(np.abs(sol.P[:, 0, 1])) < 1e-13
    orders = observed_orders(errors)
    expected = 4.0 if integrator == "rk4" else 1.0
    assert all(abs(o - expected) < 0.3 for o in orders), (errors, orders)


# --------------------------------------------------------------------------- convergence


def test_zoh_and_rk4_converge_to_the_continuous_value_at_their_orders() -> None:
    s = make_scenario(n=2, m=2)
    reference = reference_riccati(s)
    V_ref = value_of(reference, s.q0, s.X0)
    errors: dict[str, list[float]] = {"zoh": [], "rk4": []}
    gaps = []
    for steps in (50, 100, 200):
        values = {}
        for integrator in ("zoh", "rk4"):
            sol = riccati_sweep(s.replace(steps=steps), integrator)
            values[integrator] = sol.value(0, s.q0, s.X0)
            errors[integrator].append(abs(values[integrator] - V_ref))
        gaps.append(abs(values["zoh"] - values["rk4"]))
    zoh_orders, rk4_orders, gap_orders = (observed_orders(e) for e in (errors["zoh"], errors["rk4"], gaps))
    assert all(0.85 < o < 1.15 for o in zoh_orders), (errors["zoh"], zoh_orders)
    assert all(3.7 < o < 4.3 for o in rk4_orders), (errors["rk4"], rk4_orders)
    assert all(0.85 < o < 1.15 for o in gap_orders), (gaps, gap_orders)
    # Every array, not only the value, converges: P, p, k, S, R, m of rk4 at t0.
    sol = riccati_sweep(s.replace(steps=200), "rk4")
    mine = (sol.P[0], sol.p[0], sol.k[0], sol.S[0], sol.R[0], sol.m[0])
    for got, want in zip(mine, reference, strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-8)


def test_euler_converges_at_first_order_once_the_step_is_fine() -> None:
    s = make_scenario(n=2, m=2)
    V_ref = value_of(reference_riccati(s), s.q0, s.X0)
    errors = []
    with warnings.catch_warnings():
        warnings.simplefilter("error", CoarseStepWarning)
        for steps in (100, 200, 400):
            errors.append(abs(riccati_sweep(s.replace(steps=steps), "euler").value(0, s.q0, s.X0) - V_ref))
    assert all(0.85 < o < 1.15 for o in observed_orders(errors)), errors


# --------------------------------------------------------------------------- J = V(t0)


@pytest.mark.parametrize(("n", "m"), [(2, 2), (3, 2), (3, 1)])
def test_cost_along_the_zoh_closed_loop_equals_the_value_to_rounding(n: int, m: int) -> None:
    s = make_scenario(n=n, m=m, steps=60, seed=n + 10 * m, weights=Weights(0.5, 0.8, 0.0, 0.3, 30.0, 20.0))
    result = solve_paper(s, certify_result=False)
    assert result.value_at_t0 is not None
    # The terms of J_h are O(λ‖q_T‖²); rounding is relative to them, not to their small sum.
    scale = s.weights.lambda_center * float(s.target.center @ s.target.center) + abs(result.cost)
    assert abs(result.cost - result.value_at_t0) < 1e-13 * scale * s.steps
    assert result.cost == pytest.approx(sampled_cost(s, result.trajectory), rel=0, abs=0)
    assert result.details["cost_minus_value"] == result.cost - result.value_at_t0


def test_cost_along_the_rk4_closed_loop_tends_to_the_continuous_value_at_first_order() -> None:
    # The continuous controls held over a step (ZOH) and J_h's rectangle rule: J_h − V(t0) = O(h).
    s = make_scenario()
    gaps = []
    for steps in (50, 100, 200):
        r = solve_paper(s.replace(steps=steps, integrator="rk4"), certify_result=False)
        assert r.value_at_t0 is not None
        gaps.append(abs(r.cost - r.value_at_t0))
    assert all(0.8 < o < 1.2 for o in observed_orders(gaps)), gaps


# --------------------------------------------------------------------------- residuals


def test_zoh_arrays_solve_the_discrete_riccati_recursion() -> None:
    s = make_scenario(n=3, m=2, steps=30)
    sol = riccati_sweep(s, "zoh")
    w, h = s.weights, s.h
    E = expm(np.block([[s.A * h, s.B * h], [np.zeros((2, 5))]]))
    Ad, Bd = E[:3, :3], E[:3, 3:]
    Gamma = sum(o.gamma for o in s.obstacles)
    worst = 0.0
    for k in range(s.steps):
        tk = float(s.times[k])
        P1, p1, S1, R1 = sol.P[k + 1], sol.p[k + 1], sol.S[k + 1], sol.R[k + 1]
        Hq = h * w.alpha * np.eye(2) + Bd.T @ P1 @ Bd
        Hx = h * w.beta * np.eye(2) + Bd.T @ S1 @ Bd
        Kq = np.linalg.solve(Hq, Bd.T @ P1 @ Ad)
        Kx = np.linalg.solve(Hx, Bd.T @ S1 @ Ad)
        c = sum(o.gamma * o.center_at(tk, s.t0) for o in s.obstacles)
        d = sum(o.gamma * float(o.center_at(tk, s.t0) @ o.center_at(tk, s.t0)) for o in s.obstacles)
        residuals = [
            sol.P[k] - (-h * Gamma * np.eye(3) + Ad.T @ P1 @ Ad - Ad.T @ P1 @ Bd @ Kq),
            sol.p[k] - (h * c + (Ad - Bd @ Kq).T @ p1),
            sol.k[k] - (-h * d + sol.k[k + 1] - p1 @ Bd @ np.linalg.solve(Hq, Bd.T @ p1)),
            sol.S[k] - (h * w.gamma_shape * np.eye(3) + Ad.T @ S1 @ Ad - Ad.T @ S1 @ Bd @ Kx),
            sol.R[k] - (-h * w.gamma_shape * s.X_ref + (Ad - Bd @ Kx).T @ R1),
            sol.m[k]
            - (
                h * w.gamma_shape * np.sum(s.X_ref**2)
                + sol.m[k + 1]
                - np.trace(R1.T @ Bd @ np.linalg.solve(Hx, Bd.T @ R1))
            ),
            sol.K_center[k] - Kq,
            sol.k_center[k] - np.linalg.solve(Hq, Bd.T @ p1),
            sol.K_shape[k] - Kx,
            sol.k_shape[k] - np.linalg.solve(Hx, Bd.T @ R1),
        ]
        worst = max(worst, *(float(np.max(np.abs(r))) for r in residuals))
    assert worst < 1e-11, worst


def test_rk4_arrays_satisfy_the_riccati_odes_at_fourth_order() -> None:
    # Fourth-order differences of the grid arrays against the right-hand sides of MATH §4: the
    # residual is the O(h⁴) truncation of the stencil plus RK4's O(h⁴) error, so it falls 16× per halving.
    s = make_scenario(n=2, m=2)
    w = s.weights
    G1, G2 = s.B @ s.B.T / w.alpha, s.B @ s.B.T / w.beta
    Gamma = sum(o.gamma for o in s.obstacles)
    residual = []
    for steps in (100, 200, 400):
        sol = riccati_sweep(s.replace(steps=steps), "rk4")
        h, worst = s.replace(steps=steps).h, 0.0
        for k in range(2, steps - 1):
            tk = float(sol.t[k])
            P, p, S, R = sol.P[k], sol.p[k], sol.S[k], sol.R[k]
            c = sum(o.gamma * o.center_at(tk, s.t0) for o in s.obstacles)
            d = sum(o.gamma * float(o.center_at(tk, s.t0) @ o.center_at(tk, s.t0)) for o in s.obstacles)
            # −Ẏ ≈ −(−Y_{k+2} + 8Y_{k+1} − 8Y_{k−1} + Y_{k−2}) / 12h
            parts = [
                (sol.P, P @ s.A + s.A.T @ P - P @ G1 @ P - Gamma * np.eye(2)),
                (sol.p, (s.A - G1 @ P).T @ p + c),
                (sol.k, -p @ G1 @ p - d),
                (sol.S, S @ s.A + s.A.T @ S - S @ G2 @ S + w.gamma_shape * np.eye(2)),
                (sol.R, (s.A - G2 @ S).T @ R - w.gamma_shape * s.X_ref),
                (sol.m, -np.trace(R.T @ G2 @ R) + w.gamma_shape * np.sum(s.X_ref**2)),
            ]
            for Y, rhs in parts:
                dY = (-Y[k + 2] + 8 * Y[k + 1] - 8 * Y[k - 1] + Y[k - 2]) / (12 * h)
                worst = max(worst, float(np.max(np.abs(-dY - rhs))))
        residual.append(worst)
    assert residual[-1] < 1e-7
    assert all(3.6 < o < 4.4 for o in observed_orders(residual)), residual


# --------------------------------------------------------------------------- the optimum, independently


def batch_optimum(s: Scenario) -> tuple[float, FloatArray]:
    """Minimise J_h (MATH §5b) over all controls at once: one linear system, no recursion.

    The state ``z = (q, vec X)`` is eliminated through ``z_k = Φ_k z_0 + Σ_j Γ_kj w_j``
    (``w = (u, vec U)``), so ``J_h(w) = wᵀ𝐇w + 2𝐠ᵀw + const`` and ``w* = −𝐇⁻¹𝐠``.
    Returns ``(J*, w* (N, m + m n))``.
    """
    n, m, N, h = s.n, s.m, s.steps, s.h
    w = s.weights
    nz, nw = n + n * n, m + m * n
    bigA = np.zeros((nz, nz))
    bigA[:n, :n] = s.A
    bigA[n:, n:] = np.kron(np.eye(n), s.A)
    bigB = np.zeros((nz, nw))
    bigB[:n, :m] = s.B
    bigB[n:, m:] = np.kron(np.eye(n), s.B)
    E = expm(np.block([[bigA * h, bigB * h], [np.zeros((nw, nz + nw))]]))
    Ad, Bd = E[:nz, :nz], E[:nz, nz:]
    z0 = np.concatenate([s.q0, s.X0.flatten(order="F")])
    Phi = np.zeros((N + 1, nz, nz))
    Gam = np.zeros((N + 1, nz, N * nw))
    Phi[0] = np.eye(nz)
    for k in range(N):
        Phi[k + 1] = Ad @ Phi[k]
        Gam[k + 1] = Ad @ Gam[k]
        Gam[k + 1][:, k * nw : (k + 1) * nw] = Bd
    ctrl = np.diag(np.concatenate([np.full(m, w.alpha), np.full(m * n, w.beta)]))
    Hmat = np.kron(np.eye(N), h * ctrl)
    g = np.zeros(N * nw)
    const = 0.0
    x_ref = s.X_ref.flatten(order="F")
    for k in range(N + 1):
        if k < N:  # h·(−Σγ_b‖q − q_b‖² + γ_X‖X − X_ref‖²) = zᵀWz + 2ℓᵀz + c0
            W = h * np.diag(
                np.concatenate(
                    [np.full(n, -sum(o.gamma for o in s.obstacles)), np.full(n * n, w.gamma_shape)]
                )
            )
            ell = np.zeros(nz)
            c0 = 0.0
            for o in s.obstacles:
                qb = o.center_at(float(s.times[k]), s.t0)
                ell[:n] += h * o.gamma * qb
                c0 -= h * o.gamma * float(qb @ qb)
            ell[n:] -= h * w.gamma_shape * x_ref
            c0 += h * w.gamma_shape * float(x_ref @ x_ref)
        else:  # λ_q‖q − q_T‖² + λ_X‖X − X_T‖²
            W = np.diag(np.concatenate([np.full(n, w.lambda_center), np.full(n * n, w.lambda_shape)]))
            xT = s.target.shape.flatten(order="F")
            ell = -np.concatenate([w.lambda_center * s.target.center, w.lambda_shape * xT])
            c0 = w.lambda_center * float(s.target.center @ s.target.center) + w.lambda_shape * float(xT @ xT)
        a = Phi[k] @ z0
        Hmat += Gam[k].T @ W @ Gam[k]
        g += Gam[k].T @ (W @ a + ell)
        const += float(a @ W @ a + 2 * ell @ a + c0)
    w_opt = -np.linalg.solve(Hmat, g)
    assert np.linalg.eigvalsh(0.5 * (Hmat + Hmat.T))[0] > 0
    J = float(w_opt @ Hmat @ w_opt + 2 * g @ w_opt + const)
    return J, w_opt.reshape(N, nw)


@pytest.mark.parametrize(("n", "m", "seed"), [(2, 2, 1), (3, 2, 2), (2, 1, 3)])
def test_zoh_optimum_agrees_with_a_direct_batch_solve(n: int, m: int, seed: int) -> None:
    s = make_scenario(
        n=n, m=m, steps=15, seed=seed, gammas=(0.9, 0.4, 0.3), weights=Weights(0.6, 0.9, 0, 0.5, 8.0, 5.0)
    )
    J, w_opt = batch_optimum(s)
    r = solve_paper(s, certify_result=False)
    tr = r.trajectory
    w_mine = np.concatenate([tr.u, np.swapaxes(tr.U, 1, 2).reshape(s.steps, -1)], axis=1)
    np.testing.assert_allclose(w_mine, w_opt, rtol=1e-9, atol=1e-9 * np.max(np.abs(w_opt)))
    assert r.cost == pytest.approx(J, rel=1e-10)
    assert r.value_at_t0 == pytest.approx(J, rel=1e-10)
    # Optimality in the other direction: any perturbation of the controls costs more.
    rng = np.random.default_rng(seed)
    for _ in range(3):
        U_pert = tr.U + 1e-3 * rng.standard_normal(tr.U.shape)
        u_pert = tr.u + 1e-3 * rng.standard_normal(tr.u.shape)
        assert sampled_cost(s, _rollout_open_loop(s, u_pert, U_pert)) > r.cost


def _rollout_open_loop(s: Scenario, u: FloatArray, U: FloatArray):  # type: ignore[no-untyped-def]
    from ellipsoid_ros.core.dynamics import discretize
    from ellipsoid_ros.core.results import Trajectory

    Ad, Bd = discretize(s.A, s.B, s.h)
    q, X = [s.q0], [s.X0]
    for k in range(s.steps):
        q.append(Ad @ q[-1] + Bd @ u[k])
        X.append(Ad @ X[-1] + Bd @ U[k])
    return Trajectory(t=s.times, q=np.array(q), X=np.array(X), u=u, U=U)


# --------------------------------------------------------------------------- the Kronecker system


@pytest.mark.parametrize("integrator", ["zoh", "rk4", "euler"])
@pytest.mark.parametrize(("n", "m"), [(2, 2), (3, 1)])
def test_full_vectorised_system_agrees_with_the_collapsed_one(integrator: str, n: int, m: int) -> None:
    s = make_scenario(n=n, m=m, steps=120, seed=7, weights=Weights(0.8, 1.2, 0, 0.6, 2.0, 1.5))
    big = riccati_vectorized(s, integrator)
    sol = riccati_sweep(s, integrator)
    I = np.eye(n)
    for i in (0, s.steps // 2, s.steps):
        P_big = np.zeros((n + n * n, n + n * n))
        P_big[:n, :n] = sol.P[i]
        P_big[n:, n:] = np.kron(I, sol.S[i])
        scale = max(1.0, float(np.max(np.abs(big.P[i]))))
        np.testing.assert_allclose(big.P[i], P_big, rtol=0, atol=1e-11 * scale)
        np.testing.assert_allclose(
            big.p[i], np.concatenate([sol.p[i], sol.R[i].flatten(order="F")]), atol=1e-10
        )
        assert big.c[i] == pytest.approx(sol.k[i] + sol.m[i], rel=1e-11, abs=1e-10)


# --------------------------------------------------------------------------- escape (MATH §4)


@pytest.mark.parametrize("integrator", ["zoh", "rk4"])
def test_escape_is_reported_with_the_weights_and_the_time(integrator: str) -> None:
    # A = 0, B = I, α = 1, λ = 10, Γ = 6 + 10: P = 4 tan(atan(10/4) − 4τ) reaches −∞ at
    # τ* = (atan(2.5) + π/2)/4 ≈ 0.690, i.e. t ≈ 0.31 on [0, 1].
    s = simple_scenario(lam=10.0, gammas=(6.0, 10.0), steps=100).replace(integrator=integrator)
    tau_star = (math.atan(10.0 / 4.0) + math.pi / 2) / 4.0
    with pytest.raises(NoSolutionError) as info:
        solve_paper(s, certify_result=False)
    err = info.value
    assert isinstance(err, RiccatiEscapeError)
    assert err.part == "center"
    message = str(err)
    assert "gamma" in message and "'ob0' gamma=6" in message and "'ob1' gamma=10" in message
    assert "\n" not in message
    # Detected where the stage Hessian loses definiteness (P ≈ −α/h): within O(h) of the pole.
    assert abs(err.time - (s.t1 - tau_star)) <= 2.5 * s.h, (err.time, s.t1 - tau_star)
    assert f"t={err.time:.6g}" in message
    assert err.weights["gamma_total"] == 16.0


def test_no_escape_just_inside_the_bound() -> None:
    # Γ = 14 on a horizon of 0.7: τ* = (atan(10/√14) + π/2)/√14 ≈ 0.746 > 0.7, so a solution exists.
    s = simple_scenario(lam=10.0, gammas=(14.0,), steps=200, t1=0.7)
    for integrator in ("zoh", "rk4"):
        r = solve_paper(s.replace(integrator=integrator), certify_result=False)
        assert np.all(np.isfinite(r.trajectory.q))
        assert r.details["riccati"].P[0, 0, 0] < 0  # deep in the indefinite region, still finite


# --------------------------------------------------------------------------- Euler, the seed's Algorithm A1


def test_euler_reproduces_algorithm_a1_and_warns_on_the_seeds_step() -> None:
    # MATH §5a: with λ = 100, α = 1, h = 0.01 the first Euler step sends P to 0: P = λ − hλ²/α.
    s = simple_scenario(lam=100.0, steps=100).replace(integrator="euler")
    with pytest.warns(CoarseStepWarning) as record:
        r = solve_paper(s, certify_result=False)
    message = str(record[0].message)
    assert "zoh" in message and "rk4" in message and "step below" in message
    sol: RiccatiSolution = r.details["riccati"]
    assert sol.stiffness > EULER_STIFFNESS_LIMIT
    np.testing.assert_allclose(sol.P[-2], 0.0, atol=1e-12)
    np.testing.assert_allclose(sol.p[-2], 0.0, atol=1e-12)
    # ...and stays there (A = 0, Γ = 0), so the controls vanish and the container does not move.
    np.testing.assert_allclose(r.trajectory.u, 0.0, atol=1e-12)
    np.testing.assert_allclose(r.trajectory.q, np.broadcast_to(s.q0, r.trajectory.q.shape), atol=1e-12)
    # The suggested step is fine enough: no warning there.
    h_max = float(message.split("step below ")[1].split(" ")[0])
    with warnings.catch_warnings():
        warnings.simplefilter("error", CoarseStepWarning)
        solve_paper(s.replace(steps=math.ceil((s.t1 - s.t0) / h_max) + 1), certify_result=False)


def test_euler_trajectory_is_the_explicit_euler_closed_loop() -> None:
    s = make_scenario(steps=200, integrator="euler")
    r = solve_paper(s, certify_result=False)
    sol: RiccatiSolution = r.details["riccati"]
    tr, h = r.trajectory, s.h
    for k in (0, 57, 199):
        u = -(s.B.T @ (sol.P[k] @ tr.q[k] + sol.p[k])) / s.weights.alpha  # Theorem 1
        U = -(s.B.T @ (sol.S[k] @ tr.X[k] + sol.R[k])) / s.weights.beta
        np.testing.assert_allclose(tr.u[k], u, atol=1e-12)
        np.testing.assert_allclose(tr.U[k], U, atol=1e-12)
        np.testing.assert_allclose(tr.q[k + 1], tr.q[k] + h * (s.A @ tr.q[k] + s.B @ u), atol=1e-12)
        np.testing.assert_allclose(tr.X[k + 1], tr.X[k] + h * (s.A @ tr.X[k] + s.B @ U), atol=1e-12)


def test_euler_that_diverges_raises_and_names_the_fix() -> None:
    # λ = 1000, h = 0.01: P_{N−1} = λ(1 − hλ) = −9000, and onwards to −∞; zoh solves the same problem.
    s = simple_scenario(lam=1000.0, steps=100).replace(integrator="euler")
    with pytest.warns(CoarseStepWarning), pytest.raises(NoSolutionError) as info:
        solve_paper(s, certify_result=False)
    assert not isinstance(info.value, RiccatiEscapeError)
    assert "zoh" in str(info.value) and "step below 0.0001" in str(info.value)
    solve_paper(s.replace(integrator="zoh"), certify_result=False)


# --------------------------------------------------------------------------- closed loop and policy


@pytest.mark.parametrize("integrator", ["zoh", "rk4"])
def test_closed_loop_steps_exactly_with_held_controls(integrator: str) -> None:
    s = make_scenario(n=3, m=2, steps=50, integrator=integrator)
    r = solve_paper(s, certify_result=False)
    tr = r.trajectory
    E = expm(np.block([[s.A * s.h, s.B * s.h], [np.zeros((2, 5))]]))
    Ad, Bd = E[:3, :3], E[:3, 3:]
    np.testing.assert_allclose(tr.q[1:], tr.q[:-1] @ Ad.T + tr.u @ Bd.T, atol=1e-12)
    np.testing.assert_allclose(tr.X[1:], Ad[None] @ tr.X[:-1] + Bd[None] @ tr.U, atol=1e-12)
    again = closed_loop(s, r.details["riccati"])
    np.testing.assert_allclose(again.q, tr.q, atol=0)
    np.testing.assert_allclose(again.U, tr.U, atol=0)


def test_policy_reproduces_the_controls_and_holds_gains_between_and_after_samples() -> None:
    s = make_scenario(n=2, m=2, steps=20)
    r = solve_paper(s, certify_result=False)
    policy = r.policy
    assert isinstance(policy, PaperPolicy)
    tr = r.trajectory
    for k in range(s.steps):
        u, U = policy.control(float(tr.t[k]), tr.q[k], tr.X[k])
        np.testing.assert_allclose(u, tr.u[k], atol=1e-13)
        np.testing.assert_allclose(U, tr.U[k], atol=1e-13)
        assert policy.index(float(tr.t[k]) + 0.999 * s.h) == k
    # Feedback: away from the nominal state the law reacts through the gain.
    dq = np.array([0.1, -0.2])
    u, _ = policy.control(float(tr.t[3]), tr.q[3] + dq, tr.X[3])
    np.testing.assert_allclose(u - tr.u[3], -r.details["riccati"].K_center[3] @ dq, atol=1e-13)
    # Beyond t1 (and before t0) the last (first) gains are held.
    assert policy.index(s.t1 + 5.0) == s.steps - 1 and policy.index(s.t0 - 1.0) == 0
    u_end, U_end = policy.control(s.t1 + 5.0, tr.q[-1], tr.X[-1])
    sol = r.details["riccati"]
    np.testing.assert_allclose(u_end, -(sol.K_center[-1] @ tr.q[-1] + sol.k_center[-1]), atol=1e-13)
    np.testing.assert_allclose(U_end, -(sol.K_shape[-1] @ tr.X[-1] + sol.k_shape[-1]), atol=1e-13)
    assert u.shape == (2,) and U_end.shape == (2, 2)


def test_result_fields_and_the_uncertified_placeholder() -> None:
    s = make_scenario(n=2, m=2, steps=30, weights=Weights(1.0, 1.0, 0.0, 0.0, 1000.0, 1000.0))
    r = solve_paper(s, certify_result=False)
    assert (r.method, r.integrator, r.iterations, r.converged) == ("paper", "zoh", 1, True)
    assert r.trajectory.q.shape == (31, 2) and r.trajectory.U.shape == (30, 2, 2)
    c = r.certificate
    assert not c.certified and "certify_result=False" in c.failures[0]
    assert set(c.max_violation) == set(CONSTRAINT_KEYS)
    assert c.terminal_center_error == pytest.approx(
        float(np.linalg.norm(r.trajectory.q[-1] - s.target.center))
    )
    assert c.reached_target  # λ = 1000 pulls the terminal state into M
    assert r.solve_time_s > 0


def test_moving_obstacle_enters_through_its_position_on_the_grid() -> None:
    # The quadratic part (P) does not see obstacle positions, the linear part (p) does, and the
    # discrete DP stays exact for J_h with the obstacle at q_b(t_k) (MATH §5b).
    moving = make_scenario(steps=40, gammas=(1.2,), moving=True)
    ob = moving.obstacles[0]
    static = moving.replace(
        obstacles=(Obstacle(ob.center, ob.configuration, np.zeros(2), ob.gamma, "static"),)
    )
    a, b = riccati_sweep(moving, "zoh"), riccati_sweep(static, "zoh")
    np.testing.assert_allclose(a.P, b.P, atol=0)
    assert np.max(np.abs(a.p - b.p)) > 1e-3
    np.testing.assert_allclose(a.p[-1], b.p[-1], atol=0)  # the terminal condition has no obstacle term
    r = solve_paper(moving, certify_result=False)
    assert r.value_at_t0 == pytest.approx(r.cost, rel=1e-11)


# --------------------------------------------------------------------------- the two zoh implementations


@pytest.mark.parametrize(
    ("n", "m", "seed", "steps"),
    [(2, 2, 0, 100), (3, 2, 1, 257), (4, 3, 2, 64), (2, 1, 3, 1000), (5, 4, 4, 50), (3, 3, 5, 100)],
)
def test_log_depth_scan_agrees_with_the_plain_loop_to_rounding(n: int, m: int, seed: int, steps: int) -> None:
    s = make_scenario(n=n, m=m, steps=steps, seed=seed, weights=Weights(1.0, 0.8, 0.0, 0.3, 1000.0, 500.0))
    from ellipsoid_ros.core import riccati

    fast = solve_paper(s, certify_result=False)
    slow = solve_paper(s, certify_result=False, zoh_scheme="sequential")
    assert fast.details["zoh_scheme"] == "scan" and slow.details["zoh_scheme"] == "sequential"
    scan = riccati._sweep_zoh_scan(riccati._data(s))
    assert scan is not None and scan.trajectory is not None  # the summed closed loop is compared
    a, b = fast.details["riccati"], slow.details["riccati"]
    for name in ("P", "S"):  # symmetrised, as the loop's
        np.testing.assert_array_equal(getattr(a, name), np.swapaxes(getattr(a, name), -1, -2), name)
    for name in ("P", "p", "S", "R", "K_center", "k_center", "K_shape", "k_shape"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.max(np.abs(x - y)) <= 1e-11 * np.max(np.abs(y)), name
    for name in ("k", "m"):  # constants: rounding relative to the λ‖target‖² they start from
        assert np.max(np.abs(getattr(a, name) - getattr(b, name))) <= 1e-12 * np.max(np.abs(getattr(b, name)))
    np.testing.assert_allclose(fast.trajectory.q, slow.trajectory.q, rtol=0, atol=1e-11)
    np.testing.assert_allclose(fast.trajectory.U, slow.trajectory.U, rtol=0, atol=1e-10)
    assert fast.cost == pytest.approx(slow.cost, rel=1e-12)


def test_scan_steps_aside_when_it_cannot_vouch_for_its_numbers(monkeypatch: pytest.MonkeyPatch) -> None:
    from ellipsoid_ros.core import riccati

    # An escape: some stage Hessian is not positive definite, so the scan declines and the loop
    # reports the error (with the time of the first failure in backward time).
    escaping = simple_scenario(lam=10.0, gammas=(16.0,), steps=100)
    assert riccati._sweep_zoh_scan(riccati._data(escaping)) is None
    # A residual check that nothing passes: the loop runs, and gives the loop's numbers.
    s = make_scenario(n=3, m=2, steps=40)
    reference = solve_paper(s, certify_result=False, zoh_scheme="sequential")
    monkeypatch.setattr(riccati, "ZOH_SCAN_RTOL", -1.0)
    r = solve_paper(s, certify_result=False)
    assert r.details["zoh_scheme"] == "sequential"
    np.testing.assert_array_equal(r.trajectory.U, reference.trajectory.U)
    assert r.cost == reference.cost


def test_scan_steps_its_closed_loop_when_the_summed_one_misses_the_dynamics(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from ellipsoid_ros.core import riccati

    s = make_scenario(n=3, m=2, steps=60, seed=6)
    summed = solve_paper(s, certify_result=False)
    # A dynamics check that nothing passes: the scan keeps its value function and gains, and the
    # closed loop is stepped with them instead of summed (one step at a time: the prefix scan of
    # `_rollout`, held to the same tolerance, is refused too).
    monkeypatch.setattr(riccati, "ROLLOUT_RTOL", -1.0)
    scan = riccati._sweep_zoh_scan(riccati._data(s))
    assert scan is not None and scan.trajectory is None
    stepped = solve_paper(s, certify_result=False)
    assert stepped.details["zoh_scheme"] == "scan"
    for name in ("q", "X", "u", "U"):
        a, b = getattr(stepped.trajectory, name), getattr(summed.trajectory, name)
        assert np.max(np.abs(a - b)) <= 1e-11 * max(1.0, np.max(np.abs(b))), name
    assert stepped.cost == pytest.approx(summed.cost, rel=1e-12)


@pytest.mark.parametrize("r", [1, 2, 3, 4])
def test_the_scans_small_inverses_and_definiteness_test_match_numpy(r: int) -> None:
    from ellipsoid_ros.core import riccati

    rng = np.random.default_rng(r)
    A = rng.normal(size=(2, 7, r, r))
    spd = A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(r)
    indefinite = spd.copy()
    indefinite[1, 3] -= 2.0 * np.linalg.eigvalsh(spd[1, 3])[-1] * np.eye(r)
    cases = [(spd, True), (indefinite, False)]
    # Indefinite with a positive first pivot: only the last pivot fails (r ≥ 2), or the second (r ≥ 3).
    if r >= 2:
        last_fails = spd.copy()
        last_fails[0, 2] = np.eye(r)
        last_fails[0, 2, -1, -2] = last_fails[0, 2, -2, -1] = 2.0
        cases.append((last_fails, False))
    if r >= 3:
        second_fails = spd.copy()
        second_fails[1, 5] = np.eye(r)
        second_fails[1, 5, 0, 1] = second_fails[1, 5, 1, 0] = 2.0
        cases.append((second_fails, False))
    floor = np.full(2, 1e-12)
    for stack, definite in cases:
        last = np.ascontiguousarray(np.moveaxis(stack, 1, -1))  # (2, r, r, K): the scan's layout
        inv, det = riccati._inv_small(last)
        np.testing.assert_allclose(np.moveaxis(inv, -1, 1), np.linalg.inv(stack), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(det, np.linalg.det(stack), rtol=1e-9)
        assert bool(np.all(np.linalg.eigvalsh(stack)[..., 0] > 1e-12)) is definite
        assert riccati._positive_definite(last, det, floor) is definite
    # A non-finite entry fails the test, at every size, and raises nothing.
    broken = np.ascontiguousarray(np.moveaxis(spd, 1, -1))
    broken[1, 0, 0, 4] = np.nan
    broken[0, -1, -1, 1] = np.inf
    with np.errstate(all="ignore"):
        assert not riccati._positive_definite(broken, riccati._inv_small(broken)[1], floor)
    # A singular matrix gives non-finite entries (which the scan's checks refuse), not an exception.
    singular = np.zeros((2, r, r, 3))
    with np.errstate(all="ignore"):
        inv, det = riccati._inv_small(singular)
    assert not np.isfinite(inv).all()
