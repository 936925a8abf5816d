"""The certificate of MATH §6: constraints (3)–(6) checked along a trajectory, between samples too.

It is the only judge of safety in the project, so every claim it makes is sound:

* **Controls (3)** are piecewise constant, so checking ``‖u_k‖ ≤ μ`` and
  ``‖U_k‖_F ≤ ν`` at every step is exact.
* **The path** checked on step ``k`` is the one the held controls ``(u_k, U_k)``
  produce from the recorded sample ``(q_k, X_k)`` under the exact dynamics (1), (2):
  ``q(t_k + σ) = A_d(σ) q_k + B_d(σ) u_k`` and ``X(t_k + σ) = A_d(σ) X_k + B_d(σ) U_k``
  with :func:`~.dynamics.discretize`. With the ``zoh`` integrator this path is
  continuous and passes through every sample; with ``euler`` or ``rk4`` it starts at
  each sample and the recorded next sample is checked as well.
* **Between points.** Each step is cut at ``σ = j h / substeps``; on every piece
  ``[a, b]`` (length ``τ``) a lower bound of each margin is proved, and pieces whose
  bound is not within ``tolerance / 2`` of what the points show are cut into
  :data:`_PARTS` (new exact states) until it is, or a refinement budget runs out (then
  the bound itself is reported, so the report stays an upper bound on the violation).
  The bounds are second order in ``τ``:

  - the path differs from the chord between its end states by at most
    ``ε = τ²/8 · ‖A‖₂ e^{‖A‖₂ τ} min(‖ż(a)‖, ‖ż(b)‖)`` for ``z = q`` and ``z = X``
    (``z̈ = A ż`` and ``ż(t) = e^{A(t − a)} ż(a)``); ``ε = 0`` when ``A = 0``;
  - ``sd`` is 1-Lipschitz in the centre and in ``X`` for ``‖·‖₂`` (the support
    function of ``E(q, X Xᵀ)`` is ``⟨l, q⟩ + ‖Xᵀ l‖``), so it moves by at most
    ``ε_q + ε_X`` off the chord;
  - on the chord, for any unit ``l``, ``sd(t) ≥ f(l, t) = ⟨l, q(t) − q_b(t)⟩ −
    ‖X(t)ᵀ l‖ − sqrt(lᵀ Q_b l)``, which is concave in ``t`` (``q − q_b`` affine, the
    norm convex; obstacles move at constant velocity), so
    ``sd ≥ max over l ∈ {l*_a, l*_b, (l*_a + l*_b)/‖·‖} of min(f(l, a), f(l, b))``;
  - ``‖X‖₂`` is convex on the chord: ``≤ max(‖X_a‖₂, ‖X_b‖₂) + ε_X``;
  - ``σmin(X)²`` on the chord ``X_a + sΔ`` is at least ``λmin(X_aᵀX_a + s S)``
    (dropping ``s²ΔᵀΔ ⪰ 0``), concave in ``s``: ``≥ min(σmin(X_a)², λmin(X_bᵀX_b − ΔᵀΔ))``,
    and the same from ``b``; the better of the two, minus ``ε_X``.

  The signed distances at the points are :func:`~.ellipsoid.signed_distances`
  values ``f(l*)``, themselves never above the true distance. So ``max_violation``
  bounds the true largest violation from above (up to rounding), and is within
  ``tolerance / 2`` of it unless the refinement budget ran out.
* **Target set** ``M`` (MATH §3): ``‖q_N − q_T‖ ≤ ε_q`` and ``‖Q_N − Q_T‖_F ≤ ε_Q``
  at the recorded terminal sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .batched import apply, gram, matvec, outer_products
from .dynamics import discretize
from .ellipsoid import signed_distances
from .errors import EllipsoidError
from .results import CONSTRAINT_KEYS, Certificate, Trajectory
from .scenario import Scenario
from .validation import FloatArray

__all__ = ["certify"]

#: Refinement rounds of the pieces whose bound is not yet tight.
_MAX_ROUNDS = 40
#: Parts a piece is cut into per round. A round costs mostly per call, not per point (it
#: refines a few dozen of the hundreds of pieces), and a piece's bound is second order in its
#: length, so quarters often resolve in one round what halves take two for.
_PARTS = 4
#: Largest number of extra points the refinement may add (keeps a replan fast).
_MAX_EXTRA_POINTS = 200_000
#: Appended to a failure line whose value is a proved bound on a piece rather than a point's value.
BETWEEN = " (bound between points)"


@dataclass
class _Points:
    """Exact states on the path, with what the bounds need at each (grown by refinement)."""

    t: FloatArray  # (M,)
    step: np.ndarray  # (M,) step index, -1 for the terminal sample
    offset: FloatArray  # (M,) σ within the step
    q: FloatArray  # (M, n)
    X: FloatArray  # (M, n, n)
    q_rate: FloatArray  # (M,) ‖q̇‖
    X_rate: FloatArray  # (M,) ‖Ẋ‖_F (≥ ‖Ẋ‖₂)
    gram: FloatArray  # (M, n, n) XᵀX
    sigma_max: FloatArray  # (M,)
    sigma_min: FloatArray  # (M,)
    sd: FloatArray  # (B, M)
    direction: FloatArray  # (B, M, n)

    def extend(self, other: _Points) -> None:
        for name in self.__dataclass_fields__:
            axis = 1 if name in ("sd", "direction") else 0
            setattr(self, name, np.concatenate([getattr(self, name), getattr(other, name)], axis=axis))


class _Path:
    """Exact intra-step states of a trajectory, with one discretisation per distinct sub-step length."""

    def __init__(self, scenario: Scenario, trajectory: Trajectory) -> None:
        self.A = scenario.A
        self.B = scenario.B
        self.t = trajectory.t
        self.q = trajectory.q
        self.X = trajectory.X
        self.u = trajectory.u
        self.U = trajectory.U
        self.zero_drift = not np.any(self.A)
        self.norm_A = 0.0 if self.zero_drift else float(np.linalg.norm(self.A, 2))  # ‖A‖₂
        self._cache: dict[float, tuple[FloatArray, FloatArray]] = {}

    def _discrete(self, sigma: float) -> tuple[FloatArray, FloatArray]:
        key = float(f"{sigma:.15g}")
        found = self._cache.get(key)
        if found is None:
            if self.zero_drift:  # e^{0} = I exactly, ∫ = σ B
                found = (np.eye(self.A.shape[0]), sigma * self.B)
            else:
                found = discretize(self.A, self.B, sigma)
            self._cache[key] = found
        return found

    def states(self, step: np.ndarray, sigma: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(q, X)`` at ``t_k + σ`` on step ``k`` with the controls of step ``k`` held."""
        if self.zero_drift:  # A_d = I, B_d = σ B: one vectorised expression
            Bu = self.u[step] @ self.B.T
            BU = apply(self.B, self.U[step])
            return self.q[step] + sigma[:, None] * Bu, self.X[step] + sigma[:, None, None] * BU
        n = self.q.shape[1]
        q = np.empty((step.size, n))
        X = np.empty((step.size, n, n))
        for value in np.unique(sigma):
            rows = np.flatnonzero(sigma == value)
            k = step[rows]
            A_d, B_d = self._discrete(float(value))
            q[rows] = self.q[k] @ A_d.T + self.u[k] @ B_d.T
            X[rows] = apply(A_d, self.X[k]) + apply(B_d, self.U[k])
        return q, X


