"""Baseline: CasADi + IPOPT on the same discrete problems as the project's solvers.

Two problems, both on the zero-order-hold grid of MATH §5b (``A_d, B_d`` from
``core.dynamics.discretize``), with the states ``q_k, X_k`` (``k = 0..N``) and the
controls ``u_k, U_k`` (``k = 0..N−1``) as decision variables, the dynamics as
equality constraints and ``q_0, X_0`` fixed by equal bounds:

**Constrained problem** (the one ``core/ilqr.solve_constrained`` solves, MATH §6):
minimise ``J_h`` with ``γ_b = 0``::

    J_h = Σ_k h (α‖u_k‖² + β‖U_k‖_F² + γ_X‖X_k − X_ref‖_F²) + λ_q‖q_N − q_T‖² + λ_X‖X_N − X_T‖_F²

subject to the constraints of ``core.ilqr`` (same defaults: ``substeps = 8``,
``margin = 1e-6``, the target set enforced). The size and clearance constraints
hold at the check points ``t_k + j h / S`` (``j = 0..S−1``) and ``t1``, where the
state under the held control is ``A_d(σ) q_k + B_d(σ) u_k`` (linear in the
variables, so exact); every inequality is tightened by ``margin``:

* (3) ``‖u_k‖² ≤ (μ − margin)²`` and ``‖U_k‖_F² ≤ (ν − margin)²``, when finite;
* target set ``‖q_N − q_T‖² ≤ (ε_q − margin)²``, ``‖X_N X_Nᵀ − Q_T‖_F² ≤ (ε_Q − margin)²``;
* (4), (5) ``r_max² I − X Xᵀ ⪰ 0`` and ``X Xᵀ − r_min² I ⪰ 0`` (bounds tightened), written as
  ``e_j(M) ≥ 0`` for ``j = 1..n``, the coefficients of the characteristic
  polynomial of the symmetric matrix ``M`` (elementary symmetric functions of its
  eigenvalues, from the traces of its powers by Newton's identities). A symmetric
  matrix is positive semidefinite exactly when all of them are ``≥ 0`` (its
  characteristic polynomial is real-rooted with alternating signs, so it has no
  negative root, by Descartes): an exact, polynomial (smooth) description in any
  dimension. In 2-D it is the trace/determinant test. Where several eigenvalues
  sit on a bound at once the constraint gradients are linearly dependent (LICQ
  fails there); IPOPT copes with that in practice;
* (6) exact clearance, for every obstacle ``b`` and check point ``p`` (time ``t_p``,
  state ``q_p, X_p``), with an auxiliary ``l_{bp} ∈ Rⁿ``::

      ‖l‖² = 1,   ⟨l, q_p − q_b(t_p)⟩ − sqrt(‖X_pᵀ l‖² + ε) − sqrt(lᵀ Q_b l + ε) ≥ δ + margin.

  Why this is ``sd ≥ δ`` (MATH §3): write ``g(l) = ⟨l, d⟩ − ‖X_kᵀl‖ − ‖Q_b^{1/2}l‖``
  (``ε = 0``); ``sd = max_{‖l‖=1} g``, so some unit ``l`` has ``g(l) ≥ δ`` exactly
  when ``sd ≥ δ``. With ``ε > 0`` the smoothed ``g_ε ≤ g``, so ``g_ε ≥ δ`` still
  implies ``sd ≥ δ`` (never optimistic), and it costs at most ``2√ε`` of clearance
  (``sqrt(a + ε) ≤ sqrt(a) + √ε``): with the default ``ε = 1e-12`` that is 2e-6
  length units, below IPOPT's ``constr_viol_tol``. ``g`` is concave in ``l``;
  jointly with ``q`` the problem is nonconvex (bilinear ``⟨l, q⟩``), as is the
  original.

  The ball ``‖l‖² ≤ 1`` (``unit="ball"``) is also exact for ``δ > 0``: ``g`` is
  positively homogeneous, so ``‖l‖ ≤ 1`` and ``g(l) ≥ δ > 0`` give ``l ≠ 0`` and
  ``sd ≥ g(l/‖l‖) = g(l)/‖l‖ ≥ δ``; conversely the unit maximiser is in the ball.
  (For ``δ = 0`` the unsmoothed ball version would admit the trivial ``l = 0``, so
  it falls back to the sphere.) It makes the ``l``-part convex, but it has a trap:
  from a start that overlaps an obstacle (``sd < 0``) the least violation over
  the ball is at ``l = 0``, where the constraint's gradient in ``q`` (which is
  ``l``) vanishes, and IPOPT stalls there (seen on the 20-obstacle scenario and on
  a one-step test: ``Maximum_Iterations_Exceeded`` with ``l → 0``). The sphere
  has no such point, so it is the default; the benchmark uses it.

**Paper problem** (the one ``core/riccati.solve_paper`` with ``zoh`` solves exactly,
MATH §5b): the same variables and dynamics, no inequality constraints, and the
cost ``J_h`` *with* the obstacle reward ``−h Σ_b γ_b ‖q_k − q_b(t_k)‖²``. It is a
QP; the reward makes its Hessian indefinite in ``q``, and it has a (unique)
minimum exactly when the Riccati recursion does not escape.

IPOPT runs with the exact Hessian, ``tol = 1e-8``, ``constr_viol_tol = 1e-6``,
``print_level = 0``, MUMPS. The times reported are IPOPT's own ``t_wall_total``
(from the solver statistics) and the wall time of the call; building the CasADi
expression graph and its derivatives is timed separately and is not part of
either.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

try:
    import casadi as ca
except ImportError:  # pragma: no cover - exercised only without the bench extras
    ca = None

__all__ = [
    "CASADI_AVAILABLE",
    "IpoptProblem",
    "IpoptResult",
    "build_constrained",
    "build_paper",
    "clearance_by_auxiliary_vector",
    "initial_guess_vector",
    "sd_witness",
    "solve",
]

CASADI_AVAILABLE = ca is not None

#: IPOPT settings of the brief; ``max_cpu_time`` caps a runaway solve (reported, not hidden).
DEFAULT_OPTIONS: dict[str, Any] = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "ipopt.tol": 1e-8,
    "ipopt.constr_viol_tol": 1e-6,
    "ipopt.hessian_approximation": "exact",
    "ipopt.max_iter": 3000,
    "ipopt.max_cpu_time": 300.0,
    "print_time": False,
    "record_time": True,
}


def _require_casadi() -> None:
    if ca is None:
        raise RuntimeError(
            "casadi is not installed: run `bash scripts/setup.sh --bench` (requirements/bench.txt)"
        )


@dataclass
class IpoptProblem:
    """A built NLP: the CasADi solver, its bounds, and the layout of the decision vector.

    The layout of ``x`` is ``[q (n, N+1), X (n, n(N+1)), u (m, N), U (m, nN), l (n, nb·P)]``,
    each block flattened column-major (CasADi's order); ``X_k`` is columns
    ``kn … kn+n−1`` of the ``X`` block, ``U_k`` likewise, and ``l_{bp}`` for check point
    ``p`` (ordered as :func:`check_points`) is column ``p·nb + b`` of the ``l`` block.
    """

    kind: str
    solver: Any
    n: int
    m: int
    steps: int
    n_obstacles: int
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    parameters: np.ndarray
    build_time_s: float
    offsets: dict[str, tuple[int, int]] = field(default_factory=dict)
    epsilon: float = 1e-12
    scenario: Any = None
    point_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    point_maps: list[PointGroup] = field(default_factory=list)
    extra_points: tuple[tuple[int, float], ...] = ()

    @property
    def n_variables(self) -> int:
        return int(self.lbx.size)

    @property
    def n_constraints(self) -> int:
        return int(self.lbg.size)


@dataclass(frozen=True)
class IpoptResult:
    """The outcome of one IPOPT solve.

    ``q (N+1, n)``, ``X (N+1, n, n)``, ``u (N, m)``, ``U (N, m, n)``; ``objective`` is
    IPOPT's ``f`` at the solution (``J_h`` of the problem it solved, up to the constant
    stage term of the fixed ``q_0, X_0``, which is included).
    """

    q: np.ndarray
    X: np.ndarray
    u: np.ndarray
    U: np.ndarray
    objective: float
    status: str
    success: bool
    iterations: int
    ipopt_time_s: float
    wall_time_s: float
    x: np.ndarray


def _offsets(n: int, m: int, N: int, l_columns: int) -> dict[str, tuple[int, int]]:
    sizes = {"q": n * (N + 1), "X": n * n * (N + 1), "u": m * N, "U": m * n * N, "l": n * l_columns}
    out: dict[str, tuple[int, int]] = {}
    start = 0
    for key, size in sizes.items():
        out[key] = (start, start + size)
        start += size
    return out


def _elementary_symmetric(M: Any, n: int) -> list[Any]:
    """``e_1 … e_n`` of the eigenvalues of ``M`` via Newton's identities (traces of powers)."""
    powers = [M]
    for _ in range(n - 1):
        powers.append(ca.mtimes(powers[-1], M))
    p = [ca.trace(P) for P in powers]
    e = [1]
    for k in range(1, n + 1):
        s = 0
        for i in range(1, k + 1):
            s += (-1) ** (i - 1) * e[k - i] * p[i - 1]
        e.append(s / k)
    return e[1:]


