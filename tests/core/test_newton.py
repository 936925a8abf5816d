"""The Newton (SQP) steps of the constrained method, checked against dense linear algebra.

The batched Riccati sweep must apply the inverse of the backward pass's Hessian; the multipliers
must be those of the step's quadratic program; the steps must reach the same optimum as the
augmented-Lagrangian iterations alone, in fewer iterations.
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest

from ellipsoid_ros.core import ilqr
from ellipsoid_ros.core.constraints import to_vector
from ellipsoid_ros.core.errors import ScenarioError
from ellipsoid_ros.core.scenario import Obstacle, Scenario, load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "config" / "scenarios"


def scenario(name: str, steps: int | None = None) -> Scenario:
    sc = load_scenario(SCENARIOS / f"{name}.yaml")
    return sc if steps is None else sc.replace(steps=steps)


def model_at(sc: Scenario) -> tuple[ilqr._Problem, ilqr._Derivatives, ilqr._Backward]:
    """The Newton model at a solution of ``sc`` (active constraints, positive multipliers).

    Multipliers of points the refinement added are left out: the tests need a model at a real point
    with active constraints, not the solver's exact one.
    """
    result = ilqr.solve_constrained(sc, certify_result=False)
    P = ilqr._problem(sc, ilqr.ConstrainedOptions())
    w = to_vector(result.trajectory.u, result.trajectory.U)
    z = ilqr._simulate(P, w)
    mult = ilqr._Multipliers.zeros(P, 10.0)
    base = result.details["multipliers"]
    for kind in P.kinds:
        value = np.asarray(base[kind], dtype=float)
        setattr(mult, kind, value[: P.C] if value.ndim and value.shape[0] > P.C else value)
    values = ilqr._values(P, z, w, None, mult.obstacle > 0)
    der, solved, _ = ilqr._newton_model(P, z, w, values, mult)
    bw = ilqr._backward(P, der, 0.0)
    assert solved is not None and bw is not None
    return P, der, bw


def dense_hessian(P: ilqr._Problem, der: ilqr._Derivatives) -> tuple[np.ndarray, np.ndarray]:
    """The model's Hessian in the controls ``w`` (states eliminated) and the state map ``z_k(w)``."""
    N, nz, nw = P.N, P.nz, P.nw
    n_w = N * nw
    # z_k = Σ_{j<k} A^{k-1-j} B w_j: the state map, built densely.
    Gz = np.zeros((N + 1, nz, n_w))
    for k in range(N):
        Gz[k + 1] = P.Az @ Gz[k]
        Gz[k + 1][:, k * nw : (k + 1) * nw] += P.Bz
    H = np.zeros((n_w, n_w))
    for k in range(N):
        Ew = np.zeros((nw, n_w))
        Ew[:, k * nw : (k + 1) * nw] = np.eye(nw)
        H += Gz[k].T @ der.lzz[k] @ Gz[k] + Ew.T @ der.lww[k] @ Ew
        H += Ew.T @ der.lwz[k] @ Gz[k] + Gz[k].T @ der.lwz[k].T @ Ew
    H += Gz[N].T @ der.lzz[N] @ Gz[N]
    return H, Gz


@pytest.mark.parametrize("M", [4, 20])  # swept by the scan, and by the loop
def test_lq_responses_apply_the_inverse_of_the_dense_hessian(M: int) -> None:
    assert (M + 1 <= ilqr._SCAN_COLUMNS) == (M == 4)
    sc = scenario("paper_obstacle", steps=12)
    P, der, bw = model_at(sc)
    H, Gz = dense_hessian(P, der)
    assert np.linalg.eigvalsh(0.5 * (H + H.T)).min() > 0.0
    rng = np.random.default_rng(3)
    Rz = rng.normal(size=(P.N + 1, P.nz, M))
    Rw = rng.normal(size=(P.N, P.nw, M))
    extended = ilqr._backward(P, der, 0.0, (Rz, Rw))
    assert extended is not None
    # The extra terms leave the model's own gains as they are (to rounding).
    assert np.allclose(extended.K, bw.K, rtol=1e-12, atol=1e-12 * np.abs(bw.K).max())
    assert np.allclose(extended.d, bw.d, rtol=1e-12, atol=1e-12 * np.abs(bw.d).max())
    dz, dw = ilqr._lq_responses(P, extended)
    assert dz.shape == (P.N + 1, P.nz, M + 1) and dw.shape == (P.N, P.nw, M + 1)
    # Column 0 answers the model's own gradient, the others the extra terms. The linear terms in
    # w: r_w plus the state terms carried through the dynamics.
    Rz_all = np.concatenate([der.lz[:, :, None], Rz], axis=2)
    Rw_all = np.concatenate([der.lw[:, :, None], Rw], axis=2)
    r = Rw_all.reshape(P.N * P.nw, M + 1) + np.einsum("kzw,kzm->wm", Gz, Rz_all)
    expected = -np.linalg.solve(H, r)
    assert np.allclose(
        dw.reshape(P.N * P.nw, M + 1), expected, rtol=1e-8, atol=1e-10 * np.abs(expected).max()
    )
    assert np.allclose(dz, np.einsum("kzw,wm->kzm", Gz, expected), atol=1e-9 * np.abs(dz).max())