def _singular_values(X: FloatArray) -> FloatArray:
    """Singular values of a stack of square matrices, descending (``(K, n)``); closed form for 2 × 2.

    In 2-D, ``σ₁² = (T + sqrt(T² − 4D²)) / 2`` with ``T = ‖X‖_F²``, ``D = det X``, and
    ``σ₂ = |D| / σ₁`` (no cancellation), to a few rounding errors like LAPACK's.
    """
    if X.shape[-1] != 2:
        return np.asarray(np.linalg.svd(X, compute_uv=False), dtype=np.float64)
    T = np.einsum("kij,kij->k", X, X)
    D = X[:, 0, 0] * X[:, 1, 1] - X[:, 0, 1] * X[:, 1, 0]
    big = np.sqrt(0.5 * (T + np.sqrt(np.maximum(T * T - 4.0 * D * D, 0.0))))
    small = np.abs(D) / np.where(big > 0.0, big, 1.0)
    return np.stack([big, small], axis=1)


def _smallest_eigenvalues(S: FloatArray) -> FloatArray:
    """Smallest eigenvalue of each symmetric matrix of a stack (``(K,)``); closed form for 2 × 2."""
    if S.shape[-1] != 2:
        return np.asarray(np.linalg.eigvalsh(S)[:, 0], dtype=np.float64)
    half_trace = 0.5 * (S[:, 0, 0] + S[:, 1, 1])
    off = 0.5 * (S[:, 0, 1] + S[:, 1, 0])
    result: FloatArray = half_trace - np.hypot(0.5 * (S[:, 0, 0] - S[:, 1, 1]), off)
    return result