def _grid_obstacles(scenario: Any, first: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres on the grid ``t_first … t_{first+N−1}`` ``(n, nb·N)``, ``vec Q_b`` ``(n², nb)``, ``γ_b``."""
    N = scenario.steps
    return _obstacles_at(scenario, scenario.times[first : first + N])


def _obstacles_at(scenario: Any, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres at ``times`` as columns ``p·nb + b`` ``(n, nb·P)``, ``vec Q_b`` ``(n², nb)``, ``γ_b``."""
    n = scenario.n
    nb = len(scenario.obstacles)
    centers = np.zeros((times.size, nb, n))
    for b, ob in enumerate(scenario.obstacles):
        centers[:, b, :] = ob.center_at(times, scenario.t0)
    flat_centers = centers.reshape(times.size * nb, n).T
    configs = np.zeros((n * n, nb))
    for b, ob in enumerate(scenario.obstacles):
        configs[:, b] = ob.configuration.reshape(-1, order="F")
    return np.ascontiguousarray(flat_centers), configs, scenario.obstacle_gammas()


#: One group of intra-step check points: ``(A_d(σ), B_d(σ), steps k)``; the state is ``A q_k + B u_k``.
PointGroup = tuple[np.ndarray, np.ndarray, np.ndarray]


def check_points(
    scenario: Any, substeps: int, extra: tuple[tuple[int, float], ...] = ()
) -> tuple[np.ndarray, list[PointGroup]]:
    """The check points of (4)–(6), as in ``core.ilqr`` (``t_k + j h / substeps`` and ``t1``).

    Returns the times, ordered as the NLP orders the points — first the samples
    ``t_1 … t_N``, then for ``j = 1 … substeps − 1`` the points ``t_k + j h / substeps``
    (``k = 0 … N−1``), then the ``extra`` points ``(k, s)`` at ``t_k + s h`` (added by
    :func:`solve_refined`) — and the groups ``(A_d(σ), B_d(σ), k)`` of the intra-step
    points (the state there is ``A_d(σ) q_k + B_d(σ) u_k``, exact under the held
    control). ``t_0`` is left out: the initial state is fixed.
    """
    from ellipsoid_ros.core.dynamics import discretize

    t = scenario.times
    N = scenario.steps
    times = [t[1:]]
    groups: list[PointGroup] = []
    for j in range(1, substeps):
        sigma = scenario.h * j / substeps
        A_s, B_s = discretize(scenario.A, scenario.B, sigma)
        groups.append((A_s, B_s, np.arange(N)))
        times.append(t[:-1] + sigma)
    for k, fraction in extra:
        A_s, B_s = discretize(scenario.A, scenario.B, scenario.h * fraction)
        groups.append((A_s, B_s, np.array([k])))
        times.append(np.array([t[k] + scenario.h * fraction]))
    return np.concatenate(times), groups


def _states_at_points(
    q: np.ndarray, X: np.ndarray, u: np.ndarray, U: np.ndarray, groups: list[PointGroup]
) -> tuple[np.ndarray, np.ndarray]:
    """``(q, X)`` at the check points of :func:`check_points` (numpy, for the initial guess)."""
    qs = [q[1:]]
    Xs = [X[1:]]
    for A_s, B_s, ks in groups:
        qs.append(q[ks] @ A_s.T + u[ks] @ B_s.T)
        Xs.append(np.einsum("ij,kjl->kil", A_s, X[ks]) + np.einsum("ij,kjl->kil", B_s, U[ks]))
    return np.concatenate(qs), np.concatenate(Xs)


def _common(scenario: Any, with_l: bool, l_columns: int = 0) -> tuple[Any, ...]:
    """Symbols, blocks and dynamics equalities shared by both problems."""
    from ellipsoid_ros.core.dynamics import discretize

    n, m, N = scenario.n, scenario.m, scenario.steps
    off = _offsets(n, m, N, l_columns if with_l else 0)
    x = ca.SX.sym("x", off["l"][1])

    def block(key: str, rows: int) -> Any:
        a, b = off[key]
        return ca.reshape(x[a:b], rows, (b - a) // rows) if b > a else ca.SX(rows, 0)

    q = block("q", n)
    X = block("X", n)
    u = block("u", m)
    U = block("U", m)
    L = block("l", n)
    A_d, B_d = discretize(scenario.A, scenario.B, scenario.h)
    A_d = ca.DM(A_d)
    B_d = ca.DM(B_d)
    g_dyn = [
        ca.vec(q[:, 1:] - ca.mtimes(A_d, q[:, :-1]) - ca.mtimes(B_d, u)),
        ca.vec(X[:, n:] - ca.mtimes(A_d, X[:, :-n]) - ca.mtimes(B_d, U)),
    ]
    return x, off, q, X, u, U, L, g_dyn


def _fixed_start_bounds(scenario: Any, off: dict[str, tuple[int, int]], size: int) -> tuple[Any, Any]:
    lbx = -np.inf * np.ones(size)
    ubx = np.inf * np.ones(size)
    n = scenario.n
    a = off["q"][0]
    lbx[a : a + n] = ubx[a : a + n] = scenario.q0
    a = off["X"][0]
    lbx[a : a + n * n] = ubx[a : a + n * n] = scenario.X0.reshape(-1, order="F")
    return lbx, ubx


def _tracking_cost(scenario: Any, q: Any, X: Any, u: Any, U: Any) -> Any:
    target = scenario.require_target()
    w = scenario.weights
    n, N, h = scenario.n, scenario.steps, scenario.h
    J = h * w.alpha * ca.sumsqr(u) + h * w.beta * ca.sumsqr(U)
    if w.gamma_shape != 0.0:
        X_ref = ca.repmat(ca.DM(scenario.X_ref), 1, N)
        J += h * w.gamma_shape * ca.sumsqr(X[:, : n * N] - X_ref)
    J += w.lambda_center * ca.sumsqr(q[:, N] - ca.DM(target.center))
    J += w.lambda_shape * ca.sumsqr(X[:, n * N :] - ca.DM(target.shape))
    return J


def build_constrained(
    scenario: Any,
    *,
    substeps: int = 8,
    margin: float = 1e-6,
    enforce_target: bool = True,
    extra_points: tuple[tuple[int, float], ...] = (),
    epsilon: float = 1e-12,
    unit: str = "sphere",
    options: dict[str, Any] | None = None,
) -> IpoptProblem:
    """The exact-clearance NLP of the module docstring for ``scenario`` (its ``γ_b`` are ignored).

    ``substeps``, ``margin`` and ``enforce_target`` mean what they mean in
    ``core.ilqr.ConstrainedOptions`` (defaults equal): the size and clearance
    constraints hold at ``substeps`` points per step, every inequality is tightened
    by ``margin``, and the terminal state must lie in the target set ``M``. Obstacle
    centres at the check points and their configurations are solver parameters, so
    :func:`with_obstacles_moved` can reuse one build for moved obstacles.
    """
    _require_casadi()
    started = time.perf_counter()
    n, m, N = scenario.n, scenario.m, scenario.steps
    nb = len(scenario.obstacles)
    c = scenario.constraints
    times, maps = check_points(scenario, substeps, extra_points)
    n_points = times.size
    x, off, q, X, u, U, L, g_dyn = _common(scenario, with_l=True, l_columns=nb * n_points)
    g: list[Any] = list(g_dyn)
    lbg: list[np.ndarray] = [np.zeros(g_dyn[0].numel()), np.zeros(g_dyn[1].numel())]
    ubg: list[np.ndarray] = [np.zeros(g_dyn[0].numel()), np.zeros(g_dyn[1].numel())]

    def add(expr: Any, lower: float, upper: float) -> None:
        expr = ca.vec(expr)
        g.append(expr)
        lbg.append(np.full(expr.numel(), lower))
        ubg.append(np.full(expr.numel(), upper))

    # States at the check points: samples 1..N, then the intra-step points (linear in the variables).
    q_pts = [q[:, 1:]]
    X_pts = [ca.reshape(X[:, n:], n * n, N)]
    for A_s, B_s, ks in maps:
        if ks.size == N:
            qk, uk, Xk_, Uk_ = q[:, :-1], u, X[:, :-n], U
        else:
            cols = [int(k) for k in ks]
            qk, uk = q[:, cols], u[:, cols]
            Xk_ = ca.horzcat(*[X[:, k * n : (k + 1) * n] for k in cols])
            Uk_ = ca.horzcat(*[U[:, k * n : (k + 1) * n] for k in cols])
        q_pts.append(ca.mtimes(ca.DM(A_s), qk) + ca.mtimes(ca.DM(B_s), uk))
        Xj = ca.mtimes(ca.DM(A_s), Xk_) + ca.mtimes(ca.DM(B_s), Uk_)
        X_pts.append(ca.reshape(Xj, n * n, ks.size))
    q_all = ca.horzcat(*q_pts)  # (n, P)
    X_all = ca.horzcat(*X_pts)  # (n², P), column p = vec X at point p
    # (3) controls
    if math.isfinite(c.mu):
        add(ca.sum1(u**2), -np.inf, (c.mu - margin) ** 2)
    if math.isfinite(c.nu):
        add(ca.sum1(ca.reshape(U, m * n, N) ** 2), -np.inf, (c.nu - margin) ** 2)
    # (4), (5) sizes at every check point, via a mapped per-point function
    if math.isfinite(c.r_max) or c.r_min > 0.0:
        Xk = ca.SX.sym("Xk", n, n)
        Qk = ca.mtimes(Xk, Xk.T)
        terms = []
        if math.isfinite(c.r_max):
            terms += _elementary_symmetric((c.r_max - margin) ** 2 * ca.SX.eye(n) - Qk, n)
        if c.r_min > 0.0:
            terms += _elementary_symmetric(Qk - (c.r_min + margin) ** 2 * ca.SX.eye(n), n)
        size_fn = ca.Function("size", [ca.vec(Xk)], [ca.vertcat(*terms)])
        add(size_fn.map(n_points)(X_all), 0.0, np.inf)
    # (6) exact clearance with the auxiliary vectors, every obstacle and check point
    P = ca.SX.sym("p", n * nb * n_points + n * n * nb)
    if nb > 0:
        centers = ca.reshape(P[: n * nb * n_points], n, nb * n_points)
        configs = ca.reshape(P[n * nb * n_points :], n * n, nb)
        qs, Xs, ls, cs, Qs = (
            ca.SX.sym("q", n),
            ca.SX.sym("X", n, n),
            ca.SX.sym("l", n),
            ca.SX.sym("c", n),
            ca.SX.sym("Qb", n, n),
        )
        clearance = (
            ca.dot(ls, qs - cs)
            - ca.sqrt(ca.sumsqr(ca.mtimes(Xs.T, ls)) + epsilon)
            - ca.sqrt(ca.dot(ls, ca.mtimes(Qs, ls)) + epsilon)
        )
        clear_fn = ca.Function(
            "clearance", [qs, ca.vec(Xs), ls, cs, ca.vec(Qs)], [clearance, ca.sumsqr(ls)]
        ).map(n_points * nb)
        # nb copies of every point, one column per (point p, obstacle b) at index p·nb + b
        q_pairs = ca.reshape(ca.repmat(q_all, nb, 1), n, n_points * nb)
        X_pairs = ca.reshape(ca.repmat(X_all, nb, 1), n * n, n_points * nb)
        Q_pairs = ca.repmat(configs, 1, n_points)
        gap, norm2 = clear_fn(q_pairs, X_pairs, L, centers, Q_pairs)
        add(gap, c.delta + margin, np.inf)
        if unit == "ball" and c.delta > 0.0:
            add(norm2, -np.inf, 1.0)
        else:
            add(norm2, 1.0, 1.0)
    # the target set M (MATH §3)
    target = scenario.require_target()
    if enforce_target:
        add(ca.sumsqr(q[:, N] - ca.DM(target.center)), -np.inf, (target.tolerance_center - margin) ** 2)
        X_N = X[:, n * N :]
        add(
            ca.sumsqr(ca.mtimes(X_N, X_N.T) - ca.DM(target.configuration)),
            -np.inf,
            (target.tolerance_configuration - margin) ** 2,
        )
    J = _tracking_cost(scenario, q, X, u, U)
    nlp = {"x": x, "f": J, "g": ca.vertcat(*g), "p": P}
    opts = dict(DEFAULT_OPTIONS)
    opts.update(options or {})
    solver = ca.nlpsol("constrained", "ipopt", nlp, opts)
    lbx, ubx = _fixed_start_bounds(scenario, off, x.numel())
    problem = IpoptProblem(
        kind="constrained",
        solver=solver,
        n=n,
        m=m,
        steps=N,
        n_obstacles=nb,
        lbx=lbx,
        ubx=ubx,
        lbg=np.concatenate(lbg),
        ubg=np.concatenate(ubg),
        parameters=np.zeros(0),
        build_time_s=0.0,
        offsets=off,
        epsilon=epsilon,
        scenario=scenario,
        point_times=times,
        point_maps=maps,
        extra_points=tuple(extra_points),
    )
    problem.parameters = _parameters(problem, scenario)
    problem.build_time_s = time.perf_counter() - started
    return problem


def _parameters(problem: IpoptProblem, scenario: Any) -> np.ndarray:
    centers, configs, _ = _obstacles_at(scenario, problem.point_times)
    return np.concatenate([centers.reshape(-1, order="F"), configs.reshape(-1, order="F")])


def with_obstacles_moved(problem: IpoptProblem, scenario: Any) -> IpoptProblem:
    """The same built solver for a scenario that differs only in obstacle centres/configurations/q0/X0."""
    if len(scenario.obstacles) != problem.n_obstacles or scenario.steps != problem.steps:
        raise ValueError("with_obstacles_moved: the number of obstacles and steps must not change")
    parameters = _parameters(problem, scenario)
    lbx, ubx = _fixed_start_bounds(scenario, problem.offsets, problem.n_variables)
    new = IpoptProblem(**{**problem.__dict__})
    new.parameters, new.lbx, new.ubx, new.scenario = parameters, lbx, ubx, scenario
    return new


def build_paper(scenario: Any, *, options: dict[str, Any] | None = None) -> IpoptProblem:
    """The paper's discrete problem (MATH §5b): ``J_h`` with the obstacle reward, dynamics only."""
    _require_casadi()
    started = time.perf_counter()
    n, m, N = scenario.n, scenario.m, scenario.steps
    x, off, q, X, u, U, _L, g_dyn = _common(scenario, with_l=False)
    J = _tracking_cost(scenario, q, X, u, U)
    centers_np, _, gammas = _grid_obstacles(scenario, first=0)
    nb = len(scenario.obstacles)
    for b in range(nb):
        if gammas[b] != 0.0:
            cb = ca.DM(centers_np[:, b::nb])  # (n, N): q_b(t_k), k = 0..N−1
            J -= scenario.h * gammas[b] * ca.sumsqr(q[:, :N] - cb)
    opts = dict(DEFAULT_OPTIONS)
    opts.update(options or {})
    solver = ca.nlpsol("paper", "ipopt", {"x": x, "f": J, "g": ca.vertcat(*g_dyn)}, opts)
    lbx, ubx = _fixed_start_bounds(scenario, off, x.numel())
    size = g_dyn[0].numel() + g_dyn[1].numel()
    return IpoptProblem(
        kind="paper",
        solver=solver,
        n=n,
        m=m,
        steps=N,
        n_obstacles=0,
        lbx=lbx,
        ubx=ubx,
        lbg=np.zeros(size),
        ubg=np.zeros(size),
        parameters=np.zeros(0),
        build_time_s=time.perf_counter() - started,
        offsets=off,
        scenario=scenario,
    )


def _fibonacci_sphere(count: int) -> np.ndarray:
    i = np.arange(count) + 0.5
    z = 1.0 - 2.0 * i / count
    r = np.sqrt(1.0 - z * z)
    phi = math.pi * (1.0 + 5.0**0.5) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def sd_witness(d: np.ndarray, Q: np.ndarray, Qb: np.ndarray, resolution: int = 2048) -> tuple[Any, Any]:
    """Approximate ``sd`` and its unit maximiser ``l*`` for many pairs, by a dense direction search.

    Parameters
    ----------
    d : ndarray, shape (P, n)
        ``q − q_b`` per pair.
    Q, Qb : ndarray, shape (P, n, n)
        Configurations of the container and the obstacle.

    Returns
    -------
    sd : ndarray, shape (P,)
    l : ndarray, shape (P, n)

    Notes
    -----
    Used only to initialise the auxiliary vectors (and as a cross-check in tests). In
    2-D it searches ``resolution`` angles and refines by a golden-section step; in
    3-D a Fibonacci sphere of ``resolution`` points followed by projected gradient
    steps. Higher dimensions fall back to random directions.
    """
    P, n = d.shape
    if n == 2:
        theta = np.linspace(0.0, 2 * math.pi, resolution, endpoint=False)
        G = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    elif n == 3:
        G = _fibonacci_sphere(resolution)
    else:
        G = np.random.default_rng(0).standard_normal((resolution * 4, n))
        G /= np.linalg.norm(G, axis=1, keepdims=True)

    def value(L: np.ndarray) -> np.ndarray:  # L: (P, M, n)
        lin = np.einsum("pmi,pi->pm", L, d)
        a = np.einsum("pmi,pij,pmj->pm", L, Q, L)
        b = np.einsum("pmi,pij,pmj->pm", L, Qb, L)
        return lin - np.sqrt(np.maximum(a, 0.0)) - np.sqrt(np.maximum(b, 0.0))

    vals = value(np.broadcast_to(G, (P, *G.shape)))
    best = np.argmax(vals, axis=1)
    if n == 2:
        lo = theta[best] - 2 * math.pi / resolution
        hi = theta[best] + 2 * math.pi / resolution
        golden = (5.0**0.5 - 1.0) / 2.0
        for _ in range(40):
            a = hi - golden * (hi - lo)
            b = lo + golden * (hi - lo)
            fa = value(np.stack([np.cos(a), np.sin(a)], axis=1)[:, None, :])[:, 0]
            fb = value(np.stack([np.cos(b), np.sin(b)], axis=1)[:, None, :])[:, 0]
            left = fa > fb
            hi = np.where(left, b, hi)
            lo = np.where(left, lo, a)
        t = 0.5 * (lo + hi)
        l = np.stack([np.cos(t), np.sin(t)], axis=1)
    else:
        l = G[best].copy()
        step = 0.05
        for _ in range(200):
            a = np.sqrt(np.einsum("pi,pij,pj->p", l, Q, l))
            b = np.sqrt(np.einsum("pi,pij,pj->p", l, Qb, l))
            grad = (
                d - np.einsum("pij,pj->pi", Q, l) / a[:, None] - np.einsum("pij,pj->pi", Qb, l) / b[:, None]
            )
            grad -= np.sum(grad * l, axis=1, keepdims=True) * l  # tangent part
            trial = l + step * grad
            trial /= np.linalg.norm(trial, axis=1, keepdims=True)
            better = value(trial[:, None, :])[:, 0] >= value(l[:, None, :])[:, 0]
            l = np.where(better[:, None], trial, l)
            step *= 0.97
    return value(l[:, None, :])[:, 0], l


def initial_guess_vector(
    problem: IpoptProblem, q: np.ndarray, X: np.ndarray, u: np.ndarray, U: np.ndarray
) -> np.ndarray:
    """The decision vector of a trajectory; each ``l_{bk}`` starts at the ``sd`` maximiser for that state."""
    off, n = problem.offsets, problem.n
    x0 = np.zeros(problem.n_variables)

    def put(key: str, array: np.ndarray) -> None:
        a, b = off[key]
        x0[a:b] = array

    put("q", np.asarray(q).T.reshape(-1, order="F"))
    put("X", np.concatenate(list(X), axis=1).reshape(-1, order="F"))
    put("u", np.asarray(u).T.reshape(-1, order="F"))
    put("U", np.concatenate(list(U), axis=1).reshape(-1, order="F"))
    nb = problem.n_obstacles
    if problem.kind == "constrained" and nb > 0:
        scenario = problem.scenario
        q_pts, X_pts = _states_at_points(
            np.asarray(q), np.asarray(X), np.asarray(u), np.asarray(U), problem.point_maps
        )
        centers, _, _ = _obstacles_at(scenario, problem.point_times)  # (n, nb·P), column p·nb + b
        d = np.repeat(q_pts, nb, axis=0) - centers.T
        Qc = np.repeat(np.einsum("kij,klj->kil", X_pts, X_pts), nb, axis=0)
        Qb = np.tile(np.stack([ob.configuration for ob in scenario.obstacles]), (q_pts.shape[0], 1, 1))
        _, l = sd_witness(d, Qc, Qb, resolution=720 if n == 2 else 1500)
        put("l", l.T.reshape(-1, order="F"))
    return x0


def solve(problem: IpoptProblem, x0: np.ndarray) -> IpoptResult:
    """Run IPOPT from ``x0``; the fixed ``q_0, X_0`` are enforced by the bounds whatever ``x0`` says."""
    _require_casadi()
    x0 = np.clip(x0, problem.lbx, problem.ubx)
    started = time.perf_counter()
    out = problem.solver(
        x0=x0, lbx=problem.lbx, ubx=problem.ubx, lbg=problem.lbg, ubg=problem.ubg, p=problem.parameters
    )
    wall = time.perf_counter() - started
    stats = problem.solver.stats()
    x = np.asarray(out["x"]).ravel()
    off, n, m, N = problem.offsets, problem.n, problem.m, problem.steps

    def get(key: str, rows: int) -> np.ndarray:
        a, b = off[key]
        return x[a:b].reshape(rows, -1, order="F")

    q = get("q", n).T.copy()
    X = np.stack(np.split(get("X", n), N + 1, axis=1))
    u = get("u", m).T.copy()
    U = np.stack(np.split(get("U", m), N, axis=1))
    return IpoptResult(
        q=q,
        X=X,
        u=u,
        U=U,
        objective=float(out["f"]),
        status=str(stats.get("return_status", "")),
        success=bool(stats.get("success", False)),
        iterations=int(stats.get("iter_count", -1)),
        ipopt_time_s=float(stats.get("t_wall_total", float("nan"))),
        wall_time_s=wall,
        x=x,
    )


def dense_violations(
    scenario: Any, result: IpoptResult, *, dense: int = 32, tolerance: float = 1e-6
) -> list[tuple[int, float]]:
    """Where the path breaks (4)–(6) between check points: the worst fraction of each bad step.

    The path under the held controls is evaluated at ``dense`` points per step (exact
    states, exact signed distances from ``core.ellipsoid.signed_distances``); a step
    whose worst violation exceeds ``tolerance / 2`` yields one ``(k, s)``.
    """
    from ellipsoid_ros.core.dynamics import discretize
    from ellipsoid_ros.core.ellipsoid import signed_distances

    c = scenario.constraints
    N, h = scenario.steps, scenario.h
    fractions = np.arange(1, dense) / dense
    worst = np.zeros((N, fractions.size))
    for j, s in enumerate(fractions):
        A_s, B_s = discretize(scenario.A, scenario.B, h * s)
        q = result.q[:-1] @ A_s.T + result.u @ B_s.T
        X = np.einsum("ij,kjl->kil", A_s, result.X[:-1]) + np.einsum("ij,kjl->kil", B_s, result.U)
        sv = np.linalg.svd(X, compute_uv=False)
        v = np.zeros(N)
        if math.isfinite(c.r_max):
            v = np.maximum(v, sv[:, 0] - c.r_max)
        if c.r_min > 0.0:
            v = np.maximum(v, c.r_min - sv[:, -1])
        Q = np.einsum("kij,klj->kil", X, X)
        t = scenario.times[:-1] + h * s
        for ob in scenario.obstacles:
            sd = signed_distances(q, Q, ob.center_at(t, scenario.t0), ob.configuration).values
            v = np.maximum(v, c.delta - sd)
        worst[:, j] = v
    out = []
    for k in range(N):
        j = int(np.argmax(worst[k]))
        if worst[k, j] > 0.5 * tolerance:
            out.append((k, float(fractions[j])))
    return out


def _certificate_point(scenario: Any, result: IpoptResult) -> list[tuple[int, float]]:
    """The place of the smallest clearance that ``core.certificate.certify`` reports, if it is short."""
    try:
        from ellipsoid_ros.core.certificate import certify
        from ellipsoid_ros.core.results import Trajectory
    except ImportError:
        return []
    cert = certify(scenario, Trajectory(scenario.times, result.q, result.X, result.u, result.U))
    if cert.max_violation.get("obstacle", 0.0) <= 0.5 * cert.tolerance or not math.isfinite(
        cert.min_clearance_time
    ):
        return []
    position = (cert.min_clearance_time - scenario.t0) / scenario.h
    k = min(math.floor(position), scenario.steps - 1)
    fraction = position - k
    return [(k, fraction)] if 1e-9 < fraction < 1 - 1e-9 else []


def solve_refined(
    build: Any,
    problem: IpoptProblem,
    guess: tuple[Any, Any, Any, Any],
    *,
    rounds: int = 3,
    max_first_solve_s: float | None = None,
) -> tuple[IpoptResult, dict[str, Any]]:
    """IPOPT with the project's kind of check-point refinement (MATH §6, "between samples").

    Solve; where the path breaks a constraint between check points
    (:func:`dense_violations`), add a check point at the worst place of each such
    step and solve again from the last solution, at most ``rounds`` times. The times
    returned are the sums over the solves (rebuilding the NLP is not counted, like
    the first build). ``build(extra_points)`` must return the problem with those points.
    With ``max_first_solve_s``, a first solve slower than that is not refined (and the
    info says so), to bound the benchmark's run time.
    """
    q, X, u, U = guess
    extra: tuple[tuple[int, float], ...] = problem.extra_points
    total_ipopt = total_wall = 0.0
    iterations = 0
    rebuild_s = 0.0
    added: list[int] = []
    skipped = ""
    result = None
    for round_ in range(rounds + 1):
        result = solve(problem, initial_guess_vector(problem, q, X, u, U))
        total_ipopt += result.ipopt_time_s
        total_wall += result.wall_time_s
        iterations += result.iterations
        if not result.success or round_ == rounds:
            break
        if max_first_solve_s is not None and round_ == 0 and result.ipopt_time_s > max_first_solve_s:
            skipped = f"refinement not run: the first solve took {result.ipopt_time_s:.0f} s (bench budget)"
            break
        new = [p for p in dense_violations(problem.scenario, result) if p not in extra]
        if not new:
            new = [p for p in _certificate_point(problem.scenario, result) if p not in extra]
        if not new:
            break
        added.append(len(new))
        extra = (*extra, *new)
        q, X, u, U = result.q, result.X, result.u, result.U
        started = time.perf_counter()
        problem = build(extra)
        rebuild_s += time.perf_counter() - started
    assert result is not None
    combined = dataclasses.replace(
        result, ipopt_time_s=total_ipopt, wall_time_s=total_wall, iterations=iterations
    )
    info = {
        "refinement_rounds": len(added),
        "points_added": added,
        "rebuild_s": rebuild_s,
        "skipped": skipped,
    }
    return combined, info


def clearance_by_auxiliary_vector(
    d: np.ndarray, Q: np.ndarray, Qb: np.ndarray, *, epsilon: float = 1e-12, unit: str = "sphere"
) -> float:
    """``max g_ε(l)`` over ``‖l‖ = 1`` (or ``≤ 1``) for one pair, with the NLP's clearance expression.

    By the argument in the module docstring this is ``sd`` on the sphere and
    ``max(sd, 0)`` on the ball, up to ``2√ε``; either way it is ``≥ δ > 0`` exactly
    when ``sd ≥ δ``. Used by the tests to check the formulation.
    """
    _require_casadi()
    n = d.shape[0]
    l = ca.SX.sym("l", n)
    g = (
        ca.dot(l, ca.DM(d))
        - ca.sqrt(ca.dot(l, ca.mtimes(ca.DM(Q), l)) + epsilon)
        - ca.sqrt(ca.dot(l, ca.mtimes(ca.DM(Qb), l)) + epsilon)
    )
    solver = ca.nlpsol(
        "pair", "ipopt", {"x": l, "f": -g, "g": ca.sumsqr(l)}, {**DEFAULT_OPTIONS, "record_time": False}
    )
    # Start from the best of a few directions: on the sphere the problem has local maxima.
    if n == 2:
        theta = np.linspace(0.0, 2 * math.pi, 64, endpoint=False)
        starts = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    else:
        starts = _fibonacci_sphere(256) if n == 3 else np.eye(n)
    values = starts @ d - np.sqrt(np.einsum("ki,ij,kj->k", starts, Q, starts))
    values -= np.sqrt(np.einsum("ki,ij,kj->k", starts, Qb, starts))
    start = starts[int(np.argmax(values))]
    lower = 1.0 if unit == "sphere" else -np.inf
    out = solver(x0=start, lbg=lower, ubg=1.0)
    return float(-out["f"])