def test_the_model_in_the_states_has_the_minimisers_and_the_definiteness_of_the_backward_pass() -> None:
    """With ``ℬ_d`` square and invertible (here ``B = I``), the model solved in the states alone by one
    banded Cholesky solve (:func:`ilqr._band_solve`) answers its gradient and extra linear terms as
    the backward pass and its forward sweep do, gives the inner loop the backward pass's step and
    predicted change, and from its factor the backward pass's gains and value function
    (:func:`ilqr._band_gains`); it refuses the model exactly where the backward pass does."""
    sc = scenario("paper_obstacle", steps=12)
    P, der, bw = model_at(sc)
    assert P.band is not None
    rng = np.random.default_rng(5)
    extra = (rng.normal(size=(P.N + 1, P.nz, 7)), rng.normal(size=(P.N, P.nw, 7)))
    extended = ilqr._backward(P, der, 0.0, extra)
    assert extended is not None
    got = ilqr._band_solve(P, der, extra)
    assert got is not None
    for mine, theirs in zip(got, ilqr._lq_responses(P, extended), strict=True):
        assert mine.shape == theirs.shape
        assert np.allclose(mine, theirs, rtol=1e-9, atol=1e-11 * np.abs(theirs).max())
    # The inner loop's full step from a point on the dynamics, and its predicted change.
    w = rng.normal(size=(P.N, P.nw))
    z = ilqr._simulate(P, w)
    step = ilqr._model_step(P, der, 0.0, z, w)
    assert step is not None
    z_new, w_new = ilqr._rollout(P, z, w, bw)
    assert np.allclose(step[0], z_new, rtol=1e-9, atol=1e-11 * np.abs(z_new).max())
    assert np.allclose(step[1], w_new, rtol=1e-9, atol=1e-11 * np.abs(w_new).max())
    assert step[2:] == pytest.approx((bw.dV1, bw.dV2), rel=1e-9)
    gains = ilqr._band_gains(P, der)
    assert gains is not None
    for name in ("K", "d", "Vz", "Vzz"):
        mine, theirs = getattr(gains, name), getattr(bw, name)
        assert mine.shape == theirs.shape
        assert np.allclose(mine, theirs, rtol=1e-9, atol=1e-10 * np.abs(theirs).max()), name
    assert (gains.dV1, gains.dV2) == pytest.approx((bw.dV1, bw.dV2), rel=1e-9)
    # A stage whose control curvature is made negative enough: neither solves it; a milder
    # change leaves both definite.
    for shift, definite in ((0.5, True), (1e6, False)):
        bent = dataclasses.replace(der, lww=der.lww.copy())
        bent.lww[P.N // 2] -= shift * float(np.min(np.diag(der.lww[P.N // 2]))) * np.eye(P.nw)
        assert (ilqr._backward(P, bent, 0.0) is not None) is definite
        assert (ilqr._band_solve(P, bent) is not None) is definite
        assert (ilqr._model_step(P, bent, 0.0, z, w) is not None) is definite
        assert (ilqr._band_gains(P, bent) is not None) is definite


def test_the_model_stays_with_the_backward_pass_where_b_is_not_square_or_nearly_singular() -> None:
    """No band without a square, well-conditioned ``ℬ_d`` (the 3-D scenario with ``B`` of 3 × 2, a
    nearly singular one): then the backward pass answers, as before."""
    sc = scenario("constrained_3d")
    assert sc.B.shape == (3, 2)
    P = ilqr._problem(sc, ilqr.ConstrainedOptions())
    assert P.Bz.shape == (12, 8) and P.band is None
    assert ilqr._band(np.zeros((6, 6)), np.diag([1.0] * 5 + [1e-12]), 10) is None
    assert ilqr._band(np.zeros((6, 6)), np.eye(6), 10) is not None


@pytest.mark.parametrize("warm", [False, True])
def test_the_solver_takes_the_same_steps_with_the_band_as_with_the_backward_pass(
    warm: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The paper case cold, and warm after the obstacle moved 0.02 into the path (inner iterations,
    Newton steps and the final gains): the same iterations, the same optimum and the same gains
    with the model solved in the states as with the backward pass alone."""
    sc = scenario("paper_obstacle")
    first = ilqr.solve_constrained(sc) if warm else None
    if warm:
        ob = sc.obstacles[0]
        into = ob.center + 0.02 * np.array([1.0, -1.0]) / np.sqrt(2.0)
        sc = sc.replace(obstacles=(dataclasses.replace(ob, center=into),))
    banded = ilqr.solve_constrained(sc, warm_start=first)
    monkeypatch.setattr(ilqr, "_band", lambda *args: None)
    plain = ilqr.solve_constrained(sc, warm_start=first)
    assert banded.certificate.certified and plain.certificate.certified
    assert banded.iterations == plain.iterations
    assert [h["iterations"] for h in banded.details["history"]] == [
        h["iterations"] for h in plain.details["history"]
    ]
    assert banded.details["objective"] == pytest.approx(plain.details["objective"], rel=1e-10)
    assert np.allclose(banded.trajectory.u, plain.trajectory.u, atol=1e-8)
    assert np.allclose(banded.details["gains"], plain.details["gains"], rtol=1e-6, atol=1e-6)


def assert_dense_responses(
    P: ilqr._Problem, der: ilqr._Derivatives, rows: ilqr._Rows, position: np.ndarray, bw: ilqr._Backward
) -> None:
    """The forward sweep of ``bw`` (given the rows as extra columns) answers every row as the dense
    Hessian does: row ``i``'s column ``1 + position[i]`` is ``−H⁻¹`` of its linear term."""
    H, Gz = dense_hessian(P, der)
    dz, dw = ilqr._lq_responses(P, bw)
    # Row i's linear term: a_z at z_{stage}, a_w at w_{stage}; through the dynamics onto w.
    r = np.zeros((P.N * P.nw, rows.stage.size))
    for i, k in enumerate(rows.stage):
        r[:, i] = Gz[k].T @ rows.a[i, : P.nz]
        if k < P.N:
            r[k * P.nw : (k + 1) * P.nw, i] += rows.a[i, P.nz :]
    expected = -np.linalg.solve(H, r)
    got = dw.reshape(P.N * P.nw, rows.stage.size + 1)[:, 1 + position]
    assert np.allclose(got, expected, rtol=1e-8, atol=1e-10 * np.abs(expected).max())
    states = np.einsum("kzw,wm->kzm", Gz, expected)
    assert np.allclose(dz[:, :, 1 + position], states, atol=1e-9 * np.abs(states).max())


def test_row_columns_by_decreasing_stage_skip_nothing_live() -> None:
    """The Newton step's rows as extra columns by decreasing stage, each step of the backward pass
    carrying only the rows of its stage and later: the same feed-forwards as all columns on every
    step, and the same responses as the dense Hessian, row by row through ``position``."""
    sc = scenario("paper_obstacle", steps=12)
    P, der, _ = model_at(sc)
    rng = np.random.default_rng(11)
    stage = np.array([3, P.N, 0, 7, 3, 11, P.N, 5])  # unsorted, repeated, t1 and the fixed start
    a = rng.normal(size=(stage.size, P.nz + P.nw))
    a[stage == P.N, P.nz :] = 0.0  # t1 has no control
    rows = ilqr._Rows(stage, a, np.zeros(stage.size), np.zeros(stage.size), [])
    order, position, live = ilqr._column_order(P, rows)
    assert np.all(np.diff(stage[order]) <= 0) and np.array_equal(order[position], np.arange(stage.size))
    assert np.array_equal(live, [int(np.sum(stage >= k)) for k in range(P.N)])
    extra = ilqr._row_terms(P, rows, order)
    skipping = ilqr._backward(P, der, 0.0, extra, live)
    carrying = ilqr._backward(P, der, 0.0, extra)
    assert skipping is not None and carrying is not None
    assert skipping.D is not None and carrying.D is not None
    assert np.allclose(skipping.D, carrying.D, rtol=1e-12, atol=1e-12 * np.abs(carrying.D).max())
    assert_dense_responses(P, der, rows, position, skipping)


def test_columns_before_the_earliest_row_ride_on_a_basis() -> None:
    """With more columns than ``2 nz`` and no row before stage ``s``, the steps before ``s`` carry the
    unit basis of the states instead of the columns: the same feed-forwards as carrying every
    column on every step, and the same responses as the dense Hessian."""
    sc = scenario("paper_obstacle", steps=12)
    P, der, _ = model_at(sc)
    rng = np.random.default_rng(5)
    stage = np.concatenate([rng.integers(5, P.N, size=2 * P.nz + 3), [P.N, P.N, 5]])
    assert stage.size > 2 * P.nz and stage.min() == 5
    a = rng.normal(size=(stage.size, P.nz + P.nw))
    a[stage == P.N, P.nz :] = 0.0
    rows = ilqr._Rows(stage, a, np.zeros(stage.size), np.zeros(stage.size), [])
    order, position, live = ilqr._column_order(P, rows)
    extra = ilqr._row_terms(P, rows, order)
    basis = ilqr._backward(P, der, 0.0, extra, live)
    carrying = ilqr._backward(P, der, 0.0, extra)
    assert basis is not None and carrying is not None
    assert basis.D is not None and carrying.D is not None
    scale = np.abs(carrying.D).max()
    assert np.abs(carrying.D[:5, :, 1:]).max() > 1e-3 * scale  # the early steps do carry the rows
    assert np.allclose(basis.D, carrying.D, rtol=1e-12, atol=1e-12 * scale)
    assert np.array_equal(basis.K, carrying.K) and np.array_equal(basis.Vzz, carrying.Vzz)
    assert_dense_responses(P, der, rows, position, basis)


def test_extra_linear_terms_need_the_unregularised_model() -> None:
    P, der, _ = model_at(scenario("paper_obstacle", steps=12))
    extra = (np.zeros((P.N + 1, P.nz, 1)), np.zeros((P.N, P.nw, 1)))
    with pytest.raises(ValueError, match="unregularised"):
        ilqr._backward(P, der, 1e-3, extra)


def brute_force_qp(H: np.ndarray, g: np.ndarray, J: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Multipliers of ``min ½δᵀHδ + gᵀδ`` s.t. ``c + Jδ ≤ 0``, by trying every active set."""
    M = c.size
    for size in range(M + 1):
        for active in itertools.combinations(range(M), size):
            idx = list(active)
            K = np.block([[H, J[idx].T], [J[idx], np.zeros((size, size))]])
            sol = np.linalg.solve(K, np.concatenate([-g, -c[idx]]))
            delta, mu_a = sol[: g.size], sol[g.size :]
            mu = np.zeros(M)
            mu[idx] = mu_a
            if np.all(mu >= -1e-10) and np.all(c + J @ delta <= 1e-10):
                return mu
    raise AssertionError("no active set satisfies the KKT conditions")


def test_qp_multipliers_are_those_of_the_step_quadratic_program() -> None:
    rng = np.random.default_rng(7)
    for trial in range(20):
        n, M = 6, 4
        A = rng.normal(size=(n, n))
        H = A @ A.T + n * np.eye(n)
        J = rng.normal(size=(M, n))
        c = rng.normal(size=M)
        g0 = rng.normal(size=n)
        lam = np.abs(rng.normal(size=M)) * (trial % 2)  # the model's gradient carries λ
        g = g0 + J.T @ lam
        G = J @ np.linalg.solve(H, J.T)
        r = c - J @ np.linalg.solve(H, g)
        mu = ilqr._qp_multipliers(G, r, lam)
        assert mu is not None
        assert np.allclose(mu, brute_force_qp(H, g0, J, c), atol=1e-7)


def correction_inputs(
    steps: int,
) -> tuple[ilqr._Problem, ilqr._Rows, ilqr._Values, np.ndarray, np.ndarray, np.ndarray]:
    """The paper case's solution with its clearance multipliers: the rows, values, ``G`` and responses."""
    sc = scenario("paper_obstacle", steps=steps)
    result = ilqr.solve_constrained(sc, certify_result=False)
    P = ilqr._problem(sc, ilqr.ConstrainedOptions())
    w = to_vector(result.trajectory.u, result.trajectory.U)
    z = ilqr._simulate(P, w)
    mult = ilqr._Multipliers.zeros(P, 10.0)
    mult.obstacle = np.asarray(result.details["multipliers"]["obstacle"], dtype=float)[: P.C]
    values = ilqr._values(P, z, w, None, mult.obstacle > 0)
    rows = ilqr._active_rows(P, z, w, values, mult)
    assert rows.c.size > 0
    _, solved, _ = ilqr._newton_model(P, z, w, values, mult, ilqr._row_terms(P, rows))
    assert solved is not None
    M = rows.c.size
    dz, dw = solved
    Y = np.zeros((P.N + 1, P.nz + P.nw, M + 1))
    Y[:, : P.nz] = dz
    Y[: P.N, P.nz :] = dw
    G = -np.einsum("iy,iyc->ic", rows.a, Y[rows.stage])[:, 1:]
    return P, rows, values, 0.5 * (G + G.T), dz, dw


def correction_change(
    P: ilqr._Problem, rows: ilqr._Rows, correction: tuple[np.ndarray, np.ndarray]
) -> np.ndarray:
    """``J δ_c`` from the rows' own gradients at their stages (not from ``G``)."""
    Yc = np.zeros((P.N + 1, P.nz + P.nw))
    Yc[:, : P.nz], Yc[: P.N, P.nz :] = correction
    return np.asarray(np.einsum("iy,iy->i", rows.a, Yc[rows.stage]))


def test_second_order_correction_zeroes_the_active_rows_to_first_order() -> None:
    """``J_A δ_c = −c_A(trial)`` on the rows the QP keeps active, with ``J δ_c`` formed from the rows'
    own gradients at their stages (not from ``G``), so the responses' sign and layout are checked."""
    P, rows, values, G, dz, dw = correction_inputs(12)
    lam = rows.lam.copy()
    # A trial point whose clearances all came out 0.01 short (the curvature the step missed).
    trial = dataclasses.replace(values, obstacle=values.obstacle + 0.01)
    correction = ilqr._second_order_correction(P, rows, lam, G, dz, dw, trial)
    assert correction is not None
    J_delta = correction_change(P, rows, correction)
    active = lam > 0.0
    c_trial = rows.c + 0.01
    y = np.linalg.lstsq(G[np.ix_(active, active)], c_trial[active], rcond=1e-10)[0]
    assert np.allclose(J_delta[active], -G[np.ix_(active, active)] @ y, atol=1e-9)
    residual = np.linalg.norm(J_delta[active] + c_trial[active])
    if np.linalg.cond(G[np.ix_(active, active)]) < 1e8:
        assert residual <= 1e-7 * np.linalg.norm(c_trial[active])
    assert ilqr._second_order_correction(P, rows, np.zeros_like(lam), G, dz, dw, trial) is None


def test_newton_steps_reach_the_same_optimum_in_fewer_iterations() -> None:
    for name in ("paper_obstacle", "gap", "constrained_3d"):
        sc = scenario(name)
        with_steps = ilqr.solve_constrained(sc)
        without = ilqr.solve_constrained(sc, newton_steps=0)
        assert with_steps.certificate.certified and without.certificate.certified, name
        a, b = with_steps.details["objective"], without.details["objective"]
        assert abs(a - b) <= 1e-6 * abs(b), (name, a, b)
        assert with_steps.iterations < without.iterations, name
        assert any("newton_passes" in h for h in with_steps.details["history"]), name
        assert not any("newton_passes" in h for h in without.details["history"]), name


def test_exact_size_curvature_is_the_whole_hessian_of_minus_sigma_min() -> None:
    rng = np.random.default_rng(5)
    for n in (2, 3):
        X = rng.normal(size=(n, n))
        z0, eps = X.T.ravel(), 1e-4

        def minus_smin(z: np.ndarray, n: int = n) -> float:
            return -float(np.linalg.svd(z.reshape(n, n).T, compute_uv=False)[-1])

        E = np.eye(n * n) * eps
        fd = np.array(
            [
                [
                    (
                        minus_smin(z0 + a + b)
                        - minus_smin(z0 + a - b)
                        - minus_smin(z0 - a + b)
                        + minus_smin(z0 - a - b)
                    )
                    / (4 * eps * eps)
                    for b in E
                ]
                for a in E
            ]
        )
        exact = ilqr._sigma_min_curvature(X[None], exact=True)[0]
        assert np.abs(exact - fd).max() <= 1e-5 * (1.0 + np.abs(fd).max())


def test_newton_options_are_validated() -> None:
    sc = scenario("paper_obstacle", steps=10)
    for name, value in (("newton_steps", -1), ("newton_violation", -1.0)):
        with pytest.raises(ScenarioError, match=name):
            ilqr.solve_constrained(sc, **{name: value})


def test_active_rows_are_the_constraint_gradients_at_their_stage() -> None:
    """Every kind of row, at base, terminal and refinement check points, against central differences
    of the constraint values in the variables ``(z_k, w_k)`` of the row's stage."""
    sc = scenario("paper_obstacle", steps=20)
    result = ilqr.solve_constrained(sc, certify_result=False)
    P = ilqr._problem(sc, ilqr.ConstrainedOptions())
    mult = ilqr._Multipliers.zeros(P, 10.0)
    ilqr._add_points(P, mult, np.array([3, 11]), np.array([0.37, 0.81]))  # two refinement points
    w = to_vector(result.trajectory.u, result.trajectory.U)
    z = ilqr._simulate(P, w)
    # A positive multiplier on a few points of every kind puts them in the active set.
    picked = np.array([1, P.S * 7 + 3, P.C - 1, P.C, P.C + 1])  # base, base, t1, the two extra points
    mult.obstacle[picked] = 1.0
    mult.size_max[picked] = 1.0
    mult.size_min[picked] = 1.0
    mult.control_u[[2, 9]] = 1.0
    mult.control_U[[4]] = 1.0
    mult.target_center = np.asarray(1.0)
    mult.target_configuration = np.asarray(1.0)
    v = ilqr._values(P, z, w, None, np.ones((P.points, P.nb), dtype=bool))
    rows = ilqr._active_rows(P, z, w, v, mult)
    kinds = {kind for kind, _, _ in rows.blocks}
    assert kinds == set(P.kinds), kinds
    assert int(np.sum(rows.stage == P.N)) >= 5  # t1's three state constraints and the two target rows
    eps = 1e-6
    checked = 0
    for b, (kind, first, index) in enumerate(rows.blocks):
        last = rows.blocks[b + 1][1] if b + 1 < len(rows.blocks) else rows.c.size
        for i in range(first, last):
            k = int(rows.stage[i])
            fd = np.zeros(P.nz + P.nw)
            for j in range(P.nz + P.nw):
                values = []
                for sign in (1.0, -1.0):
                    zp, wp = z.copy(), w.copy()
                    if j < P.nz:
                        zp[k, j] += sign * eps
                    elif k < P.N:
                        wp[k, j - P.nz] += sign * eps
                    vp = ilqr._values(P, zp, wp, v.obstacle_l, np.ones((P.points, P.nb), dtype=bool))
                    c = np.atleast_1d(np.asarray(getattr(vp, kind), dtype=float)[index])
                    values.append(float(c[i - first]))
                fd[j] = (values[0] - values[1]) / (2 * eps)
            assert np.allclose(rows.a[i], fd, atol=2e-6 * (1.0 + np.abs(fd).max())), (kind, i, rows.a[i], fd)
            checked += 1
    assert checked == rows.c.size


def test_far_points_are_judged_by_a_lower_bound_of_the_signed_distance() -> None:
    """Points the solver does not evaluate exactly (the bound proves them inactive) get a constraint value
    no smaller than the exact one: the bound never hides a violation, and such points are inactive."""
    from ellipsoid_ros.core.ellipsoid import signed_distances

    sc = scenario("paper_obstacle", steps=40)
    P = ilqr._problem(sc, ilqr.ConstrainedOptions())
    rng = np.random.default_rng(8)
    w = ilqr._unconstrained_controls(P) + 0.5 * rng.normal(size=(P.N, P.nw))
    z = ilqr._simulate(P, w)
    v = ilqr._values(P, z, w, None)
    exact = signed_distances(v.qc, np.einsum("kij,klj->kil", v.Xc, v.Xc), P.q_b[:, 0], P.Q_b[0]).values
    c_exact = P.delta + P.margin - exact
    assert np.all(v.obstacle[:, 0] >= c_exact - 1e-9)
    far = v.obstacle[:, 0] < -ilqr._FAR
    assert far.any() and (~far).any()  # both kinds of points are in this path
    assert np.all(c_exact[far] < -ilqr._FAR)


def test_closed_form_symmetric_eigen_agrees_with_lapack() -> None:
    """The solver's 2 × 2 eigen decomposition: eigenvalues ascending as ``eigh``'s, orthonormal
    eigenvectors with the same projectors, on random, tiny, rank-one and multiple-eigenvalue cases."""
    rng = np.random.default_rng(4)
    X = rng.normal(size=(3000, 2, 2))
    X[:10] *= 1e-6
    X[10:20, 1] = X[10:20, 0]  # rank one
    Q = X @ np.swapaxes(X, 1, 2)
    Q[20:30] = 3.0 * np.eye(2)  # a double eigenvalue: any orthonormal pair
    lam, V = ilqr._symmetric_eigen(Q)
    lam_ref, V_ref = np.linalg.eigh(Q)
    assert np.allclose(lam, lam_ref, rtol=0.0, atol=1e-15 * np.abs(Q).max())
    assert np.allclose(Q @ V, V * lam[:, None, :], rtol=0.0, atol=1e-14 * np.abs(Q).max())
    assert np.allclose(np.swapaxes(V, 1, 2) @ V, np.eye(2), atol=1e-15)
    projector = V[30:, :, 0, None] * V[30:, None, :, 0]
    expected = V_ref[30:, :, 0, None] * V_ref[30:, None, :, 0]
    assert np.allclose(projector, expected, atol=1e-12)
    Y = rng.normal(size=(20, 3, 3))  # other sizes go to LAPACK
    lam3, _ = ilqr._symmetric_eigen(Y @ np.swapaxes(Y, 1, 2))
    assert np.allclose(lam3, np.linalg.eigvalsh(Y @ np.swapaxes(Y, 1, 2)))


def test_a_rejected_newton_step_is_also_corrected_on_the_rows_it_breaks() -> None:
    """A 3-D container held at ``r_min`` past an added ball (the bench's 3-D case and its
    "obstacle added" perturbation): hundreds of near-parallel ``size_min`` rows, of which the
    QP keeps few. With the outer loop's penalties in the Newton model, the correction of only
    those left the full steps rejected (step fractions 0.25 and 0.125 for ten passes, 31
    iterations), and with the rows the trial point breaks it took 20; with the model's penalties
    at ``_NEWTON_PENALTY`` (a hundredth) and the 2e-3 settling, 23 with or without them."""
    sc = scenario("example_3d")
    ball = Obstacle(
        center=np.array([0.8139602149066834, 0.6860397850933169, 0.5]),
        configuration=0.15**2 * np.eye(3),
        velocity=np.zeros(3),
        gamma=0.0,
        name="added",
    )
    result = ilqr.solve_constrained(sc.replace(obstacles=(*sc.obstacles, ball)))
    assert result.certificate.certified, result.certificate.failures
    assert result.iterations <= 25, result.iterations


def test_the_wide_correction_also_zeroes_the_broken_rows_the_qp_left_out() -> None:
    P, rows, values, G, dz, dw = correction_inputs(40)  # three contact points carry multipliers
    lam = rows.lam.copy()
    assert np.count_nonzero(lam > 0) >= 2
    lam[np.flatnonzero(lam > 0)[0]] = 0.0  # one row the QP left out
    trial = dataclasses.replace(values, obstacle=values.obstacle + 0.01)  # every row broken
    c_trial = rows.c + 0.01
    for wide, chosen in ((False, lam > 0.0), (True, (lam > 0.0) | (c_trial > 0.0))):
        correction = ilqr._second_order_correction(P, rows, lam, G, dz, dw, trial, wide)
        assert correction is not None
        J_delta = correction_change(P, rows, correction)
        y = np.linalg.lstsq(G[np.ix_(chosen, chosen)], c_trial[chosen], rcond=1e-10)[0]
        assert np.allclose(J_delta[chosen], -G[np.ix_(chosen, chosen)] @ y, atol=1e-9), wide
    # wide adds nothing when the trial point breaks no row beyond the QP's: no second attempt
    assert [kind for kind, _, _ in rows.blocks] == ["obstacle"]
    ci, bi = rows.blocks[0][2]
    held = rows.lam > 0.0
    only_held = np.full_like(values.obstacle, -1.0)
    only_held[ci[held], bi[held]] = 0.01
    kept = dataclasses.replace(values, obstacle=only_held)
    assert ilqr._second_order_correction(P, rows, rows.lam, G, dz, dw, kept, True) is None
    assert ilqr._second_order_correction(P, rows, rows.lam, G, dz, dw, kept, False) is not None


def newton_point(
    sc: Scenario,
) -> tuple[ilqr._Problem, np.ndarray, np.ndarray, ilqr._Values, ilqr._Multipliers]:
    """A point of ``sc``'s solution with its multipliers, as :func:`model_at` takes it."""
    result = ilqr.solve_constrained(sc, certify_result=False)
    P = ilqr._problem(sc, ilqr.ConstrainedOptions())
    w = to_vector(result.trajectory.u, result.trajectory.U)
    z = ilqr._simulate(P, w)
    mult = ilqr._Multipliers.zeros(P, 10.0)
    for kind in P.kinds:
        value = np.asarray(result.details["multipliers"][kind], dtype=float)
        setattr(mult, kind, value[: P.C] if value.ndim and value.shape[0] > P.C else value)
    return P, z, w, ilqr._values(P, z, w, None, mult.obstacle > 0), mult


def test_the_newton_model_raises_its_penalties_only_until_its_backward_pass_is_definite(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The model starts at ``_NEWTON_PENALTY`` times the outer loop's penalties, a hundredfold more
    for each backward pass that is not positive definite, up to ``_NEWTON_PENALTY_MAX``; past that,
    the Gauss–Newton model at the outer loop's own penalties."""
    P, z, w, values, mult = newton_point(scenario("paper_obstacle"))
    responses = ilqr._responses
    seen: list[int] = []  # one entry per model solved

    def refusing(count: int):  # type: ignore[no-untyped-def]
        """The model's solve, reported not positive definite for its first ``count`` calls."""

        def run(P_, der, extra=None, live=None):  # type: ignore[no-untyped-def]
            seen.append(len(seen))
            return None if len(seen) <= count else responses(P_, der, extra, live)

        return run

    for refused, expected in ((0, ilqr._NEWTON_PENALTY), (2, 1e4 * ilqr._NEWTON_PENALTY)):
        seen.clear()
        monkeypatch.setattr(ilqr, "_responses", refusing(refused))
        der, solved, penalty = ilqr._newton_model(P, z, w, values, mult)
        assert solved is not None and len(seen) == refused + 1
        assert penalty == pytest.approx(expected, rel=1e-12)
        model = dataclasses.replace(mult, rho={k: expected * r for k, r in mult.rho.items()})
        assert np.array_equal(der.lzz, ilqr._derivatives(P, z, w, values, model, exact=True).lzz)
    # A later pass starts where the last one ended.
    seen.clear()
    monkeypatch.setattr(ilqr, "_responses", refusing(0))
    assert ilqr._newton_model(P, z, w, values, mult, None, 1.0)[2] == 1.0
    # Never definite: the outer loop's Gauss–Newton model, after 0.01, 1, 100, 1e4, 1e6.
    seen.clear()
    monkeypatch.setattr(ilqr, "_responses", refusing(5))
    der, solved, penalty = ilqr._newton_model(P, z, w, values, mult)
    assert solved is not None and len(seen) == 6 and penalty == ilqr._NEWTON_PENALTY
    assert np.array_equal(der.lzz, ilqr._derivatives(P, z, w, values, mult).lzz)


def test_low_model_penalties_save_a_newton_pass_when_an_obstacle_moves_into_the_path(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The bench's "obstacle moved 0.02 into the path" warm start of the paper scenario: dozens of
    violated check points, of which the QP keeps ten. The outer loop's penalties in the model pull
    all of them to equality and bend the first step (three Newton passes); at a hundredth of them
    the first step is the QP's, and two passes settle at the same optimum."""
    sc = scenario("paper_obstacle")
    first = ilqr.solve_constrained(sc)
    ob = sc.obstacles[0]
    into = ob.center + 0.02 * np.array([1.0, -1.0]) / np.sqrt(2.0)  # towards the path (0, 0) → (4, 4)
    moved = sc.replace(obstacles=(dataclasses.replace(ob, center=into),))
    passes, objective = {}, {}
    for penalty in (ilqr._NEWTON_PENALTY, 1.0):
        monkeypatch.setattr(ilqr, "_NEWTON_PENALTY", penalty)
        result = ilqr.solve_constrained(moved, warm_start=first)
        assert result.certificate.certified, (penalty, result.message)
        passes[penalty] = sum(h.get("newton_passes", 0.0) for h in result.details["history"])
        objective[penalty] = result.details["objective"]
    assert passes[0.01] <= 2 < passes[1.0], passes
    assert abs(objective[0.01] - objective[1.0]) <= 1e-8 * objective[1.0]