def _evaluate(
    scenario: Scenario,
    path: _Path,
    t: FloatArray,
    step: np.ndarray,
    sigma: FloatArray,
    q: FloatArray,
    X: FloatArray,
    warm: FloatArray | None,
) -> _Points:
    """Everything the checks need at the given exact states (``step = -1``: no control, zero rates)."""
    A, B = path.A, path.B
    moving = step >= 0
    k = np.where(moving, step, 0)
    q_dot = q @ A.T + path.u[k] @ B.T
    X_dot = apply(A, X) + apply(B, path.U[k])
    q_rate = np.where(moving, np.linalg.norm(q_dot, axis=1), 0.0)
    X_rate = np.where(moving, np.linalg.norm(X_dot, axis=(1, 2)), 0.0)
    singular = _singular_values(X)
    Q = outer_products(X)  # symmetric to the last bit
    n = q.shape[1]
    sd = np.empty((len(scenario.obstacles), t.size))
    direction = np.empty((len(scenario.obstacles), t.size, n))
    for b, obstacle in enumerate(scenario.obstacles):
        batch = signed_distances(
            q,
            Q,
            obstacle.center_at(t, scenario.t0),
            obstacle.configuration,
            directions=None if warm is None else warm[b],
        )
        # never let a non-finite number pass as "clear": it counts as a collision
        sd[b] = np.where(np.isfinite(batch.values), batch.values, -np.inf)
        good = np.all(np.isfinite(batch.directions), axis=1, keepdims=True)
        direction[b] = np.where(good, batch.directions, np.eye(n)[0])
    return _Points(
        t=t,
        step=step,
        offset=sigma,
        q=q,
        X=X,
        q_rate=q_rate,
        X_rate=X_rate,
        gram=gram(X),
        sigma_max=singular[:, 0],
        sigma_min=singular[:, -1],
        sd=sd,
        direction=direction,
    )


def _support_margin(
    scenario: Scenario, points: _Points, index: np.ndarray, l: FloatArray, b: int
) -> FloatArray:
    """``f(l, t) = ⟨l, q − q_b(t)⟩ − ‖Xᵀl‖ − sqrt(lᵀ Q_b l)`` at the given points.

    ``l (..., K, n)``: one or more directions for each of the ``K`` points of ``index``.
    """
    obstacle = scenario.obstacles[b]
    centre = obstacle.center_at(points.t[index], scenario.t0)
    along = np.sum(l * (points.q[index] - centre), axis=-1)
    own = np.linalg.norm(matvec(np.swapaxes(points.X[index], 1, 2), l), axis=-1)  # ‖Xᵀl‖
    other = np.sqrt(np.sum((l @ obstacle.configuration) * l, axis=-1))
    result: FloatArray = along - own - other
    return result


@dataclass
class _Pieces:
    """Pieces ``[a, b]`` of the path between consecutive points of one step, with their bounds."""

    a: np.ndarray
    b: np.ndarray
    size_max: FloatArray  # upper bound of ‖X‖₂ on the piece
    size_min: FloatArray  # lower bound of σmin(X)
    clearance: FloatArray  # (B, P) lower bound of sd per obstacle


def _bound_pieces(scenario: Scenario, path: _Path, points: _Points, a: np.ndarray, b: np.ndarray) -> _Pieces:
    """Sound bounds of ``‖X‖₂``, ``σmin(X)`` and each clearance on every piece (module notes)."""
    tau = points.t[b] - points.t[a]
    norm_A = path.norm_A
    if norm_A > 0.0:
        factor = tau**2 / 8.0 * norm_A * np.exp(norm_A * tau)
        eps_q = factor * np.minimum(points.q_rate[a], points.q_rate[b])
        eps_X = factor * np.minimum(points.X_rate[a], points.X_rate[b])
    else:
        eps_q = eps_X = np.zeros(a.size)
    size_max = np.maximum(points.sigma_max[a], points.sigma_max[b]) + eps_X
    if scenario.constraints.r_min > 0.0:
        delta = points.X[b] - points.X[a]
        cross = gram(delta)
        from_a = np.minimum(points.sigma_min[a] ** 2, _smallest_eigenvalues(points.gram[b] - cross))
        from_b = np.minimum(points.sigma_min[b] ** 2, _smallest_eigenvalues(points.gram[a] - cross))
        size_min = np.sqrt(np.maximum(np.maximum(from_a, from_b), 0.0)) - eps_X
    else:  # not checked: (5) is absent
        size_min = np.minimum(points.sigma_min[a], points.sigma_min[b])
    clearance = np.empty((len(scenario.obstacles), a.size))
    for o in range(len(scenario.obstacles)):
        la = points.direction[o, a]
        lb = points.direction[o, b]
        mid = la + lb
        norms = np.linalg.norm(mid, axis=1)
        mid = np.where(norms[:, None] > 1e-12, mid / np.maximum(norms, 1e-300)[:, None], la)
        directions = np.stack([la, lb, mid])  # (3, P, n): the best of the three at both ends
        low = np.minimum(
            _support_margin(scenario, points, a, directions, o),
            _support_margin(scenario, points, b, directions, o),
        )
        bound = np.maximum(np.maximum(low[0], low[1]), low[2]) - eps_q - eps_X
        clearance[o] = np.where(np.isnan(bound), -np.inf, bound)
    return _Pieces(a=a, b=b, size_max=size_max, size_min=size_min, clearance=clearance)


def _concat(first: _Pieces, second: _Pieces) -> _Pieces:
    return _Pieces(
        a=np.concatenate([first.a, second.a]),
        b=np.concatenate([first.b, second.b]),
        size_max=np.concatenate([first.size_max, second.size_max]),
        size_min=np.concatenate([first.size_min, second.size_min]),
        clearance=np.concatenate([first.clearance, second.clearance], axis=1),
    )


def _take(pieces: _Pieces, keep: np.ndarray) -> _Pieces:
    return _Pieces(
        a=pieces.a[keep],
        b=pieces.b[keep],
        size_max=pieces.size_max[keep],
        size_min=pieces.size_min[keep],
        clearance=pieces.clearance[:, keep],
    )


def _check_trajectory(scenario: Scenario, trajectory: Trajectory) -> None:
    n, m = scenario.n, scenario.m
    N = int(np.shape(trajectory.u)[0]) if np.ndim(trajectory.u) == 2 else -1
    expected = {
        "t": (N + 1,),
        "q": (N + 1, n),
        "X": (N + 1, n, n),
        "u": (N, m),
        "U": (N, m, n),
    }
    for name, shape in expected.items():
        got = np.shape(getattr(trajectory, name))
        if N < 1 or got != shape:
            raise EllipsoidError(
                f"trajectory.{name}: expected shape {shape} (n={n}, m={m}, N={max(N, 0)} steps), got {got}"
            )
    if not np.all(np.diff(trajectory.t) > 0.0):
        raise EllipsoidError("trajectory.t: times must increase strictly")


def _worst(values: FloatArray) -> tuple[float, int]:
    if values.size == 0:
        return 0.0, -1
    index = int(np.argmax(values))
    return max(0.0, float(values[index])), index


def certify(
    scenario: Scenario, trajectory: Trajectory, *, tolerance: float = 1e-6, substeps: int = 8
) -> Certificate:
    """Check (3)–(6) along ``trajectory`` and between its samples, and the target set (MATH §6).

    Parameters
    ----------
    scenario : Scenario
        Gives ``A, B``, the constraints, the obstacles and the target set ``M``.
    trajectory : Trajectory
        ``N`` steps; controls held constant on each ``[t_k, t_{k+1})``.
    tolerance : float
        Largest violation still certified, in each constraint's units (length for
        (4)–(6), control units for (3)).
    substeps : int
        Initial points per step (the refinement adds more where the bounds need it).

    Returns
    -------
    Certificate
        ``max_violation`` per :data:`~.results.CONSTRAINT_KEYS` (``≥ 0``, an upper bound
        of the true largest violation, see the module notes), ``min_clearance`` and the
        per-obstacle clearances (lower bounds, ``inf`` without obstacles), where the
        smallest happens, the terminal errors, ``reached_target``, ``certified`` and one
        line per unmet requirement in ``failures``.

    Raises
    ------
    EllipsoidError
        If the trajectory's arrays do not fit the scenario's sizes.
    """
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"substeps: expected a positive integer, got {substeps!r}")
    if not tolerance >= 0.0:
        raise ValueError(f"tolerance: expected a number >= 0, got {tolerance!r}")
    _check_trajectory(scenario, trajectory)
    c = scenario.constraints
    obstacles = scenario.obstacles
    N = trajectory.steps
    times = np.asarray(trajectory.t, dtype=np.float64)
    failures: list[str] = []
    violation = dict.fromkeys(CONSTRAINT_KEYS, 0.0)
    target_failures: list[str] = []
    terminal_center_error, terminal_configuration_error, reached = _terminal(
        scenario, trajectory, target_failures
    )

    finite = all(
        np.all(np.isfinite(np.asarray(a)))
        for a in (trajectory.t, trajectory.q, trajectory.X, trajectory.u, trajectory.U)
    )
    if not finite:
        bad = ~np.isfinite(trajectory.q).all(axis=1) | ~np.isfinite(trajectory.X).all(axis=(1, 2))
        first = int(np.argmax(bad)) if bad.any() else 0
        failures.append(f"trajectory: non-finite state or control (first at t={times[first]:.6g})")
        failures.extend(target_failures)
        return Certificate(
            certified=False,
            reached_target=False,
            terminal_center_error=terminal_center_error,
            terminal_configuration_error=terminal_configuration_error,
            min_clearance=-math.inf if obstacles else math.inf,
            max_violation=dict.fromkeys(CONSTRAINT_KEYS, math.inf),
            tolerance=float(tolerance),
            clearance_per_obstacle=tuple(-math.inf for _ in obstacles),
            failures=tuple(failures),
        )

    # (3) controls: piecewise constant, so the steps are exact.
    u_norm = np.linalg.norm(trajectory.u, axis=1)
    U_norm = np.linalg.norm(trajectory.U, axis=(1, 2))
    for key, norms, limit, label, symbol in (
        ("control_u", u_norm, c.mu, "‖u‖", "mu"),
        ("control_U", U_norm, c.nu, "‖U‖_F", "nu"),
    ):
        if math.isfinite(limit):
            amount, k = _worst(norms - limit)
            violation[key] = amount
            if amount > tolerance:
                failures.append(
                    f"{key}: {label} = {norms[k]:.6g} > {symbol} {limit:g} on step {k} (t={times[k]:.6g})"
                )

    # (4)-(6) on the exact path, with sound bounds between points.
    path = _Path(scenario, trajectory)
    j = np.arange(substeps + 1)
    step = np.repeat(np.arange(N), substeps + 1)
    fraction = np.tile(j / substeps, N)
    h = np.diff(times)
    sigma = fraction * h[step]
    q, X = path.states(step, sigma)
    # The terminal sample rides along as the last point (step −1: no control, zero rates); the
    # pieces are between the points of each step, so it is in none of them.
    points = _evaluate(
        scenario,
        path,
        np.append(times[step] + sigma, times[-1]),
        np.append(step, -1),
        np.append(sigma, 0.0),
        np.concatenate([q, trajectory.q[-1:]]),
        np.concatenate([X, trajectory.X[-1:]]),
        None,
    )
    base = np.arange(N * (substeps + 1)).reshape(N, substeps + 1)
    pieces = _bound_pieces(scenario, path, points, base[:, :-1].ravel(), base[:, 1:].ravel())

    half = 0.5 * tolerance
    extra = 0
    for _ in range(_MAX_ROUNDS):
        refine = np.zeros(pieces.a.size, dtype=bool)
        if math.isfinite(c.r_max):
            measured = max(0.0, float(points.sigma_max.max()) - c.r_max)
            refine |= pieces.size_max - c.r_max > measured + half
        if c.r_min > 0.0:
            measured = max(0.0, c.r_min - float(points.sigma_min.min()))
            refine |= c.r_min - pieces.size_min > measured + half
        for o in range(len(obstacles)):
            refine |= pieces.clearance[o] < float(points.sd[o].min()) - half
        tiny = points.t[pieces.b] - points.t[pieces.a] <= 1e-12 * max(1.0, abs(float(times[-1])))
        refine &= ~tiny
        selected = np.flatnonzero(refine)
        added = selected.size * (_PARTS - 1)
        if selected.size == 0 or extra + added > _MAX_EXTRA_POINTS:
            break
        a, b = pieces.a[selected], pieces.b[selected]
        # The inner points of each piece, piece by piece: a + jτ/_PARTS, 0 < j < _PARTS, on a's step.
        mid_step = np.repeat(points.step[a], _PARTS - 1)
        start = np.repeat(points.offset[a], _PARTS - 1)
        length = np.repeat(points.offset[b], _PARTS - 1) - start
        mid_sigma = start + np.tile(np.arange(1, _PARTS) / _PARTS, selected.size) * length
        mq, mX = path.states(mid_step, mid_sigma)
        warm = np.repeat(points.direction[:, a], _PARTS - 1, axis=1) if obstacles else None
        new = _evaluate(scenario, path, times[mid_step] + mid_sigma, mid_step, mid_sigma, mq, mX, warm)
        inner = (points.t.size + np.arange(added)).reshape(selected.size, _PARTS - 1)
        points.extend(new)
        ends = np.concatenate([a[:, None], inner, b[:, None]], axis=1)
        split = _bound_pieces(scenario, path, points, ends[:, :-1].ravel(), ends[:, 1:].ravel())
        pieces = _concat(_take(pieces, ~refine), split)
        extra += added

    # Report: the worse of the points and of the pieces' bounds (so an upper bound of the violation).
    def piece_time(index: int) -> float:
        return float(0.5 * (points.t[pieces.a[index]] + points.t[pieces.b[index]]))

    def located(at_point: float, i: int, on_piece: float, p: int) -> tuple[float, str]:
        """Where to say a violation is: at the worst point, unless a piece's bound is not resolved."""
        if on_piece > at_point + half and p >= 0:
            return piece_time(p), BETWEEN
        return float(points.t[i]), ""

    if math.isfinite(c.r_max):
        at_point, i = _worst(points.sigma_max - c.r_max)
        on_piece, p = _worst(pieces.size_max - c.r_max)
        violation["size_max"] = max(at_point, on_piece)
        if violation["size_max"] > tolerance:
            when, note = located(at_point, i, on_piece, p)
            failures.append(
                f"size_max: ‖X‖₂ = {c.r_max + violation['size_max']:.6g} > r_max {c.r_max:g} "
                f"at t={when:.6g}{note}"
            )
    if c.r_min > 0.0:
        at_point, i = _worst(c.r_min - points.sigma_min)
        on_piece, p = _worst(c.r_min - pieces.size_min)
        violation["size_min"] = max(at_point, on_piece)
        if violation["size_min"] > tolerance:
            when, note = located(at_point, i, on_piece, p)
            failures.append(
                f"size_min: σmin(X) = {c.r_min - violation['size_min']:.6g} < r_min {c.r_min:g} "
                f"at t={when:.6g}{note}"
            )

    clearances: list[float] = []
    clearance_times: list[float] = []
    for o, obstacle in enumerate(obstacles):
        i = int(np.argmin(points.sd[o]))
        p = int(np.argmin(pieces.clearance[o])) if pieces.a.size else -1
        on_piece = float(pieces.clearance[o, p]) if p >= 0 else math.inf
        clearances.append(min(float(points.sd[o, i]), on_piece))
        when, note = located(-float(points.sd[o, i]), i, -on_piece, p)
        clearance_times.append(when)
        amount = max(0.0, c.delta - clearances[-1])
        violation["obstacle"] = max(violation["obstacle"], amount)
        if amount > tolerance:
            failures.append(
                f"obstacle '{obstacle.name}': clearance {clearances[-1]:.6g} < delta {c.delta:g} "
                f"at t={when:.6g}{note}"
            )
    if clearances:
        closest = int(np.argmin(clearances))
        min_clearance, min_time = clearances[closest], clearance_times[closest]
    else:
        closest, min_clearance, min_time = -1, math.inf, math.nan

    certified = reached and all(violation[key] <= tolerance for key in CONSTRAINT_KEYS)
    return Certificate(
        certified=bool(certified),
        reached_target=bool(reached),
        terminal_center_error=terminal_center_error,
        terminal_configuration_error=terminal_configuration_error,
        min_clearance=float(min_clearance),
        max_violation=violation,
        tolerance=float(tolerance),
        clearance_per_obstacle=tuple(clearances),
        min_clearance_time=float(min_time),
        min_clearance_obstacle=closest,
        failures=tuple(failures + target_failures),
    )


def unchecked_certificate(scenario: Scenario, trajectory: Trajectory, reason: str) -> Certificate:
    """A certificate that checks only the terminal state, never certified (``certify_result=False``).

    ``reason`` says why (3)–(6) were not checked; it goes into ``failures``.
    """
    target = scenario.require_target()
    d_q = trajectory.q[-1] - target.center
    d_Q = trajectory.configuration_at(trajectory.steps) - target.configuration
    e_q = math.sqrt(float(np.vdot(d_q, d_q)))
    e_Q = math.sqrt(float(np.vdot(d_Q, d_Q)))
    return Certificate(
        certified=False,
        reached_target=bool(e_q <= target.tolerance_center and e_Q <= target.tolerance_configuration),
        terminal_center_error=e_q,
        terminal_configuration_error=e_Q,
        min_clearance=math.nan,
        max_violation=dict.fromkeys(CONSTRAINT_KEYS, math.nan),
        tolerance=math.nan,
        failures=(f"certificate not computed ({reason}): constraints (3)-(6) unchecked",),
    )


def _terminal(scenario: Scenario, trajectory: Trajectory, failures: list[str]) -> tuple[float, float, bool]:
    """Terminal errors ``‖q_N − q_T‖``, ``‖Q_N − Q_T‖_F`` and membership of ``M`` (MATH §3)."""
    target = scenario.target
    if target is None:
        failures.append("target: the scenario has no target set")
        return math.nan, math.nan, False
    q_N = np.asarray(trajectory.q[-1], dtype=np.float64)
    X_N = np.asarray(trajectory.X[-1], dtype=np.float64)
    center_error = float(np.linalg.norm(q_N - target.center))
    configuration_error = float(np.linalg.norm(X_N @ X_N.T - target.configuration))
    if not math.isfinite(center_error) or not math.isfinite(configuration_error):
        return center_error, configuration_error, False
    reached = (
        center_error <= target.tolerance_center and configuration_error <= target.tolerance_configuration
    )
    when = float(trajectory.t[-1])
    if center_error > target.tolerance_center:
        failures.append(
            f"target: terminal centre error {center_error:.6g} > tolerance {target.tolerance_center:g} "
            f"at t={when:.6g}"
        )
    if configuration_error > target.tolerance_configuration:
        failures.append(
            f"target: terminal configuration error {configuration_error:.6g} > tolerance "
            f"{target.tolerance_configuration:g} at t={when:.6g}"
        )
    return center_error, configuration_error, bool(reached)
