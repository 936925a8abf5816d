"""The constrained method (MATH §6): augmented-Lagrangian iterative LQR on the exact discrete problem.

Problem: minimise ``J_h`` of MATH §5b with ``γ_b = 0`` over the zero-order-hold system
``z_{k+1} = 𝒜_d z_k + ℬ_d w_k`` (``z = (q, vec X)``, ``w = (u, vec U)``, MATH §2), subject to
(3)–(6) of MATH §3 and to the target set ``M``:

- controls (3) ``‖u_k‖ ≤ μ``, ``‖U_k‖_F ≤ ν`` on every step,
- size (4), (5) ``r_min² ≤ λ_i(Q) ≤ r_max²`` and clearance (6) ``sd ≥ δ`` from every
  obstacle (exact signed distance, moving obstacles at their position of the moment), at
  ``substeps`` points of every step, ``t_k + (j / substeps) h``, where the intra-step state
  ``z(t_k + s) = 𝒜_d(s) z_k + ℬ_d(s) w_k`` is linear in ``(z_k, w_k)`` (so the constraint
  and its gradient at those points are exact), and at ``t1``,
- the target set ``‖q_N − q_T‖ ≤ ε_q``, ``‖Q_N − Q_T‖_F ≤ ε_Q`` (on by default).

Every inequality is tightened by ``margin`` (default: ten times the tolerance, 1e-5 length
units); the solver stops when the tightened violation is below ``0.9 margin`` (or half the
tolerance if that is larger), so the original constraints hold with ``0.1 margin`` to spare at
every check point, and a solve that stalls a little short of its own test is still safe.

Method (as ALTRO): an outer loop of multiplier updates ``λ ← max(0, λ + ρ c)`` and penalty
increases ``ρ ← φ ρ`` where a violation did not fall enough; an inner iLQR loop on ALTRO's
augmented Lagrangian ``J + Σ (λ c + ρ c² / 2)`` over the constraints that are violated or carry
a positive multiplier, with Gauss–Newton Hessians of the constraint terms plus the convex
curvature of the support terms ``‖Xᵀ l‖``, of ``λmax(X Xᵀ)`` and of ``−σmin(X)``, a
Levenberg–Marquardt regularised backward pass and an Armijo line search in the forward pass
(which also keeps ``det X > 0``; after a full step that gained over 1.5 times the model's
prediction, it doubles the step while the merit keeps falling, up to 8). The outer loop stops
when the violation is below the tolerance and the multipliers have let go of every inactive
constraint (complementarity). Once the violation is small, the first-order multiplier update is
replaced by Newton (SQP) steps on the KKT conditions (:func:`_newton_steps`): the quadratic
program of the Lagrangian Hessian (with the whole curvature of the clearance and of ``σmin``)
with the linearised active constraints, solved through
one batched Riccati sweep and the dual (non-negative least squares) of its small Schur
complement, which converge quadratically where the multiplier updates converge linearly.
After convergence the certificate (:func:`.certificate.certify`) judges the path between the
check points too; where it fails, points where a state constraint peaks between the check
points are located on a finer grid (parabolic interpolation) and added, and the solve
continues (a certified point needs none, and is the result with that certificate). The cost and the
dynamics are quadratic and linear, so with no active constraint one iLQR step is the exact
discrete DP (MATH §5b), i.e. the paper method with ``γ_b = 0`` and ``zoh``.

Size bounds act on the extreme eigenvalues of ``Q`` (``∂λ/∂X = 2 v vᵀ X``), the clearance
on the exact signed distance of MATH §3 (:func:`.constraints.obstacle_constraint`).

Known limits: near the solution, with large penalties, the Gauss–Newton model misses the
curvature of the clearance in the container's attitude and the line search can stall a few
times the tolerance short; the certificate then says "not certified" (it is the judge, the
solver's own ``converged`` flag only reports its stopping test). An obstacle exactly on the
unconstrained path (or, for a warm start whose multipliers no longer fit, on the previous path)
is a left/right tie, broken by a small deterministic nudge of the initial guess to the side of
less total penetration (:func:`_break_symmetry`).

The result's policy is the affine feedback ``w = w_k + K_k (z − z̄(t))`` around the nominal,
with the gains of a backward pass at the solution in which every penalty is at its cap
(``penalty_max``), so that the feedback holds the active constraints: the local quadratic model
of the value function with the active set held.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack, solve_triangular
from scipy.optimize import nnls

from .batched import affine_sweep, apply, det, outer_products, symmetric_eigenvalues_3
from .blas import limited_threads
from .certificate import certify, unchecked_certificate
from .constraints import (
    from_vector,
    norm_constraint,
    signed_distance_batch,
    signed_distance_hessian,
    support_curvature,
    to_vector,
)
from .cost import sampled_cost
from .dynamics import discretize
from .errors import ScenarioError
from .results import Certificate, Policy, SolveResult, Trajectory, worst_violation
from .scenario import Scenario
from .validation import FloatArray

BoolArray = NDArray[np.bool_]

#: LAPACK Cholesky solve (``info > 0``: not positive definite), called once per step of the backward pass.
_POSV = lapack.dposv
#: LAPACK banded Cholesky solve and factorisation, and banded triangular solve (:class:`_Band`).
_PBSV = lapack.dpbsv
_PBTRF = lapack.dpbtrf
_TBTRS = lapack.dtbtrs

__all__ = ["KINDS", "ConstrainedOptions", "FeedbackPolicy", "solve_constrained"]

#: The constraint kinds of the solver, each with its own penalty ``ρ``.
KINDS = (
    "control_u",
    "control_U",
    "size_max",
    "size_min",
    "obstacle",
    "target_center",
    "target_configuration",
)


@dataclass(frozen=True)
class ConstrainedOptions:
    """Options of :func:`solve_constrained` (keyword arguments of the same names).

    Attributes
    ----------
    tolerance : float
        Largest violation accepted, in length units (MATH §6); also the certificate's.
    substeps : int
        Constraint points per step for (4)–(6) (``t_k + j h / substeps``); the certificate
        checks the same points.
    margin : float or None
        Tightening of every inequality; ``None`` means ``10 × tolerance``.
    enforce_target : bool
        Treat the target set ``M`` as a constraint (otherwise only the terminal cost pulls).
    max_outer : int
        Multiplier updates at most.
    max_iterations : int
        Iterations at most, over all outer iterations: the backward passes of the inner iLQR
        loops and the Newton steps (one per model built).
    max_inner : int
        iLQR iterations at most per outer iteration (then the multipliers are updated).
    warm_iterations : int
        Budget of a warm-started solve that took the multipliers over; if it has not converged
        by then, the solve starts again from the warm start's controls alone (with the full
        ``max_iterations``), and if that fails too, cold (``details["warm_start_abandoned_after"]``
        says so): a warm start that fails costs at most two full solves more than a cold one.
    penalty_initial, penalty_scaling, penalty_max : float
        ``ρ`` at the start, its growth factor ``φ`` and its cap.
    inner_tolerance : float
        Relative expected decrease of the augmented Lagrangian below which an inner loop stops.
    complementarity_tolerance : float
        Largest accepted ``Σ λ_i max(−c_i, 0)`` relative to ``1 + |J|``: multipliers left on
        constraints that are no longer active (a warm start's, or an early outer iteration's)
        keep pushing the path away from them, so a feasible point is only accepted once they
        have let go (that sum bounds the cost given away by them, to first order).
    max_refinements : int
        Rounds of added check points where (4)–(6) peak between the regular ones. A round runs
        when the converged point's certificate fails (always, with ``certify_result=False``).
    warm_multipliers : bool
        Take the multipliers, penalties and added check points over from a warm start (else
        only its policy, for the initial controls).
    obstacle_hessian : str
        ``"gauss-newton"`` (the default): the clearance terms' Hessian is ``ρ ∇c ∇cᵀ`` plus the
        convex curvature of the support term in ``X``; ``"exact"``: plus the curvature of the
        obstacle's boundary (:func:`.constraints.signed_distance_hessian`), which is negative
        semidefinite in ``c``. Measured (``bench/scenarios.py``, cold): exact takes more
        iterations (paper 28 against 20, 3-D 53 against 43), since the indefinite stage
        Hessians it makes need regularisation, so it is not the default.
    warm_multiplier_violation : float
        The multipliers are taken over only when the warm start's controls, rolled out in the
        new problem, violate no constraint by more than this (tightened, in each constraint's
        scaling of :mod:`.constraints`, length units near the bounds) and
        the constraints that carry the multipliers are still active, to this much on average
        (weighted by the multipliers). Otherwise the active set has changed. If nothing is
        violated by more than this (an obstacle that held the plan moved away from it), the
        previous point is a KKT point of a nearby problem and the solve starts with the Newton
        steps from the old multipliers (``"kept, Newton first"``; the bench's moved obstacles,
        table "Warm starts against a cold solve" of ``bench/RESULTS.md``). With a violation
        there is a new contact. If it is shallow (no violation above a quarter of the
        container's smallest semi-axis: an obstacle moved a little into the path, as between
        two replans of a moving obstacle), the old contacts still hold and the solve keeps
        their multipliers (``"kept, shallow contact"``; when the rule was chosen, obstacles
        moved 0.02 and 0.05 into the paths of the bench's four scenarios took 42 iterations in
        all with them, against 58 from the controls alone). A deep one (an obstacle added onto
        the path) may change the way round, whose side may have to be chosen as in a cold
        start: the old multipliers and their stiff
        penalties would hold the path to the old contacts (a small obstacle dropped onto the
        paper path: 35 iterations against 11), and it starts from the controls alone
        (``"dropped"``). ``details["warm_multipliers"]`` says which.
    warm_penalty_max : float
        Cap on the penalties taken over from a warm start. Large penalties keep a shifted
        problem at its (Bellman) optimum; a lower cap lets the inner solve wander off it,
        since the augmented Lagrangian is only locally convex for large ρ. (With the Newton
        steps the penalties usually end low, at their initial value.)
    newton_steps : int
        Newton (SQP) steps at most after an outer iteration once the violation is below
        ``newton_violation`` (:func:`_newton_steps`); ``0`` switches them off (the first-order
        multiplier updates alone, as ALTRO's outer loop). Each step counts as an iteration
        (the model it builds may take up to six backward passes: five penalty levels and the
        Gauss–Newton model, :func:`_newton_model`); not tried with more than
        600 active constraint rows. Measured (``make bench``, the table
        "Newton steps on and off" of ``bench/RESULTS.md``, 26 problems, cold): iterations
        without / with 3.3× (median; paper 20 → 5, 3-D 43 → 8), time 0.9× to 3.9× (run of
        2026-12-21 20:07).
    newton_violation : float
        Largest violation (length units) at which the Newton steps are tried; further out the
        linearised active set is not yet worth a step. The inner iLQR loop hands over to them
        after a full step that leaves a violation in ``(accept, newton_violation]``, before it
        has converged (:func:`_newton_ready`).
    certify_result : bool
        Run :func:`.certificate.certify` on the result.
    blas_threads : int or None
        Threads of numpy's and SciPy's OpenBLAS during the solve (:func:`.blas.limited_threads`;
        the previous count is restored after it); ``None`` leaves the count alone. The solve's
        matrices are small, and with OpenBLAS's default of one thread per core a busy core
        makes its larger calls wait: measured (``make bench``, "Busy machine" in
        ``bench/RESULTS.md``), the 3-D cold solve beside a process that keeps one of two
        cores busy took 186 ms with one thread and 228 ms with OpenBLAS's default (medians,
        run of 2026-12-21 20:07; the default took 1.2× to 2.5× as long in the seven runs since
        2026-12-18); on the idle machine 193 and 254 ms.
    time_limit : float or None
        Wall-clock seconds the whole solve may take (its fallback attempts included); ``None``
        means no limit. Checked before each iteration: when the time is up, the solve stops
        where it is and returns that point (or, if it is not certified, the point of the
        attempts made that breaks (3)–(6) least), with its gains and its certificate (which
        may still certify it: a feasible point need not be optimal), ``converged=False`` and
        ``details["time_limit_reached"]`` (true only when the limit stopped the solve); no
        fallback attempt starts after it. So a solve can overrun the limit by its set-up, one
        iteration or the Newton steps of one outer iteration (up to ``newton_steps`` models),
        and the final gains and certificate.
    """

    tolerance: float = 1e-6
    substeps: int = 8
    margin: float | None = None
    enforce_target: bool = True
    max_outer: int = 25
    max_iterations: int = 400
    max_inner: int = 30
    warm_iterations: int = 15
    penalty_initial: float = 10.0
    penalty_scaling: float = 10.0
    penalty_max: float = 1e6
    inner_tolerance: float = 1e-9
    complementarity_tolerance: float = 1e-7
    max_refinements: int = 6
    warm_penalty_max: float = 1e6
    warm_multipliers: bool = True
    obstacle_hessian: str = "gauss-newton"
    warm_multiplier_violation: float = 1e-3
    newton_steps: int = 5
    newton_violation: float = 1e-2
    certify_result: bool = True
    blas_threads: int | None = 1
    time_limit: float | None = None


# --------------------------------------------------------------------------- problem data


@dataclass
class _Problem:
    """Everything fixed during a solve: sizes, discretisation, check points, bounds."""

    scenario: Scenario
    n: int
    m: int
    N: int
    S: int
    h: float
    t: FloatArray
    Az: FloatArray  # (nz, nz)
    Bz: FloatArray  # (nz, nw)
    A_s: FloatArray  # (S, n, n): e^{A s_j h}
    B_s: FloatArray  # (S, n, m)
    T: FloatArray  # (S, nz, nz + nw): check-point state as a linear map of (z_k, w_k)
    check_t: FloatArray  # (C + E,) base grid (N S + 1 points, the last is t1), then the extra points
    q_b: FloatArray  # (C + E, nb, n) obstacle centres at the check points
    Q_b: FloatArray  # (nb, n, n)
    z0: FloatArray
    margin: float
    kinds: tuple[str, ...]
    enforce_target: bool
    # bounds
    mu: float
    nu: float
    r_min: float
    r_max: float
    delta: float
    q_T: FloatArray
    X_T: FloatArray
    Q_T: FloatArray
    eps_q: float
    eps_Q: float
    X_ref: FloatArray
    alpha: float
    beta: float
    gamma_X: float
    lam_q: float
    lam_X: float
    exact_obstacle_hessian: bool = False
    #: The model in the states alone (:class:`_Band`), where ``ℬ_d`` is square and invertible.
    band: _Band | None = None
    # Extra check points added by the refinement (MATH §6, "between steps"): step, fraction, map.
    extra_k: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    extra_s: FloatArray = field(default_factory=lambda: np.zeros(0))
    extra_A: FloatArray = field(default_factory=lambda: np.zeros((0, 0, 0)))
    extra_B: FloatArray = field(default_factory=lambda: np.zeros((0, 0, 0)))
    extra_T: FloatArray = field(default_factory=lambda: np.zeros((0, 0, 0)))

    @property
    def E(self) -> int:
        return int(self.extra_k.size)

    @property
    def points(self) -> int:
        """All check points, ``C + E``."""
        return self.C + self.E

    @property
    def nz(self) -> int:
        return self.n + self.n * self.n

    @property
    def nw(self) -> int:
        return self.m + self.m * self.n

    @property
    def C(self) -> int:
        return self.N * self.S + 1

    @property
    def nb(self) -> int:
        return int(self.Q_b.shape[0])


def _kron_eye(n: int, M: FloatArray) -> FloatArray:
    """``I_n ⊗ M`` (block diagonal; ``np.kron`` costs a hundred microseconds a call)."""
    r, c = M.shape
    out = np.zeros((n * r, n * c))
    for i in range(n):
        out[i * r : (i + 1) * r, i * c : (i + 1) * c] = M
    return out


_DISCRETE_CACHE: dict[tuple[bytes, bytes, tuple[int, int], float], tuple[FloatArray, FloatArray]] = {}


def _discrete(A: FloatArray, B: FloatArray, h: float) -> tuple[FloatArray, FloatArray]:
    """:func:`.dynamics.discretize`, in closed form for ``A = 0`` and cached otherwise (replans reuse it)."""
    if not np.any(A):
        return np.eye(A.shape[0]), h * B
    key = (A.tobytes(), B.tobytes(), B.shape, float(h))
    if key not in _DISCRETE_CACHE:
        if len(_DISCRETE_CACHE) > 4096:
            _DISCRETE_CACHE.clear()
        _DISCRETE_CACHE[key] = discretize(A, B, h)
    A_d, B_d = _DISCRETE_CACHE[key]
    return A_d.copy(), B_d.copy()


def _problem(scenario: Scenario, options: ConstrainedOptions) -> _Problem:
    target = scenario.require_target()
    n, m, N, S, h = scenario.n, scenario.m, scenario.steps, options.substeps, scenario.h
    A_d, B_d = _discrete(scenario.A, scenario.B, h)
    nz, nw = n + n * n, m + m * n
    Az = np.zeros((nz, nz))
    Bz = np.zeros((nz, nw))
    Az[:n, :n] = A_d
    Az[n:, n:] = _kron_eye(n, A_d)
    Bz[:n, :m] = B_d
    Bz[n:, m:] = _kron_eye(n, B_d)
    A_s = np.empty((S, n, n))
    B_s = np.empty((S, n, m))
    T = np.zeros((S, nz, nz + nw))
    for j in range(S):
        if j == 0:
            A_s[j], B_s[j] = np.eye(n), np.zeros((n, m))
        else:
            A_s[j], B_s[j] = _discrete(scenario.A, scenario.B, h * j / S)
        T[j, :n, :n] = A_s[j]
        T[j, n:nz, n:nz] = _kron_eye(n, A_s[j])
        T[j, :n, nz : nz + m] = B_s[j]
        T[j, n:nz, nz + m :] = _kron_eye(n, B_s[j])
    t = scenario.times
    check_t = np.concatenate([(t[:-1, None] + h * np.arange(S)[None, :] / S).ravel(), t[-1:]])
    obstacles = scenario.obstacles
    if obstacles:
        q_b = np.stack([ob.center_at(check_t, scenario.t0) for ob in obstacles], axis=1)
        Q_b = np.stack([ob.configuration for ob in obstacles])
    else:
        q_b = np.zeros((check_t.size, 0, n))
        Q_b = np.zeros((0, n, n))
    c = scenario.constraints
    kinds = []
    if math.isfinite(c.mu):
        kinds.append("control_u")
    if math.isfinite(c.nu):
        kinds.append("control_U")
    if math.isfinite(c.r_max):
        kinds.append("size_max")
    if c.r_min > 0.0:
        kinds.append("size_min")
    if obstacles:
        kinds.append("obstacle")
    if options.enforce_target:
        kinds += ["target_center", "target_configuration"]
    w = scenario.weights
    problem = _Problem(
        scenario=scenario,
        n=n,
        m=m,
        N=N,
        S=S,
        h=h,
        t=t,
        Az=Az,
        Bz=Bz,
        A_s=A_s,
        B_s=B_s,
        T=T,
        check_t=check_t,
        q_b=q_b,
        Q_b=Q_b,
        z0=to_vector(scenario.q0, scenario.X0),
        margin=10.0 * options.tolerance if options.margin is None else options.margin,
        kinds=tuple(kinds),
        enforce_target=options.enforce_target,
        mu=c.mu,
        nu=c.nu,
        r_min=c.r_min,
        r_max=c.r_max,
        delta=c.delta,
        q_T=target.center,
        X_T=target.shape,
        Q_T=target.configuration,
        eps_q=target.tolerance_center,
        eps_Q=target.tolerance_configuration,
        X_ref=scenario.X_ref,
        alpha=w.alpha,
        beta=w.beta,
        gamma_X=w.gamma_shape,
        lam_q=w.lambda_center,
        lam_X=w.lambda_shape,
        exact_obstacle_hessian=options.obstacle_hessian == "exact",
    )
    problem.extra_A = np.zeros((0, n, n))
    problem.extra_B = np.zeros((0, n, m))
    problem.extra_T = np.zeros((0, nz, nz + nw))
    problem.band = _band(Az, Bz, N)
    return problem


def _intra_step_maps(P: _Problem, fractions: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(A_d(s h), B_d(s h))`` and the full map ``T`` for each fraction ``s`` of a step (MATH §5b)."""
    n, m, nz, nw = P.n, P.m, P.nz, P.nw
    sc = P.scenario
    E = fractions.size
    if not np.any(sc.A):  # :func:`_discrete`'s closed form, for all fractions at once
        A_e = np.broadcast_to(np.eye(n), (E, n, n)).copy()
        B_e = (fractions * P.h)[:, None, None] * sc.B
    else:
        A_e = np.empty((E, n, n))
        B_e = np.empty((E, n, m))
        for i, frac in enumerate(fractions):
            A_e[i], B_e[i] = _discrete(sc.A, sc.B, frac * P.h)
    T = np.zeros((E, nz, nz + nw))
    T[:, :n, :n] = A_e
    T[:, :n, nz : nz + m] = B_e
    for a in range(n):
        rows = slice(n + a * n, n + (a + 1) * n)
        T[:, rows, rows] = A_e
        T[:, rows, nz + m + a * m : nz + m + (a + 1) * m] = B_e
    return A_e, B_e, T


# --------------------------------------------------------------------------- multipliers


@dataclass
class _Multipliers:
    """Multipliers of every constraint and the penalties, per kind."""

    obstacle: FloatArray  # (C, nb)
    size_max: FloatArray  # (C,)
    size_min: FloatArray  # (C,)
    control_u: FloatArray  # (N,)
    control_U: FloatArray  # (N,)
    target_center: FloatArray  # ()
    target_configuration: FloatArray  # ()
    rho: dict[str, float] = field(default_factory=dict)

    @classmethod
    def zeros(cls, P: _Problem, rho: float) -> _Multipliers:
        return cls(
            obstacle=np.zeros((P.points, P.nb)),
            size_max=np.zeros(P.points),
            size_min=np.zeros(P.points),
            control_u=np.zeros(P.N),
            control_U=np.zeros(P.N),
            target_center=np.zeros(()),
            target_configuration=np.zeros(()),
            rho=dict.fromkeys(P.kinds, rho),
        )


# --------------------------------------------------------------------------- evaluation


#: Constraints on the check-point states; their first entry, the fixed initial state, is not enforced.
_STATE_KINDS = ("size_max", "size_min", "obstacle")


def _enforced(kind: str, values: Any) -> FloatArray:
    """``values`` of one constraint kind without the initial state's entry (which nothing can change)."""
    array = np.asarray(values, dtype=np.float64)
    return array[1:] if kind in _STATE_KINDS else array


@dataclass
class _Values:
    """Constraint values (tightened, ``≤ 0`` is satisfied) along one trajectory."""

    cost: float
    obstacle: FloatArray  # (C, nb)
    obstacle_l: FloatArray  # (C, nb, n) maximising directions
    size_max: FloatArray  # (C,) (λmax(Q) − r_max²) / (2 r_max) + margin
    size_min: FloatArray  # (C,) r_min − σmin(X) + margin
    control_u: FloatArray  # (N,)
    control_U: FloatArray  # (N,)
    target_center: float
    target_configuration: float
    qc: FloatArray  # (C, n) check-point states
    Xc: FloatArray  # (C, n, n)
    sigma: FloatArray  # (C, n) singular values of X (ascending), sqrt of the eigenvalues of Q
    oriented: bool  # det X > 0 at every check point (the shape factor never degenerates)
    #: Eigenvectors of ``Q`` (left singular vectors of ``X``), ``(C, n, n)``: given in 2-D (closed
    #: form), else computed by :meth:`eigenvectors_at` for the points asked (line searches never
    #: ask, the derivatives ask at the points where a size bound is active or has a multiplier).
    eigenvectors: FloatArray | None = None
    Qc: FloatArray | None = None  # (C, n, n) X Xᵀ at the check points

    def eigenvectors_at(self, points: np.ndarray) -> FloatArray:
        """``(len(points), n, n)`` eigenvectors of ``Q`` at ``points`` (ascending, as ``np.linalg.eigh``).

        The same numbers as for the whole stack (``eigh`` works matrix by matrix).
        """
        if self.eigenvectors is not None:
            chosen: FloatArray = self.eigenvectors[points]
            return chosen
        assert self.Qc is not None
        return _symmetric_eigen(self.Qc[points])[1]

    def violations(self, P: _Problem) -> dict[str, float]:
        return {
            kind: max(0.0, float(np.max(_enforced(kind, getattr(self, kind)), initial=-np.inf)))
            for kind in P.kinds
        }


def _check_states(P: _Problem, z: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray]:
    q, X = from_vector(z, P.n)
    u, U = from_vector(w, P.m, P.n)
    # (tensordot is a BLAS product; these einsums' own loops are 5–10× slower here)
    qc = np.tensordot(q[:-1], P.A_s, axes=([1], [2])) + np.tensordot(u, P.B_s, axes=([1], [2]))
    Xc = np.tensordot(P.A_s, X[:-1], axes=([2], [1])) + np.tensordot(P.B_s, U, axes=([2], [1]))
    Xc = Xc.transpose(2, 0, 1, 3)  # (j, a, k, c) → (k, j, a, c)
    parts_q = [qc.reshape(-1, P.n), q[-1:]]
    parts_X = [Xc.reshape(-1, P.n, P.n), X[-1:]]
    if P.E:
        k = P.extra_k
        parts_q.append(np.einsum("eab,eb->ea", P.extra_A, q[k]) + np.einsum("eab,eb->ea", P.extra_B, u[k]))
        parts_X.append(
            np.einsum("eab,ebc->eac", P.extra_A, X[k]) + np.einsum("eab,ebc->eac", P.extra_B, U[k])
        )
    return np.concatenate(parts_q), np.concatenate(parts_X)


def _objective(P: _Problem, z: FloatArray, w: FloatArray) -> float:
    """``J_h`` of MATH §5b with ``γ_b = 0``."""
    q, X = from_vector(z, P.n)
    u, U = from_vector(w, P.m, P.n)
    J = P.h * (P.alpha * float(np.sum(u * u)) + P.beta * float(np.sum(U * U)))
    if P.gamma_X:
        D = X[:-1] - P.X_ref
        J += P.h * P.gamma_X * float(np.sum(D * D))
    eq = q[-1] - P.q_T
    eX = X[-1] - P.X_T
    return J + P.lam_q * float(eq @ eq) + P.lam_X * float(np.sum(eX * eX))


def _symmetric_eigen(Q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``np.linalg.eigh`` of the symmetric parts of a stack ``Q (K, n, n)``; closed form for 2 × 2.

    In 2-D, ``λ = m ± r`` with ``m`` the mean of the diagonal, ``r = hypot((a − c)/2, b)``, and
    the eigenvectors at the angle ``θ = atan2(2b, a − c)/2`` (ascending, as ``eigh``; the signs
    of eigenvectors are arbitrary either way), to a few rounding errors of ``‖Q‖`` like LAPACK's.
    """
    if Q.shape[-1] != 2:
        lam, V = np.linalg.eigh(0.5 * (Q + np.swapaxes(Q, 1, 2)))
        return np.asarray(lam, dtype=np.float64), np.asarray(V, dtype=np.float64)
    a, c = Q[:, 0, 0], Q[:, 1, 1]
    b = 0.5 * (Q[:, 0, 1] + Q[:, 1, 0])
    half = 0.5 * (a - c)
    mean = 0.5 * (a + c)
    radius = np.hypot(half, b)
    theta = 0.5 * np.arctan2(b, half)
    cos, sin = np.cos(theta), np.sin(theta)
    lam = np.stack([mean - radius, mean + radius], axis=1)
    V = np.empty(Q.shape)
    V[:, 0, 0], V[:, 1, 0] = -sin, cos  # smallest
    V[:, 0, 1], V[:, 1, 1] = cos, sin  # largest
    return lam, V


def _forms(l: FloatArray, Q: FloatArray) -> FloatArray:
    """``l_kbᵀ Q_k l_kb`` for directions ``l (K, B, n)`` and matrices ``Q (K, n, n)``: ``(K, B)``.

    (As a batched product: the three-operand einsum is up to 3× slower with several obstacles.)
    """
    forms: FloatArray = np.einsum("kbi,kbi->kb", l @ np.swapaxes(Q, 1, 2), l)
    return forms


def _obstacle_forms(l: FloatArray, Q_b: FloatArray) -> FloatArray:
    """``l_kbᵀ Q_b l_kb`` for directions ``l (K, B, n)`` and one matrix per obstacle ``Q_b (B, n, n)``."""
    lb = np.swapaxes(l, 0, 1)  # (B, K, n)
    forms: FloatArray = np.einsum("bki,bki->kb", lb @ np.swapaxes(Q_b, 1, 2), lb)
    return forms


#: Pairs whose lower bound of ``sd`` proves the (tightened) clearance met by more than this, and that
#: carry no multiplier, skip the exact signed distance (:func:`_values`). Every use of a clearance
#: value away from a multiplier is through ``max(c, 0)`` (the merit, the violations, the active
#: set, the multiplier update), so the bound serves as well there. (Against a margin of 0.25, which
#: evaluated far more pairs exactly: the same iterations and objectives to 7e-16 in all 20 problems
#: of the bench's main table, in 0.90–1.09 of the time, mostly below 1, the least with 5 obstacles.)
_FAR = 1e-6


#: Size-bound values (length units) above ``−_SIZE_SCREEN`` get LAPACK's eigenvalues in 3-D.
_SIZE_SCREEN = 1e-3


def _eigenvalues(P: _Problem, Q: FloatArray) -> FloatArray:
    """Eigenvalues (ascending) of the check points' ``Q (K, n, n)``, exact where a size bound is near.

    In 3-D the closed form (:func:`.batched.symmetric_eigenvalues_3`, good to a few
    ``1e-8 ‖Q‖``) screens every point, and LAPACK's are taken where a size bound (4), (5) is
    within ``_SIZE_SCREEN`` of active by it (or beyond it), where the bounds are decided; further
    inside, the closed form's values are the constraints' to far below the margin. Otherwise
    LAPACK's for all (2-D: :func:`_values` has its own closed form).
    """
    if P.n != 3:
        return np.asarray(np.linalg.eigvalsh(Q), dtype=np.float64)
    lam = symmetric_eigenvalues_3(Q)
    near = np.zeros(Q.shape[0], dtype=bool)
    if "size_max" in P.kinds:
        near |= (lam[:, -1] - P.r_max**2) / (2 * P.r_max) + P.margin > -_SIZE_SCREEN
    if "size_min" in P.kinds:
        near |= P.r_min - np.sqrt(np.maximum(lam[:, 0], 0.0)) + P.margin > -_SIZE_SCREEN
    near |= ~np.isfinite(lam).all(axis=1)
    if np.any(near):
        lam[near] = np.linalg.eigvalsh(Q[near])
    return lam


def _values(
    P: _Problem, z: FloatArray, w: FloatArray, l0: FloatArray | None, exact: BoolArray | None = None
) -> _Values:
    """Constraint values along ``(z, w)``; ``exact`` marks obstacle pairs that need the exact ``sd``."""
    qc, Xc = _check_states(P, z, w)
    C, n, nb = P.points, P.n, P.nb
    Qc = outer_products(Xc)  # symmetric to the last bit
    if n == 2:
        lam_Q, V = _symmetric_eigen(Qc)
    else:
        lam_Q, V = _eigenvalues(P, Qc), None
    if nb:
        # Where a lower bound of sd proves the clearance met (and no multiplier sits) the bound is
        # enough: such points are inactive (see _FAR). The bound is the support function's value at the
        # direction between the centres, sd ≥ ⟨l, d⟩ − sqrt(lᵀQl) − sqrt(lᵀQ_b l) for l = d / ‖d‖
        # (MATH §3: sd is the maximum over unit l), which is never below the ball bound.
        diff = qc[:, None, :] - P.q_b
        dist = np.linalg.norm(diff, axis=2)
        l = diff / np.maximum(dist, 1e-300)[:, :, None]
        bound = (
            dist
            - np.sqrt(np.maximum(_forms(l, Qc), 0.0))
            - np.sqrt(np.maximum(_obstacle_forms(l, P.Q_b), 0.0))
        )
        c_obs = P.delta + P.margin - bound
        far = c_obs < -_FAR
        if exact is not None:
            far &= ~exact
        ci, bi = np.nonzero(~far)
        if ci.size:
            # (6) as in constraints.obstacle_constraint, with the Q already formed and no gradients.
            sd_near, l_near = signed_distance_batch(
                qc[ci] - P.q_b[ci, bi], Qc[ci], P.Q_b[bi], None if l0 is None else l0[ci, bi]
            )
            c_obs[ci, bi] = P.delta + P.margin - sd_near
            l[ci, bi] = l_near
    else:
        c_obs, l = np.zeros((C, 0)), np.zeros((C, 0, n))
    # Size bounds (4), (5) on the extreme eigenvalues of Q: ±(λ(Q) − r²) / (2r) (+ margin), ≈ ±(σ − r)
    # near the bound, with ∂λ/∂X = 2 v vᵀ X for the unit eigenvector v.
    lam = lam_Q
    sigma = np.sqrt(np.maximum(lam, 0.0))
    size_max = np.zeros(C)
    size_min = np.zeros(C)
    if "size_max" in P.kinds:
        size_max = (lam[:, -1] - P.r_max**2) / (2 * P.r_max) + P.margin
    if "size_min" in P.kinds:
        # In σ itself: the gradient −v vᵀ X / σmin keeps unit size however thin the container gets.
        size_min = P.r_min - sigma[:, 0] + P.margin
    oriented = bool(np.all(det(Xc[1:]) > 0.0)) if C > 1 else True
    u, U = from_vector(w, P.m, P.n)
    c_u = norm_constraint(u, P.mu)[0] + P.margin if "control_u" in P.kinds else np.zeros(P.N)
    c_U = norm_constraint(U, P.nu)[0] + P.margin if "control_U" in P.kinds else np.zeros(P.N)
    iN = P.C - 1
    eq = qc[iN] - P.q_T
    eQ = Qc[iN] - P.Q_T
    t_q = (float(eq @ eq) - P.eps_q**2) / (2 * P.eps_q) + P.margin
    t_Q = (float(np.sum(eQ * eQ)) - P.eps_Q**2) / (2 * P.eps_Q) + P.margin
    return _Values(
        cost=_objective(P, z, w),
        obstacle=c_obs,
        obstacle_l=l,
        size_max=size_max,
        size_min=size_min,
        control_u=c_u,
        control_U=c_U,
        target_center=t_q,
        target_configuration=t_Q,
        qc=qc,
        Xc=Xc,
        sigma=sigma,
        oriented=oriented,
        eigenvectors=V,
        Qc=Qc,
    )


def _scalar_terms(lam: FloatArray, c: FloatArray, rho: float) -> tuple[FloatArray, FloatArray, BoolArray]:
    """ALTRO's augmented-Lagrangian term ``λc + ρc²/2`` where ``c ≥ 0`` or ``λ > 0`` (else 0).

    Returns the terms, their derivatives ``λ + ρc`` (0 where inactive) and the activity mask.
    A constraint with a positive multiplier stays in the quadratic model even while slightly
    inside, so the Newton step does not run through it between multiplier updates (with the
    PHR form, ``max(0, λ + ρc)²``, a large ``ρ`` shrinks the region where the model is valid).
    """
    lam = np.asarray(lam, dtype=np.float64)
    c = np.asarray(c, dtype=np.float64)
    dual, active = _scalar_duals(lam, c, rho)
    value: FloatArray = np.where(active, lam * c + 0.5 * rho * c * c, 0.0)
    return value, dual, active


def _scalar_duals(lam: FloatArray, c: FloatArray, rho: float) -> tuple[FloatArray, BoolArray]:
    """The derivatives and the activity mask of :func:`_scalar_terms`, without the terms."""
    active: BoolArray = (lam > 0.0) | (c > 0.0)
    dual: FloatArray = np.where(active, lam + rho * c, 0.0)
    return dual, active


def _merit(P: _Problem, v: _Values, mult: _Multipliers) -> float:
    """The augmented Lagrangian ``J + Σ`` of :func:`_scalar_terms` over all constraints."""
    total = v.cost
    for kind in P.kinds:
        lam, c = _enforced(kind, getattr(mult, kind)), _enforced(kind, getattr(v, kind))
        total += float(np.sum(_scalar_terms(lam, c, mult.rho[kind])[0]))
    return total


@dataclass
class _Derivatives:
    lz: FloatArray  # (N + 1, nz)
    lw: FloatArray  # (N, nw)
    lzz: FloatArray  # (N + 1, nz, nz)
    lww: FloatArray  # (N, nw, nw)
    lwz: FloatArray  # (N, nw, nz)


def _norm_curvature(l: FloatArray, X: FloatArray, weight: FloatArray) -> FloatArray:
    """``Σ_i weight_i ∇²_X ‖Xᵀ l_i‖`` (:func:`.constraints.support_curvature`), PSD.

    Shapes: ``l (C, k, n)``, ``X (C, n, n)``, ``weight (C, k)`` → ``(C, n², n²)`` in ``vec`` order.
    """
    C, _, n = l.shape
    ci, bi = np.nonzero(weight > 0.0)
    out = np.zeros((C, n * n, n * n))
    if ci.size:
        terms = support_curvature(l[ci, bi], X[ci]) * weight[ci, bi][:, None, None]
        np.add.at(out, ci, terms)
    return out


#: Regularisation (relative to the stage Hessians' scale) beyond which a backward pass is given up.
_REG_LIMIT = 1e12

#: Violation (length units) above which the σmin curvature's penalty weight stops growing.
_CURVATURE_VIOLATION = 1e-3


def _sigma_min_curvature(X: FloatArray, exact: bool = False) -> FloatArray:
    """The PSD part of ``−∇²σmin(X)`` in ``vec`` order, ``(K, n², n²)`` for ``X (K, n, n)``.

    With ``X = U Σ Vᵀ`` and ``a_ij = u_iᵀ dX v_j``, the second-order term of the smallest singular
    value ``σ_1`` is ``Σ_{j≠1} [σ_1 (a_1j² + a_j1²) + 2 σ_j a_1j a_j1] / (σ_1² − σ_j²)``. In ``−σ_1``
    each pair splits into ``(a_1j + a_j1)² / (2 (σ_j − σ_1))`` (convex: the container stretching
    along its thin axis) and ``−(a_1j − a_j1)² / (2 (σ_j + σ_1))`` (concave: turning), and the
    convex part is what the model keeps, as the Gauss–Newton model keeps the support term's. The
    gap ``σ_j − σ_1`` is floored at ``1e-3 (σ_j + σ_1)`` (a round container has no smooth ``σmin``).
    ``exact``: the concave part too, i.e. the whole ``−∇²σmin`` (for the Newton steps).
    """
    K, n, _ = X.shape
    U, sig, Vt = np.linalg.svd(X)  # descending singular values: the smallest is the last
    u1, v1 = U[:, :, -1], Vt[:, -1, :]
    out = np.zeros((K, n * n, n * n))
    for j in range(n - 1):
        uj, vj = U[:, :, j], Vt[:, j, :]
        # vec(u vᵀ) in column order: entry (a, b) at b n + a.
        s = (v1[:, :, None] * uj[:, None, :] + vj[:, :, None] * u1[:, None, :]).reshape(K, n * n)
        gap = np.maximum(sig[:, j] - sig[:, -1], 1e-3 * (sig[:, j] + sig[:, -1]))
        out += s[:, :, None] * s[:, None, :] / (2.0 * gap)[:, None, None]
        if exact:
            r = (vj[:, :, None] * u1[:, None, :] - v1[:, :, None] * uj[:, None, :]).reshape(K, n * n)
            out -= r[:, :, None] * r[:, None, :] / (2.0 * (sig[:, j] + sig[:, -1]))[:, None, None]
    return out


def _clearance_gradients(l: FloatArray, Xc: FloatArray) -> FloatArray:
    """Gradients in ``z = (q, vec X)`` of ``δ − sd`` at maximisers ``l (K, nb, n)``, states ``Xc (K, n, n)``.

    ``∂sd/∂q = l`` and ``∂sd/∂X = −l lᵀX / sqrt(lᵀ X Xᵀ l)`` (envelope theorem, MATH §3).
    """
    Q = outer_products(Xc)
    root = np.sqrt(_forms(l, Q))
    lX = np.einsum("kbi,kij->kbj", l, Xc)
    g_X = np.einsum("kbi,kbj->kbij", l, lX) / root[:, :, None, None]
    return to_vector(-l, g_X)


def _size_gradients(P: _Problem, v: _Values, kind: str, points: np.ndarray, vec: FloatArray) -> FloatArray:
    """Gradients in ``z`` of the size bounds (4) (``size_max``) or (5) (``size_min``) at ``points``.

    ``vec (len(points), n)``: the unit eigenvector of ``λmax`` (4) or ``λmin`` (5) of ``Q`` there.
    (4): ``∂λmax/∂X = 2 v vᵀ X`` over ``2 r_max``; (5): ``−∂σmin/∂X = −v vᵀ X / σmin = −u vᵀ``.
    Returns ``(len(points), nz)``.
    """
    scale: float | FloatArray
    Xc = v.Xc[points]
    if kind == "size_max":
        sign, scale = 1.0, P.r_max
    else:
        sign, scale = -1.0, np.maximum(v.sigma[points, 0], 1e-12)[:, None, None]
    g_X = sign * vec[:, :, None] * np.einsum("ka,kab->kb", vec, Xc)[:, None, :] / scale
    return to_vector(np.zeros((points.size, P.n)), g_X)


def _target_gradient(P: _Problem, z_N: FloatArray, kind: str) -> FloatArray:
    """Gradient in ``z_N`` of the target set's ``(‖q_N − q_T‖² − ε_q²) / (2ε_q)`` or its ``Q`` twin."""
    q, X = from_vector(z_N, P.n)
    if kind == "target_center":
        return to_vector((q - P.q_T) / P.eps_q, np.zeros((P.n, P.n)))
    return to_vector(np.zeros(P.n), 2 * (X @ X.T - P.Q_T) @ X / P.eps_Q)


def _derivatives(
    P: _Problem, z: FloatArray, w: FloatArray, v: _Values | None, mult: _Multipliers, exact: bool = False
) -> _Derivatives:
    """Gradient and Gauss–Newton Hessian of the augmented Lagrangian, per stage (all steps at once).

    ``v`` is ``None`` only for a problem without constraints (``P.kinds`` empty): the cost alone.

    ``exact``: the whole curvature of the clearance and of ``−σmin`` (the Newton steps' model),
    not only their convex parts. The others are as in the iterations: the controls' and the
    target centre's curvature is exact, ``λmax``'s its convex part ``(I ⊗ v vᵀ) λ̃ / r``, and
    the target configuration has only its Gauss–Newton term.
    """
    n, m, N, S, C, nb = P.n, P.m, P.N, P.S, P.points, P.nb
    nz, nw = P.nz, P.nw
    ny = nz + nw
    q, X = from_vector(z, n)
    u, U = from_vector(w, m, n)
    h = P.h
    # The quadratic cost (MATH §5b, γ_b = 0).
    lz = np.zeros((N + 1, nz))
    lzz = np.zeros((N + 1, nz, nz))
    lw = to_vector(2 * h * P.alpha * u, 2 * h * P.beta * U)
    lww = np.zeros((N, nw, nw))
    idx_w = np.arange(nw)
    lww[:, idx_w[:m], idx_w[:m]] = 2 * h * P.alpha
    lww[:, idx_w[m:], idx_w[m:]] = 2 * h * P.beta
    lwz = np.zeros((N, nw, nz))
    idx_z = np.arange(nz)
    if P.gamma_X:
        lz[:N, n:] = to_vector(np.zeros((N, n)), 2 * h * P.gamma_X * (X[:-1] - P.X_ref))[:, n:]
        lzz[:N, idx_z[n:], idx_z[n:]] = 2 * h * P.gamma_X
    lz[N] = to_vector(2 * P.lam_q * (q[-1] - P.q_T), 2 * P.lam_X * (X[-1] - P.X_T))
    lzz[N, idx_z[:n], idx_z[:n]] += 2 * P.lam_q
    lzz[N, idx_z[n:], idx_z[n:]] += 2 * P.lam_X
    if v is None:
        if P.kinds:
            raise ValueError(f"the constraints {P.kinds} need their values")
        return _Derivatives(lz=lz, lw=lw, lzz=lzz, lww=lww, lwz=lwz)

    # State constraints at the check points: gradients g (in z-space), weights λ̃ and ρ·[active].
    Xc = v.Xc
    grads: list[FloatArray] = []  # each (C, nz)
    duals: list[FloatArray] = []  # each (C,)
    weights: list[FloatArray] = []  # each (C,)
    valid = np.ones(C)
    valid[0] = 0.0  # the initial state is fixed
    curvature = np.zeros((C, n * n, n * n))  # convex curvature of the constraint terms in vec X
    curved = False  # whether anything was added to it
    obstacle_hessian: FloatArray | None = None  # (C, nz, nz), the exact curvature of the clearance terms
    if "obstacle" in P.kinds:
        rho = mult.rho["obstacle"]
        dual, active = _scalar_duals(mult.obstacle, v.obstacle, rho)
        dual = dual * valid[:, None]
        active = active & (valid[:, None] > 0)
        l = v.obstacle_l
        g = np.zeros((C, nb, nz))  # (C, nb, nz); only where it carries a dual or a penalty
        ci, bi = np.nonzero((dual != 0.0) | active)
        if ci.size:
            g[ci, bi] = _clearance_gradients(l[ci, bi][:, None, :], Xc[ci])[:, 0]
        if np.any(dual > 0) and (P.exact_obstacle_hessian or exact):
            # The whole Hessian of δ − sd (MATH §3): the support term's convex curvature in X and
            # the obstacle boundary's curvature in q, which Gauss–Newton would miss.
            ci, bi = np.nonzero(dual > 0)
            hess_sd, _ = signed_distance_hessian(v.qc[ci] - P.q_b[ci, bi], Xc[ci], P.Q_b[bi], l[ci, bi])
            obstacle_hessian = np.zeros((C, nz, nz))
            np.add.at(obstacle_hessian, ci, -dual[ci, bi][:, None, None] * hess_sd)
        elif np.any(dual > 0):
            curvature = curvature + _norm_curvature(l, Xc, np.maximum(dual, 0.0))
            curved = True
        for b in range(nb):
            grads.append(g[:, b])
            duals.append(dual[:, b])
            weights.append(np.where(active[:, b], rho, 0.0))
    for kind, sign, radius, col in (("size_max", 1.0, P.r_max, -1), ("size_min", -1.0, P.r_min, 0)):
        if kind not in P.kinds:
            continue
        # (4): ∂λmax/∂X = 2 v vᵀ X, and the term has the PSD curvature (I ⊗ v vᵀ) λ̃ / r, kept.
        # (5): ∂σmin/∂X = v vᵀ X / σmin = u vᵀ; the convex part of the curvature of r_min − σmin is
        # kept (:func:`_sigma_min_curvature`), the concave part (rotations) is not.
        rho = mult.rho[kind]
        dual, active = _scalar_duals(getattr(mult, kind), getattr(v, kind), rho)
        dual = dual * valid
        active = active & (valid > 0)
        if not np.any(active):
            continue
        # Only where the term is active or carries a multiplier: elsewhere its gradient meets a
        # zero dual and a zero weight, and the eigenvectors of 3-D stacks cost a LAPACK call each.
        where = np.flatnonzero(active | (dual != 0.0))
        vec = np.zeros((C, n))
        vec[where] = v.eigenvectors_at(where)[:, :, col]
        g = np.zeros((C, nz))
        g[where] = _size_gradients(P, v, kind, where, vec[where])
        grads.append(g)
        duals.append(dual)
        weights.append(np.where(active, rho, 0.0))
        if sign > 0:
            M = vec[:, :, None] * vec[:, None, :] * (np.maximum(dual, 0.0) / radius)[:, None, None]
            for a in range(n):
                curvature[:, a * n : (a + 1) * n, a * n : (a + 1) * n] += M
            curved = True
        else:
            # The weight λ + ρ c of the curvature, with c capped near the boundary: far outside,
            # a large ρ c would make the model refuse to change the shape at all.
            near = getattr(mult, kind) + rho * np.minimum(getattr(v, kind), _CURVATURE_VIOLATION)
            lam = np.where(active, np.maximum(near, 0.0), 0.0) * valid
            points = np.flatnonzero(lam > 0.0)
            if points.size:
                hess = _sigma_min_curvature(Xc[points], exact=exact)
                np.add.at(curvature, points, lam[points, None, None] * hess)
                curved = True
    if grads:
        G = np.stack(grads, axis=1)  # (C, nc, nz)
        D = np.stack(duals, axis=1)  # (C, nc)
        W = np.stack(weights, axis=1)
        g_state = np.einsum("kc,kcz->kz", D, G)  # (C, nz)
        # Gauss–Newton Hessian at the check points, plus the kept curvature in the vec-X block:
        # only at the points that carry a multiplier or a penalty (all curvature is at those), and
        # only the steps with such a point get stage terms (most of the path is free).
        live = np.flatnonzero(np.any(W != 0.0, axis=1) | np.any(D != 0.0, axis=1))
        H_state = np.zeros((C, nz, nz))
        G_live = G[live]
        H_live = np.matmul(np.swapaxes(G_live * W[live, :, None], 1, 2), G_live)
        if curved:
            H_live[:, n:, n:] += curvature[live]
        if obstacle_hessian is not None:
            H_live += obstacle_hessian[live]
        H_state[live] = H_live
        B0 = N * S  # base grid points on the steps; B0 is t1, then the extra points
        # Steps: the check-point state is T_j (z_k, w_k), so the stage terms are Σ_j T_jᵀ g, Σ_j T_jᵀ H T_j.
        T_cat = P.T.reshape(S * nz, ny)
        gy = g_state[:B0].reshape(N, S * nz) @ T_cat
        Hy = np.zeros((N, ny, ny))
        ks = np.unique(live[live < B0] // S)
        if ks.size:
            HT = np.matmul(H_state[:B0].reshape(N, S, nz, nz)[ks], P.T)  # (steps, S, nz, ny)
            Hy[ks] = np.matmul(T_cat.T, HT.reshape(ks.size, S * nz, ny))
        if P.E:
            Te = P.extra_T
            ge = np.einsum("ez,ezy->ey", g_state[B0 + 1 :], Te)
            He = np.matmul(np.swapaxes(Te, 1, 2), np.matmul(H_state[B0 + 1 :], Te))
            np.add.at(gy, P.extra_k, ge)
            np.add.at(Hy, P.extra_k, He)
        lz[:N] += gy[:, :nz]
        lw += gy[:, nz:]
        lzz[:N] += Hy[:, :nz, :nz]
        lww += Hy[:, nz:, nz:]
        lwz += Hy[:, nz:, :nz]
        lz[N] += g_state[B0]
        lzz[N] += H_state[B0]

    # Controls (3): curvature λ̃ I / b is PSD and kept.
    for kind, bound, sl in (("control_u", P.mu, slice(0, m)), ("control_U", P.nu, slice(m, nw))):
        if kind not in P.kinds:
            continue
        rho = mult.rho[kind]
        dual, active = _scalar_duals(getattr(mult, kind), getattr(v, kind), rho)
        if not np.any(active):
            continue  # (the duals are zero where inactive: nothing to add)
        g = w[:, sl] / bound
        lw[:, sl] += dual[:, None] * g
        lww[:, sl, sl] += rho * active[:, None, None] * np.einsum("ki,kj->kij", g, g)
        lww[:, sl, sl] += (np.maximum(dual, 0.0) / bound)[:, None, None] * np.eye(sl.stop - sl.start)
    # Target set.
    if "target_center" in P.kinds:
        rho = mult.rho["target_center"]
        dual_a, act_a = _scalar_duals(mult.target_center, np.asarray(v.target_center), rho)
        dual_t = float(dual_a)
        g = _target_gradient(P, z[-1], "target_center")
        lz[N] += dual_t * g
        lzz[N] += rho * float(act_a) * np.outer(g, g)
        lzz[N, idx_z[:n], idx_z[:n]] += max(dual_t, 0.0) / P.eps_q
    if "target_configuration" in P.kinds:
        rho = mult.rho["target_configuration"]
        dual_a, act_a = _scalar_duals(mult.target_configuration, np.asarray(v.target_configuration), rho)
        g = _target_gradient(P, z[-1], "target_configuration")
        lz[N] += float(dual_a) * g
        lzz[N] += rho * float(act_a) * np.outer(g, g)
    return _Derivatives(lz=lz, lw=lw, lzz=lzz, lww=lww, lwz=lwz)


# --------------------------------------------------------------------------- backward and forward passes


@dataclass
class _Backward:
    K: FloatArray  # (N, nw, nz)
    d: FloatArray  # (N, nw)
    Vz: FloatArray  # (N + 1, nz)
    Vzz: FloatArray  # (N + 1, nz, nz)
    dV1: float
    dV2: float
    Qww: FloatArray | None = None  # (N, nw, nw), with the regularisation
    #: ``(N, nw, 1 + c)``: the feed-forward ``d`` and those of the ``c`` extra linear terms (the
    #: ``D_k`` of :func:`_lq_responses`), when :func:`_backward` was given any.
    D: FloatArray | None = None


def _backward(
    P: _Problem,
    der: _Derivatives,
    reg: float,
    extra: tuple[FloatArray, FloatArray] | None = None,
    live: np.ndarray | None = None,
) -> _Backward | None:
    """Riccati-like recursion of iLQR with regularisation ``reg`` on ``Q_ww``; None if not PD.

    Each step works on the augmented stage matrix ``[[Q_ww, Q_wz, Q_w], [Q_zw, Q_zz, Q_z]]``
    (``w`` first), formed with one product through ``[ℬ_d 𝒜_d]``; the gains come from one
    Cholesky solve (LAPACK ``posv``) and the value update from one more product, using
    ``Q_ww S + [Q_wz Q_w] = −reg S`` for ``S = [K d]``.

    ``extra = (Rz (N + 1, nz, c), Rw (N, nw, c))`` (only with ``reg = 0``): ``c ≥ 0`` more linear
    terms, swept beside ``(l_z, l_w)`` as more columns of the same solves (their ``V_z`` are the
    ``v_k`` of :func:`_lq_responses`); the feed-forwards of all ``1 + c`` are returned in ``D``.

    ``live (N,)``: with ``extra``, how many of its columns (a prefix) may be nonzero at each
    step: a column whose terms are all at stage ``s`` or before (a constraint row of stage
    ``s``, :func:`_row_terms`) is zero in ``V_k`` and ``D_k`` for ``k > s``, so with the columns
    in order of decreasing stage the steps skip the rest (the rows of a long horizon are
    spread over it, and each step's work grows with the columns it carries). The steps before
    the earliest row's stage carry the unit basis of ``R^nz`` instead of more than ``2 nz``
    columns (an obstacle halfway along puts every row there; their ``D_k`` are recovered in one
    product at the end).
    """
    N, nz, nw = P.N, P.nz, P.nw
    ny = nz + nw
    c = 0 if extra is None else extra[0].shape[2]
    if c and reg:
        raise ValueError("_backward: extra linear terms need the unregularised model (reg = 0)")
    AB = np.hstack([P.Bz, P.Az])  # (nz, ny), w first
    # Q_k = [ℬ 𝒜]ᵀ T_k + L_k = [[ℬ 𝒜]ᵀ | I] [T_k; L_k] with T_k = [V_zz [ℬ 𝒜] | V_z v] of the step
    # after: one product a step adds the stage terms too (each stage's L_k sits below its T_k in TL).
    ABtI = np.hstack([AB.T, np.eye(ny)])  # (ny, nz + ny)
    AB1 = np.zeros((nz + 1, ny + 1))
    AB1[:nz, :ny] = AB
    AB1[nz, ny] = 1.0
    TL = np.empty((N, nz + ny, ny + 1 + c))
    L = TL[:, nz:]
    L[:, :nw, :nw] = der.lww
    L[:, :nw, nw:ny] = der.lwz
    L[:, :nw, ny] = der.lw
    L[:, nw:, :nw] = np.swapaxes(der.lwz, 1, 2)
    L[:, nw:, nw:ny] = der.lzz[:N]
    L[:, nw:, ny] = der.lz[:N]
    # [K d D], negated in the loop, and [V_zz V_z v]: zero where a column is not live yet.
    S_all = (np.zeros if live is not None else np.empty)((N, nw, nz + 1 + c))
    Qa_all = np.empty((N, ny, ny + 1 + c))  # the stage matrices; rows w: [Q_ww Q_wz Q_w]
    V_all = (np.zeros if live is not None else np.empty)((N + 1, nz, nz + 1 + c))
    V = V_all[N]
    V[:, :nz] = der.lzz[N]
    V[:, nz] = der.lz[N]
    if extra is not None:
        L[:, :nw, ny + 1 :] = extra[1]
        L[:, nw:, ny + 1 :] = extra[0][:N]
        V[:, nz + 1 :] = extra[0][N]
    reg_w = reg * np.eye(nw)
    posv = _POSV
    # Every product writes into its place in the stacks (each numpy call costs microseconds).
    widths = None if live is None else (ny + 1 + np.asarray(live)).tolist()
    # The steps before the earliest rows' stage ``first`` add no terms to any column, so there each
    # column's ``v_{k+1}`` and ``D_k`` are linear in its ``v_first``: those steps carry the unit
    # basis of ``R^nz`` instead of the ``c`` columns, and the columns' ``D_k`` are the basis's
    # times ``C = [v_first]`` (nz × c), one product for all those steps at the end.
    first = -1 if widths is None else sum(1 for width in widths if width == ny + 1 + c) - 1
    compress = first > 0 and c > 2 * nz  # first = -1 without ``live``
    C = None
    if compress and widths is not None:
        widths[:first] = [ny + 1 + nz] * first
    for k in range(N - 1, -1, -1):
        Qa = Qa_all[k]
        V = V_all[k + 1]
        if compress and k == first - 1:
            C = V[:, nz + 1 :].copy()
            V[:, nz + 1 : 2 * nz + 1] = np.eye(nz)
        T = TL[k, :nz]
        if c:
            width = ny + 1 + c if widths is None else widths[k]
            Qa = Qa[:, :width]
            np.matmul(V[:, :nz], AB, out=T[:, :ny])
            T[:, ny:width] = V[:, nz : width - nw]
            np.matmul(ABtI, TL[k, :, :width], out=Qa)
        else:
            np.matmul(V, AB1, out=T)
            np.matmul(ABtI, TL[k], out=Qa)
        H = Qa[:nw, :nw] + reg_w if reg else Qa[:nw, :nw]
        _, sol, info = posv(H, Qa[:nw, nw:])
        if info != 0:
            return None  # Q_ww + reg I not positive definite: refuse the pass
        Vk = V_all[k, :, : sol.shape[1]]
        S_all[k, :, : sol.shape[1]] = sol  # S = −sol
        np.matmul(Qa[nw:, :nw], sol, out=Vk)
        np.subtract(Qa[nw:, nw:], Vk, out=Vk)
        if reg:
            Vk -= reg * (sol[:, :nz].T @ sol)
    if C is not None:
        basis = S_all[:first, :, nz + 1 : 2 * nz + 1].copy()
        np.matmul(basis, C, out=S_all[:first, :, nz + 1 :])
    # Each step's V_zz update is symmetric in exact arithmetic, so V_zz drifts from symmetry by
    # rounding only, which the closed loop's congruence carries back without growth where it is
    # stable; it is made exact once for all steps (symmetrising every step cost two calls a step).
    Vzz_all = V_all[:, :, :nz]
    Vzz_all += np.swapaxes(Vzz_all, 1, 2).copy()
    Vzz_all *= 0.5
    np.negative(S_all, out=S_all)
    Qw_all = Qa_all[:, :nw]
    K = S_all[:, :, :nz]
    d = S_all[:, :, nz]
    Qww = Qw_all[:, :, :nw]
    Qw = Qw_all[:, :, ny]
    dV1 = float(np.vdot(d, Qw))
    dV2 = 0.5 * float(np.vdot(d, np.einsum("kij,kj->ki", Qww, d)))
    return _Backward(
        K=np.ascontiguousarray(K),
        d=np.ascontiguousarray(d),
        Vz=np.ascontiguousarray(V_all[:, :, nz]),
        Vzz=np.ascontiguousarray(V_all[:, :, :nz]),
        dV1=dV1,
        dV2=dV2,
        Qww=Qww + reg * np.eye(nw) if reg else Qww,
        D=np.ascontiguousarray(S_all[:, :, nz:]) if extra is not None else None,
    )


def _rollout(P: _Problem, z: FloatArray, w: FloatArray, bw: _Backward) -> tuple[FloatArray, FloatArray]:
    """The full step of ``bw`` in closed loop from ``(z, w)`` (the line search scales it: it is linear).

    ``w'_k = w_k + d_k + K_k (z'_k − z_k)``, so ``z'_{k+1} = (𝒜 + ℬK_k) z'_k + ℬ (w_k + d_k − K_k z_k)``:
    one affine recursion, swept by :func:`.batched.affine_sweep`.
    """
    K = bw.K
    w_ff = w + bw.d
    F = P.Az + np.matmul(P.Bz, K)
    e = (w_ff - np.matmul(K, z[:-1, :, None])[:, :, 0]) @ P.Bz.T
    z_new = affine_sweep(F, e, P.z0)
    w_new = w_ff + np.matmul(K, (z_new[:-1] - z[:-1])[:, :, None])[:, :, 0]
    return z_new, w_new


def _simulate(P: _Problem, w: FloatArray) -> FloatArray:
    """The states of the controls ``w`` from ``z_0`` (:func:`.batched.affine_sweep`)."""
    return affine_sweep(np.broadcast_to(P.Az, (P.N, P.nz, P.nz)), w @ P.Bz.T, P.z0)


# --------------------------------------------------------------------------- the model in the states

#: ``ℬ_d`` is inverted for :class:`_Band` only up to this condition number.
_BAND_CONDITION = 1e8


@dataclass(frozen=True)
class _Band:
    """The backward pass's quadratic model in the states alone, for square invertible ``ℬ_d`` (``m = n``).

    With ``δw_k = ℬ⁻¹ (δz_{k+1} − 𝒜 δz_k)`` (``δz_0 = 0``), the model of the stage terms
    ``(l_z, l_w, l_zz, l_wz, l_ww)`` is a quadratic in ``(δz_1, …, δz_N)`` whose Hessian is
    block tridiagonal, ``nz × nz`` blocks: a band of half-width ``2 nz − 1``. It is congruent to
    the model's Hessian in the controls (the map between the two is invertible), so it is
    positive definite exactly when every ``Q_ww`` of the backward pass is, and its minimisers are
    those of the backward pass and its forward sweep (:func:`_lq_responses`). One banded
    Cholesky solve (LAPACK ``pbsv``) takes the place of the pass's ``N`` steps of small calls:
    on 100 steps of 6 × 6, 0.22 ms against 1.04 ms (the pass and its closed loop) for the
    gradient alone, 0.65 against 1.83 ms with 22 more columns, the same (4.0 ms) with 141
    (:func:`_band_solve`); the gains and value function of the final model, from the factor of
    the states taken last to first, 0.35–0.6 against 0.9–1.5 ms (:func:`_band_gains`). With
    12 × 12 blocks (3-D) the two are about even.
    """

    Bi: FloatArray  # (nw, nz) ℬ⁻¹
    T: FloatArray  # (2 nz, 2 nz): (δz_k, δz_{k+1}) → (δz_k, δw_k)
    kd: int  # half-width of the band, 2 nz − 1
    source: np.ndarray  # entries of the block rows (N, nz, 2 nz) that are in the band (_band_index)
    target: np.ndarray  # their places in LAPACK's upper band storage (kd + 1, N nz), flattened


def _band(Az: FloatArray, Bz: FloatArray, N: int) -> _Band | None:
    """The :class:`_Band` of the dynamics ``(𝒜, ℬ)`` on ``N`` steps, or None when ``ℬ`` is not square or
    its condition number exceeds :data:`_BAND_CONDITION`."""
    nz, nw = Bz.shape
    if nz != nw or not np.linalg.cond(Bz) <= _BAND_CONDITION:
        return None
    Bi = np.asarray(np.linalg.inv(Bz), dtype=np.float64)
    T = np.zeros((2 * nz, 2 * nz))
    T[:nz, :nz] = np.eye(nz)
    T[nz:, :nz] = -Bi @ Az
    T[nz:, nz:] = Bi
    source, target = _band_index(N, nz)
    return _Band(Bi=Bi, T=T, kd=2 * nz - 1, source=source, target=target)


@functools.lru_cache(maxsize=64)
def _band_index(N: int, nz: int) -> tuple[np.ndarray, np.ndarray]:
    """:attr:`_Band.source` and :attr:`_Band.target` for ``N`` block rows of ``nz`` (replans reuse them).

    Block row ``j`` holds its diagonal block and its coupling with block row ``j + 1``; the band
    storage keeps the upper triangle, entry ``(i, col)`` at ``[kd + i − col, col]``.
    """
    kd = 2 * nz - 1
    j, a, b = np.meshgrid(np.arange(N), np.arange(nz), np.arange(2 * nz), indexing="ij")
    row, col = j * nz + a, j * nz + b
    keep = ((b >= a) & (col < N * nz)).ravel()
    source = np.flatnonzero(keep)
    target = ((kd + row - col) * (N * nz) + col).ravel()[source]
    source.flags.writeable = False
    target.flags.writeable = False
    return source, target


def _band_terms(
    P: _Problem, der: _Derivatives, extra: tuple[FloatArray, FloatArray] | None = None
) -> tuple[FloatArray, FloatArray]:
    """The stage terms of ``der`` (and ``extra``) in ``(δz_k, δz_{k+1})``: Hessians ``(N, 2 nz, 2 nz)``,
    gradients ``(N, 2 nz, 1 + c)``, by ``Tᵀ H T`` and ``Tᵀ g`` (:class:`_Band`)."""
    band = P.band
    assert band is not None
    N, nz = P.N, P.nz
    c = 0 if extra is None else extra[0].shape[2]
    H = np.empty((N, 2 * nz, 2 * nz))
    H[:, :nz, :nz] = der.lzz[:N]
    H[:, :nz, nz:] = np.swapaxes(der.lwz, 1, 2)
    H[:, nz:, :nz] = der.lwz
    H[:, nz:, nz:] = der.lww
    g = np.empty((N, 2 * nz, 1 + c))
    g[:, :nz, 0] = der.lz[:N]
    g[:, nz:, 0] = der.lw
    if extra is not None:
        g[:, :nz, 1:] = extra[0][:N]
        g[:, nz:, 1:] = extra[1]
    return np.matmul(band.T.T, np.matmul(H, band.T)), np.matmul(band.T.T, g)


def _band_system(
    P: _Problem, der: _Derivatives, extra: tuple[FloatArray, FloatArray] | None = None
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The model ``der`` (and ``extra``) in the states, taken last to first, for LAPACK's band routines.

    Returns the Hessian in upper band storage ``(kd + 1, N nz)``, the right-hand sides ``(N nz,
    1 + c)`` (the gradients, not negated) and the stage terms of :func:`_band_terms`. Block row
    ``i`` is ``δz_{N−i}``: ``[D_{N−i} | b_{N−i−1}ᵀ]`` (its coupling with ``δz_{N−i−1}``, next in
    the order), ``D_j = c_{j−1} + a_j`` (``+ l_zz,N`` for ``j = N``) with stage ``k``'s blocks
    ``[[a_k, b_k], [b_kᵀ, c_k]]``; ``δz_j`` is the second state of stage ``j − 1`` and the first
    of stage ``j``.
    """
    band = P.band
    assert band is not None
    N, nz = P.N, P.nz
    c = 0 if extra is None else extra[0].shape[2]
    Hs, gs = _band_terms(P, der, extra)
    R = np.zeros((N, nz, 2 * nz))
    R[:, :, :nz] = Hs[::-1, nz:, nz:]
    R[1:, :, :nz] += Hs[:0:-1, :nz, :nz]
    R[0, :, :nz] += der.lzz[N]
    R[:-1, :, nz:] = np.swapaxes(Hs[:0:-1, :nz, nz:], 1, 2)
    rhs = gs[::-1, nz:].copy()
    rhs[1:] += gs[:0:-1, :nz]
    rhs[0, :, 0] += der.lz[N]
    if extra is not None:
        rhs[0, :, 1:] += extra[0][N]
    ab = np.zeros((band.kd + 1, N * nz))
    ab.ravel()[band.target] = R.ravel()[band.source]
    return ab, rhs.reshape(N * nz, 1 + c), Hs, gs


def _band_solve(
    P: _Problem, der: _Derivatives, extra: tuple[FloatArray, FloatArray] | None = None
) -> tuple[FloatArray, FloatArray] | None:
    """The minimisers of the unregularised model ``der`` by :class:`_Band`, or None if it is not PD.

    As :func:`_lq_responses` of :func:`_backward` given ``extra`` (``c`` columns): ``δz (N + 1, nz,
    1 + c)`` (``δz_0 = 0``) and ``δw (N, nw, 1 + c)``, column 0 for the model's own gradient.
    """
    band = P.band
    assert band is not None
    N, nz = P.N, P.nz
    c = 0 if extra is None else extra[0].shape[2]
    ab, rhs, _, _ = _band_system(P, der, extra)
    _, x, info = _PBSV(ab, rhs, overwrite_ab=1, overwrite_b=1)
    if info != 0:
        return None  # not positive definite (or not finite)
    dz = np.zeros((N + 1, nz, 1 + c))
    np.negative(x.reshape(N, nz, 1 + c)[::-1], out=dz[1:])  # block row i is δz_{N−i}
    dw = np.matmul(band.Bi, dz[1:] - np.matmul(P.Az, dz[:-1]))
    return dz, dw


def _band_gains(P: _Problem, der: _Derivatives) -> _Backward | None:
    """What :func:`_backward` gives for the unregularised model ``der`` (gains, value function), by
    :class:`_Band`: the banded Cholesky factor of the states taken last to first. None if not PD.

    Eliminating ``δz_N, …, δz_1`` in turn leaves on ``δz_j`` the Schur complement ``Σ_j = U_jᵀ U_j``
    (``U_j`` the factor's diagonal block there), which is ``M_{j−1} = c_{j−1} + V_zz,j`` of the
    cost-to-go recursion (stage ``k``'s blocks ``[[a_k, b_k], [b_kᵀ, c_k]]`` and gradient
    ``[p_k; r_k]`` in ``(δz_k, δz_{k+1})``); the factor's block beside it is ``W_k = U_{k+1}⁻ᵀ b_kᵀ``,
    and the forward solve ``Uᵀ y = ĝ`` gives ``y_{k+1} = U_{k+1}⁻ᵀ (r_k + V_z,k+1)``. Hence
    ``V_zz,k = a_k − W_kᵀ W_k``, ``V_z,k = p_k − W_kᵀ y_{k+1}`` and, as ``δz_{k+1} =
    −U_{k+1}⁻¹ (W_k δz_k + y_{k+1})`` at the minimum, ``K_k = −ℬ⁻¹ (U_{k+1}⁻¹ W_k + 𝒜)`` and
    ``d_k = −ℬ⁻¹ U_{k+1}⁻¹ y_{k+1}``. ``dV1 = −yᵀy`` and ``dV2 = −dV1 / 2`` (the model's change).
    """
    band = P.band
    assert band is not None
    N, nz = P.N, P.nz
    ab, rhs, Hs, gs = _band_system(P, der)
    a, b = Hs[:, :nz, :nz], Hs[:, :nz, nz:]
    factor, info = _PBTRF(ab, overwrite_ab=1)
    if info != 0:
        return None
    y, info = _TBTRS(factor, rhs, uplo="U", trans="T")
    if info != 0:
        return None
    F = np.zeros((N, nz, 2 * nz))
    F.ravel()[band.source] = factor.ravel()[band.target]
    U = F[::-1, :, :nz]  # U[j] is the diagonal block of δz_{j+1}
    W = np.empty((N, nz, nz))  # W[k] = U_{k+1}⁻ᵀ b_kᵀ
    W[1:] = F[-2::-1, :, nz:]
    W[0] = np.linalg.solve(U[0].T, b[0].T)
    yk = y.reshape(N, nz)[::-1]  # yk[k] is y_{k+1}
    Vzz = np.empty((N + 1, nz, nz))
    Vz = np.empty((N + 1, nz))
    Vzz[:N] = a - np.matmul(np.swapaxes(W, 1, 2), W)
    Vzz[N] = der.lzz[N]
    Vz[:N] = gs[:, :nz, 0] - np.matmul(np.swapaxes(W, 1, 2), yk[:, :, None])[:, :, 0]
    Vz[N] = der.lz[N]
    Vzz += np.swapaxes(Vzz, 1, 2).copy()
    Vzz *= 0.5
    Uinv = np.linalg.inv(U)
    K = -np.matmul(band.Bi, np.matmul(Uinv, W) + P.Az)
    d = -np.matmul(band.Bi, np.matmul(Uinv, yk[:, :, None]))[:, :, 0]
    dV1 = -float(np.vdot(y, y))
    return _Backward(K=K, d=d, Vz=Vz, Vzz=Vzz, dV1=dV1, dV2=-0.5 * dV1)


def _model_step(
    P: _Problem, der: _Derivatives, reg: float, z: FloatArray, w: FloatArray
) -> tuple[FloatArray, FloatArray, float, float] | None:
    """The inner loop's full step of the model ``der`` regularised by ``reg``: ``(z', w', dV1, dV2)``.

    ``dV1 + dV2`` is the model's predicted change. :func:`_band_solve` where the problem has a
    band and ``reg = 0`` (then ``dV1 = gᵀδ`` and ``dV2 = ½ δᵀHδ = −dV1 / 2``, as the backward
    pass's sums are at its minimiser), else :func:`_backward` and :func:`_rollout`. None where the
    model is not positive definite.
    """
    if reg == 0.0 and P.band is not None:
        solved = _band_solve(P, der)
        if solved is None:
            return None
        dz, dw = solved[0][:, :, 0], solved[1][:, :, 0]
        dV1 = float(np.vdot(der.lz, dz) + np.vdot(der.lw, dw))
        return z + dz, w + dw, dV1, -0.5 * dV1
    bw = _backward(P, der, reg)
    if bw is None:
        return None
    z_new, w_new = _rollout(P, z, w, bw)
    return z_new, w_new, bw.dV1, bw.dV2


def _responses(
    P: _Problem,
    der: _Derivatives,
    extra: tuple[FloatArray, FloatArray] | None = None,
    live: np.ndarray | None = None,
) -> tuple[FloatArray, FloatArray] | None:
    """The unregularised model's minimisers for its gradient and ``extra`` (as :func:`_band_solve`).

    By :func:`_band_solve` where the problem has a band, else by :func:`_backward` (``live`` as
    there) and :func:`_lq_responses`; None where the model is not positive definite.
    """
    if P.band is not None:
        return _band_solve(P, der, extra)
    if extra is None:
        extra = (np.zeros((P.N + 1, P.nz, 0)), np.zeros((P.N, P.nw, 0)))
    bw = _backward(P, der, 0.0, extra, live)
    return None if bw is None else _lq_responses(P, bw)


# --------------------------------------------------------------------------- active-set Newton steps

#: Active constraints beyond which the Newton step is not tried (its Schur complement is dense).
_NEWTON_MAX_ROWS = 600

#: A full Newton step at most this long (relative to the controls) settles the steps...
_NEWTON_SETTLED = 1e-6
#: ...as does one at most ``[0]`` long and at most ``[1]`` times the previous full step: the
#: convergence is then visibly superlinear, and the next step would be of the order of its
#: square, a few times ``_NEWTON_SETTLED`` (2e-3 rather than 1e-3 saves the last pass of the
#: paper case's cold solve and of its warm start after the obstacle moved away, steps of
#: 1.6e-3 followed by 3.3e-6, and of the 3-D cold solve; the objectives move by 4e-8 at most).
_NEWTON_SUPERLINEAR = (2e-3, 0.1)

#: The Newton model's penalties as a fraction of the outer loop's (:func:`_newton_model`), raised
#: a hundredfold at a time, to at most ``_NEWTON_PENALTY_MAX``, where its backward pass is not
#: positive definite.
_NEWTON_PENALTY = 0.01
_NEWTON_PENALTY_MAX = 1e6


@dataclass
class _Rows:
    """The active constraints as rows of the stage-wise KKT system.

    Row ``i`` is ``c_i + a_iᵀ δy_{k_i} = 0`` with ``y_k = (z_k, w_k)`` (``z_N`` alone at ``k = N``,
    the ``w`` part of ``a_i`` zero); ``blocks`` says where each kind's rows are and which
    multipliers they carry: ``(kind, first row, index into the multiplier array)``.
    """

    stage: np.ndarray  # (M,) in 0..N
    a: FloatArray  # (M, nz + nw)
    c: FloatArray  # (M,)
    lam: FloatArray  # (M,)
    blocks: list[tuple[str, int, tuple[np.ndarray, ...]]]


def _stage_rows(P: _Problem, points: np.ndarray, g: FloatArray) -> tuple[np.ndarray, FloatArray]:
    """Stages and ``(z_k, w_k)`` gradients of state constraints at ``points`` (``z`` gradients ``g``)."""
    N, S, nz = P.N, P.S, P.nz
    B0 = N * S
    stage = np.empty(points.size, dtype=int)
    a = np.zeros((points.size, nz + P.nw))
    base = points < B0
    stage[base] = points[base] // S
    a[base] = np.einsum("kz,kzy->ky", g[base], P.T[points[base] % S])
    end = points == B0
    stage[end] = N
    a[end, :nz] = g[end]
    extra = points > B0
    e = points[extra] - B0 - 1
    stage[extra] = P.extra_k[e]
    a[extra] = np.einsum("kz,kzy->ky", g[extra], P.extra_T[e])
    return stage, a


def _active_rows(P: _Problem, z: FloatArray, w: FloatArray, v: _Values, mult: _Multipliers) -> _Rows:
    """The constraints of the augmented Lagrangian's model (violated or with ``λ > 0``) as KKT rows."""
    m, N, nz = P.m, P.N, P.nz
    ny = nz + P.nw
    stages: list[np.ndarray] = []
    grads: list[FloatArray] = []
    values: list[FloatArray] = []
    lams: list[FloatArray] = []
    blocks: list[tuple[str, int, tuple[np.ndarray, ...]]] = []
    rows = 0

    def add(kind: str, index: tuple[np.ndarray, ...], stage: np.ndarray, a: FloatArray) -> None:
        nonlocal rows
        blocks.append((kind, rows, index))
        stages.append(stage)
        grads.append(a)
        values.append(np.atleast_1d(np.asarray(getattr(v, kind), dtype=np.float64)[index]))
        lams.append(np.atleast_1d(np.asarray(getattr(mult, kind), dtype=np.float64)[index]))
        rows += stage.size

    for kind in P.kinds:
        _, active = _scalar_duals(getattr(mult, kind), getattr(v, kind), mult.rho[kind])
        if kind == "obstacle":
            active[0] = False  # the initial state is fixed
            ci, bi = np.nonzero(active)
            if ci.size:
                g = _clearance_gradients(v.obstacle_l[ci, bi][:, None, :], v.Xc[ci])[:, 0]
                add(kind, (ci, bi), *_stage_rows(P, ci, g))
        elif kind in ("size_max", "size_min"):
            active[0] = False
            points = np.flatnonzero(active)
            if points.size:
                col = -1 if kind == "size_max" else 0
                vec = v.eigenvectors_at(points)[:, :, col]
                add(kind, (points,), *_stage_rows(P, points, _size_gradients(P, v, kind, points, vec)))
        elif kind in ("control_u", "control_U"):
            steps = np.flatnonzero(active)
            if steps.size:
                sl, bound = (slice(0, m), P.mu) if kind == "control_u" else (slice(m, P.nw), P.nu)
                a = np.zeros((steps.size, ny))
                a[:, nz + sl.start : nz + sl.stop] = w[steps, sl] / bound
                add(kind, (steps,), steps, a)
        elif bool(active):  # the target set, at t1
            a = np.zeros((1, ny))
            a[0, :nz] = _target_gradient(P, z[-1], kind)
            add(kind, (), np.array([N]), a)
    if not stages:
        return _Rows(np.zeros(0, dtype=int), np.zeros((0, ny)), np.zeros(0), np.zeros(0), [])
    return _Rows(
        np.concatenate(stages), np.concatenate(grads), np.concatenate(values), np.concatenate(lams), blocks
    )


def _set_multipliers(mult: _Multipliers, rows: _Rows, lam: FloatArray) -> None:
    """Write ``lam`` (one per row of ``rows``) into ``mult``."""
    for i, (kind, first, index) in enumerate(rows.blocks):
        last = rows.blocks[i + 1][1] if i + 1 < len(rows.blocks) else lam.size
        if index:
            array = np.array(getattr(mult, kind), dtype=np.float64)
            array[index] = lam[first:last]
            setattr(mult, kind, array)
        else:
            setattr(mult, kind, np.asarray(float(lam[first])))


def _row_terms(P: _Problem, rows: _Rows, order: np.ndarray | None = None) -> tuple[FloatArray, FloatArray]:
    """The rows' gradients as linear terms for :func:`_backward`: ``Rz (N + 1, nz, M)``, ``Rw (N, nw, M)``.

    Column ``j`` is row ``order[j]`` (default: row ``j``).
    """
    N, nz, M = P.N, P.nz, rows.c.size
    Rz = np.zeros((N + 1, nz, M))
    Rw = np.zeros((N, P.nw, M))
    cols = np.arange(M)
    stage, a = (rows.stage, rows.a) if order is None else (rows.stage[order], rows.a[order])
    Rz[stage, :, cols] = a[:, :nz]
    inner = stage < N
    Rw[stage[inner], :, cols[inner]] = a[inner, nz:]
    return Rz, Rw


def _column_order(P: _Problem, rows: _Rows) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows as :func:`_backward`'s extra columns, by decreasing stage: ``(order, position, live)``.

    Column ``j`` is row ``order[j]``, row ``i`` is column ``position[i]``, and the first
    ``live[k]`` columns (the rows of stage ``k`` or later) are the live ones at step ``k``.
    """
    order = np.argsort(-rows.stage, kind="stable")
    position = np.empty_like(order)
    position[order] = np.arange(order.size)
    live = np.searchsorted(-rows.stage[order], -np.arange(P.N), side="right")
    return order, position, live


#: Up to this many columns :func:`_lq_responses` sweeps by :func:`.batched.affine_sweep` (a scan's
#: ``log₂ N`` products grow with the columns, the loop's ``N`` small ones hardly do: on 100 steps
#: of 6 × 6 the scan took 0.26 ms for 11 columns against the loop's 0.42, 1.5 ms for 93 against 0.29).
_SCAN_COLUMNS = 16


def _lq_responses(P: _Problem, bw: _Backward) -> tuple[FloatArray, FloatArray]:
    """Minimisers of the backward pass's quadratic model with other linear terms, many at once.

    ``bw`` is an unregularised :func:`_backward` given ``extra = (Rz, Rw)`` (``c`` columns): its
    ``D`` holds ``D_k`` for the model's own gradient (column 0) and for each extra term, with
    ``D_k = −Q_ww⁻¹ (r_w + ℬᵀ v_{k+1})`` and ``v_k = r_z + 𝒜ᵀ v_{k+1} + K_kᵀ (r_w + ℬᵀ v_{k+1})``
    (as ``K_kᵀ Q_ww = −Q_zw``), the sweep that :func:`_backward` runs for ``(l_z, l_w)``. Returns
    the minimising ``δz (N + 1, nz, 1 + c)`` (``δz_0 = 0``) and ``δw (N, nw, 1 + c)``, with
    ``δw_k = D_k + K_k δz_k`` and ``δz_{k+1} = (𝒜 + ℬ K_k) δz_k + ℬ D_k`` (a scan for at most
    :data:`_SCAN_COLUMNS` columns, else a loop).
    """
    assert bw.D is not None
    N, nz = P.N, P.nz
    K = bw.K
    D = bw.D
    F = P.Az + np.matmul(P.Bz, K)
    E = np.matmul(P.Bz, D)
    dz = affine_sweep(F, E, np.zeros((nz, D.shape[2])), scan=D.shape[2] <= _SCAN_COLUMNS)
    dw = D + np.matmul(K, dz[:N])
    return dz, dw


def _qp_multipliers(G: FloatArray, r: FloatArray, lam: FloatArray) -> FloatArray | None:
    """The multipliers ``μ ≥ 0`` of the step's QP from its dual, or None if that fails.

    With ``G = J H⁻¹ Jᵀ`` and ``r = c − J H⁻¹ g`` (``g`` the model's gradient, which carries
    the current multipliers ``λ``), the QP ``min ½ δᵀHδ + gᵀδ`` s.t. ``c + J δ ≤ 0`` has the
    dual ``min_{μ ≥ 0} ½ (μ − λ)ᵀ G (μ − λ) − (μ − λ)ᵀ r``, a non-negative least-squares
    problem in ``Lᵀ μ`` for ``G = L Lᵀ`` (near-parallel rows, such as neighbouring check points
    on one contact, make ``G`` nearly singular; NNLS then picks a subset).
    """
    M = G.shape[0]
    ridge = 1e-10 * max(float(np.trace(G)) / M, 1e-300)
    try:
        L = np.linalg.cholesky(G + ridge * np.eye(M))
    except np.linalg.LinAlgError:
        return None
    b = solve_triangular(L, r + G @ lam, lower=True)
    try:
        mu, _ = nnls(L.T, b, maxiter=10 * M)
    except (RuntimeError, ValueError):  # no convergence; non-finite data
        return None
    return mu if np.all(np.isfinite(mu)) else None


def _total_violation(P: _Problem, v: _Values) -> float:
    """``Σ max(c, 0)`` over every constraint (the initial state's excepted)."""
    return sum(float(np.sum(np.maximum(_enforced(kind, getattr(v, kind)), 0.0))) for kind in P.kinds)


def _newton_model(
    P: _Problem,
    z: FloatArray,
    w: FloatArray,
    values: _Values,
    mult: _Multipliers,
    extra: tuple[FloatArray, FloatArray] | None = None,
    penalty: float = _NEWTON_PENALTY,
    live: np.ndarray | None = None,
) -> tuple[_Derivatives, tuple[FloatArray, FloatArray] | None, float]:
    """The Newton steps' quadratic model, its minimisers for its gradient and ``extra`` (:func:`_responses`),
    its penalty.

    The whole curvature of the clearance and of ``−σmin`` (:func:`_derivatives` with
    ``exact``), with the penalties at ``penalty`` times the outer loop's (at first
    :data:`_NEWTON_PENALTY`; the caller passes on the factor that worked last). A penalty term
    ``ρ (c + Jδ)²/2`` pulls every violated row towards equality, also the many that the QP
    leaves inactive, and bends the step away from the QP's: an obstacle moved into the path
    violates dozens of check points, of which the QP keeps a few. Where the model's backward
    pass is not positive definite (more often the lower the penalties), its penalties are
    raised a hundredfold at a time, to at most :data:`_NEWTON_PENALTY_MAX` times the outer
    loop's, which adds ``ρ JᵀJ`` across the active set (but also scales the indefinite
    ``ρ c ∇²c`` where ``c ≠ 0``, so it does not always help). If none is positive definite,
    the Gauss–Newton model of the augmented-Lagrangian iterations (with which the steps
    converge only linearly).
    """
    while True:
        model = dataclasses.replace(mult, rho={kind: penalty * rho for kind, rho in mult.rho.items()})
        der = _derivatives(P, z, w, values, model, exact=True)
        solved = _responses(P, der, extra, live)
        if solved is not None:
            return der, solved, penalty
        if penalty >= _NEWTON_PENALTY_MAX:
            break
        penalty *= 100.0
    der = _derivatives(P, z, w, values, mult)
    return der, _responses(P, der, extra, live), _NEWTON_PENALTY


def _second_order_correction(
    P: _Problem,
    rows: _Rows,
    lam: FloatArray,
    G: FloatArray,
    dz: FloatArray,
    dw: FloatArray,
    trial: _Values,
    wide: bool = False,
    position: np.ndarray | None = None,
) -> tuple[FloatArray, FloatArray] | None:
    """The second-order correction of a Newton step whose trial point is ``trial`` (see the caller).

    ``G = J H⁻¹ Jᵀ`` and the responses ``dz, dw`` (columns ``1:`` are ``−H⁻¹ Jᵀ``) are the
    step's; the correction uses the rows the QP keeps active (``lam > 0``), and with ``wide``
    also those the trial point violates, in least squares since neighbouring rows of one
    contact are nearly parallel. ``None`` without such rows (with ``wide``: without rows
    beyond the QP's). Row ``i``'s response is column ``1 + position[i]`` (default ``1 + i``).
    """
    c_trial = np.empty(rows.c.size)
    for i, (kind, first, index) in enumerate(rows.blocks):
        last = rows.blocks[i + 1][1] if i + 1 < len(rows.blocks) else rows.c.size
        c_trial[first:last] = np.atleast_1d(np.asarray(getattr(trial, kind), dtype=np.float64)[index])
    chosen = lam > 0.0
    if wide:
        broken = (c_trial > 0.0) & ~chosen
        if not np.any(broken):
            return None  # the same rows as without ``wide``
        chosen |= broken
    active = np.flatnonzero(chosen)
    if active.size == 0:
        return None
    if not np.all(np.isfinite(c_trial[active])):
        return None
    y = np.linalg.lstsq(G[np.ix_(active, active)], c_trial[active], rcond=1e-10)[0]
    cols = (active if position is None else position[active]) + 1
    return dz[:, :, cols] @ y, dw[:, :, cols] @ y


def _newton_steps(
    P: _Problem,
    z: FloatArray,
    w: FloatArray,
    values: _Values,
    mult: _Multipliers,
    steps: int,
    accept: float,
) -> tuple[tuple[FloatArray, FloatArray, _Values] | None, int, bool]:
    """Newton (SQP) steps on the KKT conditions, from the point of an outer iteration.

    Each step solves the quadratic program of the model of :func:`_newton_model` (Hessian ``H``,
    gradient ``g``, which carries the current multipliers ``λ``) with the linearised
    constraints ``c + J δ ≤ 0`` of the augmented Lagrangian's active set (violated or carrying
    a multiplier), the others left out:

    - ``H⁻¹`` applied to ``g`` and to every row of ``J`` is the model's own backward pass, with
      the rows as more linear terms (more columns of the same solves), and one forward sweep
      (:func:`_lq_responses`), which gives the small dense ``G = J H⁻¹ Jᵀ``;
    - the multipliers ``μ ≥ 0`` come from the dual, a non-negative least-squares problem
      (:func:`_qp_multipliers`), and the step is ``δ = −H⁻¹ (g + Jᵀ (μ − λ))``.

    The model is the augmented Lagrangian's, so it is not quite the SQP subproblem away from
    the solution: its penalty terms ``ρ (c + Jδ)²/2`` also pull the rows the QP leaves
    inactive towards equality, and its curvature weights are ``λ + ρc``, not ``λ``. Both
    vanish as ``c → 0`` on the active set and the released multipliers die out, so the steps
    still converge fast once the active set is right, where the multiplier updates of the
    outer loop converge linearly (about halving the violation each time).

    A step is accepted on the ℓ1 merit ``J + π Σ max(c, 0)`` (``π`` twice the largest
    multiplier; simple decrease). A full step that is rejected gets a second-order correction
    (:func:`_second_order_correction`: the curvature of the active constraints along the step,
    which the linearisation misses, can raise the merit even next to the solution, the Maratos
    effect), and if that is rejected, one that also corrects every row the trial point
    violates (the QP keeps few of many near-parallel rows of a long contact, and the others'
    curvature can break them: a 3-D container held at ``r_min`` past an added obstacle took
    31 iterations without it and 20 with it while the model had the outer loop's penalties;
    with :data:`_NEWTON_PENALTY` and the 2e-3 settling, 23 either way); if both are rejected,
    the step is halved up to three times. The multipliers become ``λ + α (μ − λ)`` for the
    accepted fraction ``α``. The augmented-Lagrangian loop that follows still decides
    convergence. Above
    ``_NEWTON_MAX_ROWS`` active rows the steps are not tried (``G`` is dense).

    Stops after ``steps`` models, or after a full step that leaves the violation below
    ``accept`` and is shorter than ``_NEWTON_SETTLED`` (relative), or than ``_NEWTON_SUPERLINEAR``
    after a full step ten times as long (settled: the point is stationary to that step).
    Returns the new point, or ``None`` when no step was accepted (``mult`` is then untouched,
    else updated in place), the number of models built (the work done, counted as iterations,
    accepted or not) and whether it settled.
    """
    N, nz = P.N, P.nz
    taken = 0
    passes = 0
    settled = False
    previous = math.inf  # the relative length of the last full step
    penalty = _NEWTON_PENALTY  # the model's, as a fraction of the outer loop's (what worked last)
    for _ in range(steps):
        rows = _active_rows(P, z, w, values, mult)
        M = rows.c.size
        if M == 0 or M > _NEWTON_MAX_ROWS:
            break
        passes += 1
        # The rows as columns by decreasing stage, so that each step of the backward pass carries
        # only those of its stage and later (a row's column is zero before it is reached).
        order, position, live = _column_order(P, rows)
        _, solved, penalty = _newton_model(P, z, w, values, mult, _row_terms(P, rows, order), penalty, live)
        if solved is None:
            break
        dz, dw = solved  # columns 1: in ``order``
        # J δ for every column: each row's gradient at its stage, in z and (before t1) in w.
        Sm = np.matmul(rows.a[:, None, :nz], dz[rows.stage])[:, 0]
        inner = rows.stage < N
        Sm[inner] += np.matmul(rows.a[inner, None, nz:], dw[rows.stage[inner]])[:, 0]
        G = -Sm[:, 1:][:, position]
        G = 0.5 * (G + G.T)  # J H⁻¹ Jᵀ
        lam_new = _qp_multipliers(G, rows.c + Sm[:, 0], rows.lam)
        if lam_new is None:
            break
        nu = lam_new - rows.lam
        step_z = dz[:, :, 0] + dz[:, :, 1:] @ nu[order]
        step_w = dw[:, :, 0] + dw[:, :, 1:] @ nu[order]
        pi = 2.0 * max(1.0, float(np.max(lam_new)))
        phi = values.cost + pi * _total_violation(P, values)
        exact_pairs = mult.obstacle > 0  # pairs evaluated exactly (not by the far bound)
        for kind, _, index in rows.blocks:
            if kind == "obstacle":
                exact_pairs[index] = True
        accepted = False
        alpha = 1.0
        for attempt in range(4):
            z_t = z + alpha * step_z
            w_t = w + alpha * step_w
            v_t = _values(P, z_t, w_t, values.obstacle_l, exact_pairs)
            if v_t.oriented and v_t.cost + pi * _total_violation(P, v_t) < phi:
                accepted = True
                break
            if attempt == 0:
                # Second-order correction (Nocedal & Wright §18.3): the full step rejected, the
                # active rows' curvature is corrected by the least-norm step that zeroes their
                # values at the trial point, J_A δ_c = −c_A(y + δ), δ_c = −H⁻¹J_Aᵀ G_AA⁻¹ c_A(y + δ).
                # If it is rejected too, once more with every row the trial point violates (the
                # QP keeps few of many near-parallel rows of one contact, and curvature the
                # linearisation misses can break the others by more than the step moved them).
                for wide in (False, True):
                    correction = _second_order_correction(P, rows, lam_new, G, dz, dw, v_t, wide, position)
                    if correction is not None:
                        z_c, w_c = z_t + correction[0], w_t + correction[1]
                        v_c = _values(P, z_c, w_c, v_t.obstacle_l, exact_pairs)
                        if v_c.oriented and v_c.cost + pi * _total_violation(P, v_c) < phi:
                            z_t, w_t, v_t = z_c, w_c, v_c
                            accepted = True
                            break
                if accepted:
                    break
            alpha *= 0.5
        if not accepted:
            break
        taken += 1
        _set_multipliers(mult, rows, rows.lam + alpha * nu)
        z, w, values = z_t, w_t, v_t
        size = float(np.max(np.abs(alpha * step_w), initial=0.0)) / (1.0 + float(np.max(np.abs(w))))
        small = size <= _NEWTON_SETTLED or (
            size <= _NEWTON_SUPERLINEAR[0] and size <= _NEWTON_SUPERLINEAR[1] * previous
        )
        previous = size if alpha == 1.0 else math.inf
        if alpha == 1.0 and small and max(values.violations(P).values(), default=0.0) <= accept:
            settled = True
            break
    if taken == 0:
        return None, passes, False
    return (z, w, values), passes, settled


# --------------------------------------------------------------------------- the policy


@dataclass(frozen=True)
class FeedbackPolicy:
    """The affine feedback ``w = w_k + K_k (z − z̄(t))`` of the constrained method (MATH §6).

    ``z = (q, vec X)``, ``w = (u, vec U)``. Zero-order hold on the grid: on
    ``[t_k, t_{k+1})`` the gains ``K_k`` and the feedforward ``w_k`` apply around the exact
    nominal intra-step state ``z̄(t) = 𝒜_d(t − t_k) z_k + ℬ_d(t − t_k) w_k``, so on the nominal
    the control is exactly ``w_k``. Before ``t0`` the first step applies; from ``t1`` on the
    law regulates to the terminal state ``z_N`` with the last gains and the feedforward that
    holds ``z_N`` still (least squares of ``𝒜 z_N + ℬ w = 0``; zero for ``A = 0``). The
    controls are saturated to ``‖u‖ ≤ μ``, ``‖U‖_F ≤ ν``.

    Attributes
    ----------
    t : ndarray, shape (N + 1,)
    z : ndarray, shape (N + 1, n + n²)
    w : ndarray, shape (N, m + m n)
    K : ndarray, shape (N, m + m n, n + n²)
    """

    t: FloatArray
    z: FloatArray
    w: FloatArray
    K: FloatArray
    A: FloatArray
    B: FloatArray
    mu: float = math.inf
    nu: float = math.inf
    w_hold: FloatArray | None = None

    @property
    def n(self) -> int:
        return int(self.A.shape[0])

    @property
    def m(self) -> int:
        return int(self.B.shape[1])

    def nominal(self, t: float) -> tuple[FloatArray, FloatArray]:
        """The nominal ``(z̄(t), w̄(t))`` under zero-order hold (the terminal state after ``t1``)."""
        N = self.K.shape[0]
        if t >= self.t[-1]:
            hold = self.w_hold if self.w_hold is not None else np.zeros(self.w.shape[1])
            return self.z[-1], hold
        h = (self.t[-1] - self.t[0]) / N
        # The tolerance keeps a time on the grid (up to rounding) on its own step.
        k = int(min(max(math.floor((t - self.t[0]) / h + 1e-9), 0), N - 1))
        s = max(t - self.t[k], 0.0)
        if s == 0.0:
            return self.z[k], self.w[k]
        if not np.any(self.A):
            A_s, B_s = np.eye(self.n), s * self.B
        else:
            A_s, B_s = discretize(self.A, self.B, s)
        q, X = from_vector(self.z[k], self.n)
        u, U = from_vector(self.w[k], self.m, self.n)
        return to_vector(A_s @ q + B_s @ u, A_s @ X + B_s @ U), self.w[k]

    def control_vector(self, t: float, z: FloatArray) -> FloatArray:
        """``w`` at time ``t`` from state ``z = (q, vec X)``, saturated."""
        N = self.K.shape[0]
        h = (self.t[-1] - self.t[0]) / N
        # The tolerance keeps a time on the grid (up to rounding) on its own step.
        k = int(min(max(math.floor((t - self.t[0]) / h + 1e-9), 0), N - 1))
        z_ref, w_ref = self.nominal(t)
        w = w_ref + self.K[k] @ (z - z_ref)
        u, U = from_vector(w, self.m, self.n)
        u, U = _saturate(u, self.mu), _saturate(U, self.nu)
        return to_vector(u, U)

    def control(self, t: float, q: FloatArray, X: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(u, U)``, shapes ``(m,)`` and ``(m, n)`` (the :class:`~.results.Policy` protocol)."""
        w = self.control_vector(
            t, to_vector(np.asarray(q, dtype=np.float64), np.asarray(X, dtype=np.float64))
        )
        return from_vector(w, self.m, self.n)


def _saturate(v: FloatArray, bound: float) -> FloatArray:
    norm = float(np.linalg.norm(v))
    if math.isfinite(bound) and norm > bound:
        return np.asarray(v * (bound / norm))
    return v


# --------------------------------------------------------------------------- warm start


def _warm_controls(P: _Problem, previous: SolveResult) -> FloatArray:
    """Controls on the new grid: the previous policy rolled out from the new initial state."""
    policy: Policy = previous.policy
    if isinstance(policy, FeedbackPolicy):
        fast = _warm_controls_affine(P, policy)
        if fast is not None:
            return fast
    w = np.empty((P.N, P.nw))
    z = P.z0.copy()
    for k in range(P.N):
        if isinstance(policy, FeedbackPolicy):
            wk = policy.control_vector(float(P.t[k]), z)
        else:
            q, X = from_vector(z, P.n)
            u, U = policy.control(float(P.t[k]), q, X)
            wk = to_vector(np.asarray(u, dtype=np.float64), np.asarray(U, dtype=np.float64))
        w[k] = wk
        z = P.Az @ z + P.Bz @ wk
    return w


def _warm_controls_affine(P: _Problem, policy: FeedbackPolicy) -> FloatArray | None:
    """:func:`_warm_controls` for a :class:`FeedbackPolicy` whose law is affine on the new grid.

    When every new grid time falls on one of the policy's, up to rounding (a replan shifted by
    whole steps, or after its end), ``control_vector`` before saturation is
    ``w_k = c_k + K_k z_k`` with tables known in advance, so the closed loop is
    ``z_{k+1} = F_k z_k + g_k``: one small product a step instead of the law's bookkeeping.
    ``None`` (the caller steps the law) when a new time falls inside a step, or when a control
    comes out saturated (then the law is not affine).
    """
    t_old = policy.t
    N_old = policy.K.shape[0]
    h_old = (t_old[-1] - t_old[0]) / N_old
    t_new = P.t[: P.N]
    after = t_new >= t_old[-1]
    k = np.clip(np.floor((t_new - t_old[0]) / h_old + 1e-9).astype(int), 0, N_old - 1)
    # Within rounding of a grid time the intra-step nominal is the grid point's (to ~1e-12 h |ż|).
    on_grid = np.maximum(t_new - t_old[k], 0.0) <= 1e-12 * h_old
    if not np.all(on_grid | after):
        return None
    hold = policy.w_hold if policy.w_hold is not None else np.zeros(policy.w.shape[1])
    z_ref = np.where(after[:, None], policy.z[-1], policy.z[k])
    w_ref = np.where(after[:, None], hold, policy.w[k])
    K = policy.K[k]
    c = w_ref - np.einsum("kij,kj->ki", K, z_ref)
    F = P.Az + P.Bz @ K
    z = affine_sweep(F[:-1], c[:-1] @ P.Bz.T, P.z0)
    w: FloatArray = c + np.einsum("kij,kj->ki", K, z)
    m = P.m
    if (math.isfinite(policy.mu) and float(np.linalg.norm(w[:, :m], axis=1).max()) > policy.mu) or (
        math.isfinite(policy.nu) and float(np.linalg.norm(w[:, m:], axis=1).max()) > policy.nu
    ):
        return None
    return w


def _nearest(source_t: FloatArray, target_t: FloatArray) -> np.ndarray:
    """For each target time the index of the nearest source time (``source_t`` in any order)."""
    order = np.argsort(source_t, kind="stable")
    ordered = source_t[order]
    idx = np.clip(np.searchsorted(ordered, target_t), 1, max(ordered.size - 1, 1))
    left = np.clip(idx - 1, 0, ordered.size - 1)
    right = np.clip(idx, 0, ordered.size - 1)
    choose_right = np.abs(ordered[right] - target_t) < np.abs(ordered[left] - target_t)
    return np.asarray(order[np.where(choose_right, right, left)])


def _warm_multipliers(P: _Problem, previous: SolveResult, options: ConstrainedOptions) -> _Multipliers | None:
    """The previous multipliers mapped by time (obstacles by name), rescaled to the new spacing."""
    data = previous.details.get("multipliers")
    if not isinstance(data, dict) or "check_times" not in data:
        return None
    mult = _Multipliers.zeros(P, options.penalty_initial)
    old_t = np.asarray(data["check_times"])
    # The previous refinement's points (where constraints peaked between the regular ones) carry over.
    extra_t = old_t[int(data.get("base_points", old_t.size)) :]
    position = (extra_t - P.t[0]) / P.h
    steps = np.floor(position).astype(int)
    fractions = position - steps
    inside = (steps >= 0) & (steps < P.N) & (fractions > 1e-9) & (fractions < 1.0 - 1e-9)
    if np.any(inside):
        _add_points(P, mult, steps[inside], fractions[inside])
    old_step_t = np.asarray(data["step_times"])
    spacing_old = float(data["check_spacing"])
    spacing_new = P.h / P.S
    ratio = spacing_new / spacing_old
    ic = _nearest(old_t, P.check_t)
    ik = _nearest(old_step_t, P.t[:-1])
    if "obstacle" in P.kinds and "obstacle" in data:
        mult.obstacle[...] = ratio * _per_obstacle(P, data, np.asarray(data["obstacle"]), ic)
    for kind in ("size_max", "size_min"):
        if kind in P.kinds and kind in data:
            getattr(mult, kind)[...] = ratio * np.asarray(data[kind])[ic]
    for kind in ("control_u", "control_U"):
        if kind in P.kinds and kind in data:
            getattr(mult, kind)[...] = (P.h / float(data["step"])) * np.asarray(data[kind])[ik]
    for kind in ("target_center", "target_configuration"):
        if kind in P.kinds and kind in data:
            setattr(mult, kind, np.asarray(float(data[kind])))
    old_rho = data.get("penalties", {})
    for kind in P.kinds:
        if kind in old_rho:
            mult.rho[kind] = float(min(max(old_rho[kind], options.penalty_initial), options.warm_penalty_max))
    return mult


def _warm_directions(P: _Problem, previous: SolveResult) -> FloatArray | None:
    """Starting directions for the clearances: the previous solve's, mapped by time and name.

    ``(points, n_obstacles, n)``, zero (no start: :func:`.constraints.signed_distance_batch`
    then searches as without one) for an obstacle the previous solve did not have; ``None``
    without obstacles or when the previous result carries no directions.
    """
    data = previous.details.get("multipliers")
    if not P.nb or not isinstance(data, dict) or "obstacle_directions" not in data:
        return None
    old = np.asarray(data["obstacle_directions"], dtype=np.float64)
    old_t = np.asarray(data["check_times"])
    if old.shape != (old_t.size, len(data.get("obstacle_names", ())), P.n):
        return None
    return _per_obstacle(P, data, old, _nearest(old_t, P.check_t))


def _per_obstacle(P: _Problem, data: dict[str, Any], old: FloatArray, ic: np.ndarray) -> FloatArray:
    """``old (old points, old obstacles, ...)`` at the check points ``ic`` of it, obstacles by name.

    ``(points, n_obstacles, ...)``, zero for an obstacle the previous solve did not have.
    """
    old_names = list(data.get("obstacle_names", ()))
    out = np.zeros((P.points, P.nb, *old.shape[2:]))
    for b, obstacle in enumerate(P.scenario.obstacles):
        if obstacle.name in old_names:
            out[:, b] = old[ic, old_names.index(obstacle.name)]
    return out


# --------------------------------------------------------------------------- the solver


def solve_constrained(
    scenario: Scenario,
    *,
    warm_start: SolveResult | None = None,
    initial_controls: tuple[FloatArray, FloatArray] | None = None,
    **options: Any,
) -> SolveResult:
    """Problem 1 with (3)–(6) enforced: AL-iLQR on the exact discrete problem (MATH §5b, §6).

    Parameters
    ----------
    scenario : Scenario
        Needs a target. Its obstacle weights ``γ_b`` are not used (``γ_b = 0``); its
        integrator is ignored (the method is the exact zero-order-hold problem).
    warm_start : SolveResult, optional
        A previous result (of either method), possibly on another grid (later start, other
        number of steps) and for other obstacles: its policy is rolled out from the new
        initial state for the initial controls; a constrained result also hands over its
        multipliers (mapped by time, rescaled to the new point spacing, obstacles matched by
        name, new ones at zero), its penalties (capped at ``warm_penalty_max``) and the check
        points its refinement added, as long as they fit the new problem (see
        ``warm_multiplier_violation``); otherwise the solve starts from the controls alone.
    initial_controls : (u, U), optional
        Initial controls, shapes ``(N, m)`` and ``(N, m, n)`` (ignored with ``warm_start``).
        The default is the unconstrained optimum (one exact DP step from zero controls).
    **options
        Fields of :class:`ConstrainedOptions`.

    Returns
    -------
    SolveResult
        ``method="constrained"``, ``integrator="zoh"``, the nominal trajectory, the
        :class:`FeedbackPolicy`, the certificate, ``cost`` = ``J_h`` of the scenario (its
        ``γ_b`` included, so methods compare), ``value_at_t0=None``. ``details`` holds
        ``"objective"`` (``J_h`` with ``γ_b = 0``, what is minimised), ``"multipliers"``,
        ``"penalties"``, ``"gains"`` ``(N, m + mn, n + n²)``, ``"value_gradient"`` ``(N + 1, n + n²)``,
        ``"value_hessian"`` ``(N + 1, n + n², n + n²)``, ``"max_violation_solver"`` (the
        tightened violations per kind at the check points), ``"outer_iterations"``,
        ``"warm_started"``, ``"warm_multipliers"`` (``"kept"``; ``"kept, Newton first"`` when
        the contacts came free; ``"kept, shallow contact"`` for a shallow new contact;
        ``"dropped"`` when they did not fit;
        ``"none"`` when the warm start had none or ``warm_multipliers=False``; ``"not used"``),
        ``"substeps"``, ``"margin"``, ``"target_enforced"``, ``"extra_check_points"``,
        ``"history"`` (one entry per outer iteration, with its violation and complementarity),
        ``"nudge"`` (``"none"``, ``"chosen side"`` or ``"other side"``: whether a cold start's
        initial guess was nudged off an obstacle, and to which side, see Notes),
        ``"warm_multipliers_abandoned_after"`` / ``"warm_start_abandoned_after"`` /
        ``"other_side_after"`` (iterations of an attempt given up for the next one),
        ``"time_limit_reached"`` (the solve stopped by ``time_limit``, unconverged; with
        ``"attempts"`` and ``"returned_attempt"`` when an earlier attempt's point is returned) and, when the
        target set could not be met and the plan without it is returned, ``"first_attempt"``.
        ``"multipliers"`` maps each constraint kind of :data:`KINDS` present to its
        multipliers (``obstacle`` ``(points, n_obstacles)``, ``size_max``/``size_min``
        ``(points,)``, ``control_u``/``control_U`` ``(N,)``, targets scalars), with
        ``"check_times"`` ``(points,)``, ``"step_times"``, ``"obstacle_names"``,
        ``"base_points"``, ``"penalties"`` and ``"obstacle_directions"`` ``(points,
        n_obstacles, n)`` (the unit directions ``l`` of the clearances at the check points,
        where a warm start's exact ``sd`` starts).

    Notes
    -----
    When the target set cannot be met together with (3)–(6), the solve is repeated with the
    target only in the cost; if that plan meets (3)–(6) it is returned (not certified, since
    the target is missed) and the message says the target set was not reachable. If that fails
    too and the cold start had been nudged to one side of an obstacle, the solve starts once
    more from the unconstrained optimum nudged to the other side (a side can be a dead end:
    ``constrained_3d.yaml`` with a ball added beside the path stalls on the chosen side, with
    the container held at ``r_min``, and is certified on the other).

    Raises
    ------
    ScenarioError
        For a scenario without a target or an unknown option.
    """
    valid = {f for f in ConstrainedOptions.__dataclass_fields__}
    unknown = sorted(set(options) - valid)
    if unknown:
        raise ScenarioError(
            f"constrained method: unknown option {unknown[0]!r} (expected one of {sorted(valid)})"
        )
    opts = ConstrainedOptions(**options)
    if opts.substeps < 1:
        raise ScenarioError(f"constrained method: substeps must be >= 1, got {opts.substeps}")
    if opts.newton_steps < 0:
        raise ScenarioError(f"constrained method: newton_steps must be >= 0, got {opts.newton_steps}")
    for name in ("complementarity_tolerance", "warm_multiplier_violation", "newton_violation"):
        if not getattr(opts, name) >= 0.0:
            raise ScenarioError(f"constrained method: {name} must be >= 0, got {getattr(opts, name)}")
    if opts.obstacle_hessian not in ("gauss-newton", "exact"):
        raise ScenarioError(
            "constrained method: obstacle_hessian must be 'gauss-newton' or 'exact', "
            f"got {opts.obstacle_hessian!r}"
        )
    if opts.blas_threads is not None and not (
        isinstance(opts.blas_threads, int)
        and not isinstance(opts.blas_threads, bool)
        and opts.blas_threads >= 1
    ):
        raise ScenarioError(
            f"constrained method: blas_threads must be an integer >= 1 or None, got {opts.blas_threads!r}"
        )
    if opts.time_limit is not None and not (
        isinstance(opts.time_limit, numbers.Real)
        and not isinstance(opts.time_limit, bool)
        and opts.time_limit > 0.0
    ):
        raise ScenarioError(
            f"constrained method: time_limit must be a number of seconds > 0 or None, got {opts.time_limit!r}"
        )
    scenario.require_target()
    clock = _Clock(math.inf if opts.time_limit is None else time.perf_counter() + float(opts.time_limit))
    with limited_threads(opts.blas_threads):
        result = _solve_with_fallbacks(scenario, opts, warm_start, initial_controls, clock)
    if clock.hit:
        result = _out_of_time_result(result, clock.attempts, opts)
    result.details["time_limit_reached"] = clock.hit
    return result


@dataclass
class _Clock:
    """A solve's deadline (``time.perf_counter()``), whether it stopped the solve, and its attempts."""

    deadline: float
    hit: bool = False
    attempts: list[SolveResult] = field(default_factory=list)

    def expired(self) -> bool:
        """Whether the time is up (the caller then stops, so it is recorded as a stop)."""
        if time.perf_counter() >= self.deadline:
            self.hit = True
        return self.hit


def _out_of_time_result(
    result: SolveResult, attempts: list[SolveResult], opts: ConstrainedOptions
) -> SolveResult:
    """The result of a solve the time limit stopped.

    ``result`` unless it is not certified and one of the ``attempts`` made breaks (3)–(6) less
    (the last attempt may have barely started when the time ran out); then that attempt, with the
    iterations and time of all of them and the keys of the attempts given up, and the message
    says which attempt it is.
    """

    def rank(r: SolveResult) -> tuple[bool, float, bool]:
        c = r.certificate
        return (not c.certified, worst_violation(c), not c.reached_target)

    note = f"time limit of {opts.time_limit:g} s reached"
    best = min(attempts, key=rank, default=result)
    if not result.certificate.certified and rank(best) < rank(result):
        number = attempts.index(best) + 1
        details = dict(best.details)
        for key in ("warm_multipliers_abandoned_after", "warm_start_abandoned_after", "other_side_after"):
            if key in result.details:
                details[key] = result.details[key]
        details["attempts"] = len(attempts)
        details["returned_attempt"] = number
        result = dataclasses.replace(
            best,
            iterations=sum(r.iterations for r in attempts),
            solve_time_s=sum(r.solve_time_s for r in attempts),
            details=details,
        )
        note += f" (the point of attempt {number} of {len(attempts)}, which breaks (3)-(6) least)"
    return dataclasses.replace(result, message=f"{result.message}; {note}")


def _solve_with_fallbacks(
    scenario: Scenario,
    opts: ConstrainedOptions,
    warm_start: SolveResult | None,
    initial_controls: tuple[FloatArray, FloatArray] | None,
    clock: _Clock | None = None,
) -> SolveResult:
    """:func:`solve_constrained` after its checks: the attempts its Notes describe, in order.

    No attempt starts once ``clock`` has expired (the caller then picks among ``clock.attempts``).
    """
    clock = clock or _Clock(math.inf)
    if warm_start is not None:
        # A warm start with the multipliers that does not settle within a modest budget is abandoned.
        result = _solve(scenario, opts, warm_start, None, opts.warm_iterations, clock=clock)
        if (
            not (result.converged or result.certificate.certified)
            and result.details["warm_multipliers"] in _KEPT
        ):
            if clock.expired():
                return result
            # The multipliers did not fit after all: again from the warm start's controls alone.
            again = _solve(
                scenario,
                dataclasses.replace(opts, warm_multipliers=False),
                warm_start,
                None,
                clock=clock,
            )
            result = _combined(again, result, "warm_multipliers_abandoned_after")
        if not (result.converged or result.certificate.certified):
            if clock.expired():
                return result
            result = _combined(
                _solve(scenario, opts, None, initial_controls, clock=clock),
                result,
                "warm_start_abandoned_after",
            )
    else:
        result = _solve(scenario, opts, None, initial_controls, clock=clock)
    if result.converged or result.certificate.certified or not opts.enforce_target:
        return result
    if clock.expired():
        return result
    # Not met with the target set as a constraint: the target may be unreachable under (3)–(6).
    # Solve again with the target only in the cost; if that meets (3)–(6), return that safe plan
    # and say that the target set is what could not be met.
    safe = _solve(scenario, dataclasses.replace(opts, enforce_target=False), None, None, clock=clock)
    if not safe.converged:
        failed = _with_work_of(result, safe)
        if result.details["nudge"] != "chosen side":
            return failed
        if clock.expired():
            return failed
        # Stalled on the side the tie-break chose, with and without the target set (as when the
        # container cannot squeeze past on that side within r_min): the other side, from the start.
        other = _solve(scenario, opts, None, initial_controls, other_side=True, clock=clock)
        if other.converged or other.certificate.certified:
            return _combined(other, failed, "other_side_after")
        return _with_work_of(failed, other)
    worst = max(result.details["max_violation_solver"].items(), key=lambda kv: kv[1], default=("", 0.0))
    details = dict(safe.details)
    details["target_enforced"] = False
    details["first_attempt"] = {
        "iterations": result.iterations,
        "max_violation_solver": result.details["max_violation_solver"],
        "message": result.message,
    }
    if safe.certificate.reached_target:
        message = (
            f"{safe.message} (with the target set in the cost only: as a constraint, {worst[0]} "
            f"stalled at {worst[1]:.3g})"
        )
    else:
        message = (
            f"target set not reachable under (3)-(6) (with it as a constraint, {worst[0]} stayed at "
            f"{worst[1]:.3g}); plan without it: {safe.message}"
        )
    return dataclasses.replace(_with_work_of(safe, result), message=message, details=details)


def _with_work_of(result: SolveResult, other: SolveResult) -> SolveResult:
    """``result``, with the iterations and time of the ``other`` attempt added in."""
    return dataclasses.replace(
        result,
        iterations=result.iterations + other.iterations,
        solve_time_s=result.solve_time_s + other.solve_time_s,
    )


def _combined(result: SolveResult, abandoned: SolveResult, key: str) -> SolveResult:
    """``result``, with the iterations and time of the ``abandoned`` attempt before it added in."""
    details = dict(result.details)
    details[key] = abandoned.iterations
    for earlier in ("warm_multipliers_abandoned_after", "warm_start_abandoned_after"):
        if earlier in abandoned.details and earlier != key:
            details[earlier] = abandoned.details[earlier]
    return dataclasses.replace(_with_work_of(result, abandoned), details=details)


def _solve(
    scenario: Scenario,
    opts: ConstrainedOptions,
    warm_start: SolveResult | None,
    initial_controls: tuple[FloatArray, FloatArray] | None,
    kept_multiplier_budget: int | None = None,
    other_side: bool = False,
    clock: _Clock | None = None,
) -> SolveResult:
    """One AL-iLQR solve with fixed options (see :func:`solve_constrained`).

    ``kept_multiplier_budget`` caps the iterations when a warm start's multipliers are taken over;
    ``other_side`` nudges a cold start's initial guess to the other side (:func:`_break_symmetry`);
    no iteration starts once ``clock`` has expired (the point reached is returned); the result is
    appended to ``clock.attempts``.
    """
    clock = clock or _Clock(math.inf)
    start = time.perf_counter()
    P = _problem(scenario, opts)
    tol = opts.tolerance
    # Accepted tightened violation: the original constraints then hold with 0.1 × margin to spare
    # at every check point.
    accept = max(0.9 * P.margin, 0.5 * tol)

    mult: _Multipliers | None = None
    nudge = "none"
    if warm_start is not None:
        w = _warm_controls(P, warm_start)
        mult = _warm_multipliers(P, warm_start, opts) if opts.warm_multipliers else None
    elif initial_controls is not None:
        u0 = np.asarray(initial_controls[0], dtype=np.float64).reshape(P.N, P.m)
        U0 = np.asarray(initial_controls[1], dtype=np.float64).reshape(P.N, P.m, P.n)
        w = to_vector(u0, U0)
    else:
        unconstrained = _unconstrained_controls(P)
        w = _break_symmetry(P, unconstrained, other_side)
        if w is not unconstrained:
            nudge = "other side" if other_side else "chosen side"
    warm_multipliers = "not used" if warm_start is None else "kept" if mult is not None else "none"
    if mult is None:
        mult = _Multipliers.zeros(P, opts.penalty_initial)
    z = _simulate(P, w)
    # A warm start's clearances start from the previous solve's directions (its path is near).
    l0 = None if warm_start is None else _warm_directions(P, warm_start)
    values = _values(P, z, w, l0, mult.obstacle > 0)
    newton_first = False
    if warm_multipliers == "kept" and not _multipliers_fit(P, values, mult, opts.warm_multiplier_violation):
        # The active set has changed; see ConstrainedOptions.warm_multiplier_violation.
        if _contacts_released(P, values, opts):
            warm_multipliers = "kept, Newton first"
            newton_first = True
        elif _shallow_contact(P, values):
            warm_multipliers = "kept, shallow contact"
        else:
            warm_multipliers = "dropped"
            mult = _Multipliers.zeros(P, opts.penalty_initial)
            # An obstacle moved or added onto the previous path is a left/right tie as in a cold start.
            w = _break_symmetry(P, w)
            z = _simulate(P, w)
            values = _values(P, z, w, None, None)
    limit = opts.max_iterations
    if warm_multipliers in _KEPT and kept_multiplier_budget is not None:
        limit = min(limit, kept_multiplier_budget)
    merit = _merit(P, values, mult)

    iterations = 0
    outer = 0
    reg = 0.0
    converged = False
    history: list[dict[str, float]] = []
    last_model: tuple[_Derivatives, float] | None = None  # the last inner model that was definite
    viol = values.violations(P)
    inner_ok = False
    # Penalties grow where an outer iteration did not cut the violation to a quarter; a Newton-first
    # warm start is measured against its starting violation.
    previous_viol: dict[str, float] = dict(viol) if newton_first else {}
    refinements = 0
    # The certificate of the converged point, when it was needed to decide on a refinement (and
    # the time it took, which ``solve_time_s`` leaves out, as it leaves out the final one).
    checked: tuple[FloatArray, FloatArray, Certificate] | None = None
    certify_time = 0.0
    no_model = False
    newton_settled = False
    timed_out = False
    while outer < opts.max_outer and iterations < limit and not no_model and not timed_out:
        outer += 1
        # ---- inner loop: iLQR on the augmented Lagrangian with fixed multipliers
        inner_ok = False
        max_v = max(viol.values(), default=0.0)
        # Loose inner solves while far from feasible (as ALTRO's intermediate tolerances).
        if max_v > 1e3 * tol:
            inner_tol = max(opts.inner_tolerance, 1e-4)
        elif max_v > 10 * tol:
            inner_tol = max(opts.inner_tolerance, 1e-6)
        else:
            inner_tol = opts.inner_tolerance
        inner_start = iterations
        if newton_first:
            inner_ok = True  # the warm start's point is a KKT point of the nearby problem: Newton at once
        elif newton_settled:
            # The last Newton step was full and negligible: stationary with these multipliers, as
            # an inner loop would find in one backward pass.
            newton_settled = False
            inner_ok = True
        while iterations < limit and not inner_ok:
            if clock.expired():
                timed_out = True
                break
            if iterations - inner_start >= opts.max_inner:
                inner_ok = True  # slow progress with these multipliers: update them instead
                break
            der = _derivatives(P, z, w, values, mult)
            move = _model_step(P, der, reg, z, w)
            while move is None and reg < _REG_LIMIT * (1.0 + _hessian_scale(der)):
                reg = max(1e-8, 10 * reg)
                move = _model_step(P, der, reg, z, w)
            if move is None:
                no_model = True  # not positive definite at any regularisation (NaN in the data)
                break
            iterations += 1
            last_model = (der, reg)
            # The closed loop is linear in the step (linear dynamics, δz_0 = 0): one full step serves all.
            z_full, w_full, dV1, dV2 = move
            expected = -(dV1 + dV2)
            if expected <= inner_tol * (1.0 + abs(merit)):
                inner_ok = True
                break
            accepted = False
            step = 1.0
            dz_full, dw_full = z_full - z, w_full - w
            for _ in range(12):
                z_new, w_new = (z_full, w_full) if step == 1.0 else (z + step * dz_full, w + step * dw_full)
                values_new = _values(P, z_new, w_new, values.obstacle_l, mult.obstacle > 0)
                merit_new = _merit(P, values_new, mult)
                predicted = -(step * dV1 + step * step * dV2)
                if values_new.oriented and merit_new <= merit - 1e-4 * predicted:
                    accepted = True
                    break
                step *= 0.5
            if accepted and step == 1.0 and merit - merit_new > 1.5 * expected:
                # A full step that gained much more than the model predicted: the model's curvature
                # is too high along it (Gauss–Newton terms of constraints the step leaves behind), so
                # double the step while the merit keeps falling, up to 8 (exact to extend along the
                # line, the dynamics being linear).
                while step < 8.0:
                    z_try = z + 2.0 * (z_new - z)
                    w_try = w + 2.0 * (w_new - w)
                    values_try = _values(P, z_try, w_try, values_new.obstacle_l, mult.obstacle > 0)
                    merit_try = _merit(P, values_try, mult)
                    if not (values_try.oriented and merit_try < merit_new):
                        break
                    z_new, w_new, values_new, merit_new, step = (
                        z_try,
                        w_try,
                        values_try,
                        merit_try,
                        2.0 * step,
                    )
            if accepted:
                z, w, values = z_new, w_new, values_new
                improvement = merit - merit_new
                merit = merit_new
                reg = reg / 10.0 if reg > 1e-10 else 0.0
                if improvement <= inner_tol * (1.0 + abs(merit)):
                    inner_ok = True
                    break
                if step >= 1.0 and opts.newton_steps and _newton_ready(P, values, opts, accept):
                    inner_ok = True  # near enough: the Newton steps finish faster than the inner loop
                    break
            else:
                if reg >= 1e-2 * _hessian_scale(der):
                    inner_ok = True  # no further progress possible with these multipliers
                    break
                reg = max(1e-6 * _hessian_scale(der), 100 * reg)
        viol = values.violations(P)
        max_v = max(viol.values(), default=0.0)
        history.append(
            {"outer": float(outer), "iterations": float(iterations), "merit": merit, "violation": max_v}
        )
        gap = _complementarity_gap(P, values, mult)
        history[-1]["complementarity"] = gap
        settled = gap <= opts.complementarity_tolerance * (1.0 + abs(values.cost))
        if max_v <= accept and inner_ok and inner_tol <= opts.inner_tolerance and settled:
            if refinements < opts.max_refinements:
                if opts.certify_result:
                    # The certificate judges the path between the check points (MATH §6): where
                    # it holds, no peak between them needs a check point, and the search is skipped.
                    tic = time.perf_counter()
                    checked = (z, w, _certificate(scenario, _trajectory(P, z, w), opts))
                    certify_time += time.perf_counter() - tic
                if checked is None or not checked[2].certified:
                    new_steps, new_fractions = _refinement_points(P, z, w, values)
                    keep = new_fractions > 0  # never the fixed initial state
                    if np.any(keep):
                        refinements += 1
                        _add_points(P, mult, new_steps[keep], new_fractions[keep])
                        values = _values(P, z, w, None, mult.obstacle > 0)
                        merit = _merit(P, values, mult)
                        viol = values.violations(P)
                        previous_viol = {}
                        continue
            converged = True
            break
        # ---- outer update: Newton steps once nearly feasible, else first-order multipliers
        # Grow the penalty only where the violation did not fall enough (Nocedal & Wright, Alg. 17.4):
        # after Newton steps, that is where the inner loop drifted back away from their point (the
        # augmented Lagrangian not yet convex there), which a larger penalty stops.
        grow = [
            kind
            for kind in P.kinds
            if viol[kind] > accept and viol[kind] > 0.25 * previous_viol.get(kind, math.inf)
        ]
        if iterations < limit and outer < opts.max_outer and clock.expired():  # else it ends anyway
            timed_out = True
            break
        budget = min(opts.newton_steps, limit - iterations)
        first, newton_first = newton_first, False
        if budget > 0 and inner_ok and (first or max_v <= opts.newton_violation):
            point, passes, newton_settled = _newton_steps(P, z, w, values, mult, budget, accept)
            iterations += passes
            if passes:
                history[-1]["newton_passes"] = float(passes)
            if point is not None:
                for kind in grow:
                    mult.rho[kind] = min(opts.penalty_max, mult.rho[kind] * opts.penalty_scaling)
                z, w, values = point
                viol = values.violations(P)
                previous_viol = viol
                merit = _merit(P, values, mult)
                continue
            if first:
                continue  # no Newton step taken: the inner loop runs, with the warm multipliers
        _update_multipliers(P, values, mult)
        for kind in grow:
            mult.rho[kind] = min(opts.penalty_max, mult.rho[kind] * opts.penalty_scaling)
        previous_viol = viol
        if all(mult.rho[k] >= opts.penalty_max for k in P.kinds if viol[k] > accept) and max_v > accept:
            stalled = len(history) >= 8 and history[-1]["violation"] >= 0.1 * history[-8]["violation"]
            if stalled:
                break
        merit = _merit(P, values, mult)

    # Final gains: the backward pass at the final trajectory and multipliers, with the active
    # constraints' penalties at their cap, so that the feedback holds them (the Newton steps leave
    # the penalties low, where the first-order updates would have raised them).
    stiff = dataclasses.replace(
        mult, rho={kind: max(rho, opts.penalty_max) for kind, rho in mult.rho.items()}
    )
    der = _derivatives(P, z, w, values, stiff)
    final_bw = (_band_gains(P, der) if P.band is not None else _backward(P, der, 0.0)) or _backward(
        P, der, max(reg, 1e-8)
    )
    if final_bw is None and last_model is not None:
        final_bw = _backward(P, *last_model)  # the gains of the last inner model
    if final_bw is None:  # no model at all: open-loop gains, and the result says it did not converge
        final_bw = _Backward(
            K=np.zeros((P.N, P.nw, P.nz)),
            d=np.zeros((P.N, P.nw)),
            Vz=np.zeros((P.N + 1, P.nz)),
            Vzz=np.zeros((P.N + 1, P.nz, P.nz)),
            dV1=0.0,
            dV2=0.0,
        )
        converged = False
    elapsed = time.perf_counter() - start - certify_time
    own = checked[2] if checked is not None and checked[0] is z and checked[1] is w else None
    result = _result(
        P,
        opts,
        z,
        w,
        values,
        mult,
        final_bw,
        converged,
        iterations,
        outer,
        history,
        elapsed,
        warm_start,
        own,
    )
    result.details["warm_multipliers"] = warm_multipliers
    result.details["nudge"] = nudge
    clock.attempts.append(result)
    return result


def _newton_ready(P: _Problem, values: _Values, opts: ConstrainedOptions, accept: float) -> bool:
    """Whether the inner loop may hand over to the Newton steps before it has converged.

    After a full step (the quadratic model holds), with some constraint violated by more than
    ``accept`` (so that the contact is in the steps' active set, and the point is not taken for
    converged) but by no more than ``newton_violation``: the steps then reach the KKT point in a
    few passes, where the inner loop would first converge to the minimiser of the augmented
    Lagrangian for the current multipliers, which is not the solution.
    """
    return accept < max(values.violations(P).values(), default=0.0) <= opts.newton_violation


def _hessian_scale(der: _Derivatives) -> float:
    return float(np.max(np.abs(der.lww[:, np.arange(der.lww.shape[1]), np.arange(der.lww.shape[1])])))


def _break_symmetry(P: _Problem, w: FloatArray, other_side: bool = False) -> FloatArray:
    """Nudge an initial guess that runs into an obstacle sideways by about 1 % of the length scale.

    Of the two sides, the nudge goes to the one where the nudged path penetrates the obstacles
    less in total (away from a second obstacle beside the first); with one obstacle, or if that
    is a tie, away from
    the obstacle of the deepest penetration (to the side the path is already off to), and to a
    fixed side when the path runs exactly through its centre.

    An obstacle centred on the unconstrained path is a tie (pass left or right); the clearance
    gradient is then symmetric and the solver would squash the container instead of choosing a
    side. A small lateral bump of the path (orthogonal to the overall displacement, the same
    every time) breaks the tie; the first iLQR step removes it wherever no constraint is active.

    ``other_side``: the nudge to the side the rule does not choose (the second cold attempt of
    :func:`solve_constrained`, after the chosen side stalled).
    """
    if not P.nb:
        return w
    z = _simulate(P, w)
    values = _values(P, z, w, None)
    if float(np.max(values.obstacle[1:], initial=-np.inf)) <= 0.0:
        return w
    n, m = P.n, P.m
    move = P.q_T - P.scenario.q0
    scale = max(float(np.linalg.norm(move)), float(np.sqrt(np.max(np.linalg.eigvalsh(P.Q_b)))))
    axis = np.eye(n)[int(np.argmin(np.abs(move)))]
    side = axis - (axis @ move) / max(float(move @ move), 1e-300) * move
    side /= max(float(np.linalg.norm(side)), 1e-300)
    # Away from the obstacle at the deepest penetration (the side it is already off to).
    c, b = np.unravel_index(int(np.argmax(values.obstacle[1:])), values.obstacle[1:].shape)
    if float(side @ (values.qc[c + 1] - P.q_b[c + 1, b])) < 0.0:
        side = -side
    # A velocity +v then −v gives a bump of height v T / 2 at mid-horizon; reach it through B.
    T = P.t[-1] - P.t[0]
    velocity = 0.02 * scale / T * side
    u_side = np.linalg.lstsq(P.scenario.B, velocity, rcond=None)[0]
    sign = np.where(np.arange(P.N) < P.N // 2, 1.0, -1.0)
    bump = np.zeros_like(w)
    bump[:, :m] = sign[:, None] * u_side[None, :]
    if P.nb > 1:
        # Of the two sides, the one with less total penetration (away from the other obstacles when
        # the path runs through the middle of one); the rule above decides a tie.
        totals = []
        for candidate in (w + bump, w - bump):
            v = _values(P, _simulate(P, candidate), candidate, values.obstacle_l)
            totals.append(float(np.sum(np.maximum(v.obstacle[1:], 0.0))))
        if totals[1] < totals[0] - 1e-9 * (1.0 + totals[0]):
            bump = -bump
    return w - bump if other_side else w + bump


def _unconstrained_controls(P: _Problem) -> FloatArray:
    """The optimum without constraints: one exact Newton (DP) step from zero controls (MATH §5b)."""
    bare = dataclasses.replace(P, kinds=())
    w = np.zeros((P.N, P.nw))
    z = _simulate(P, w)
    mult = _Multipliers.zeros(bare, 1.0)
    der = _derivatives(bare, z, w, None, mult)
    bw = _backward(bare, der, 0.0)
    assert bw is not None  # the stage Hessians are h α I + ... ≻ 0
    return _rollout(bare, z, w, bw)[1]


def _state_constraint_values(
    P: _Problem, q: FloatArray, X: FloatArray, t: FloatArray, l0: FloatArray | None = None
) -> FloatArray:
    """Tightened values of (4)–(6) at states ``q (K, n)``, ``X (K, n, n)`` at times ``t``: ``(K, nb + 2)``.

    ``l0 (K, nb, n)``: starting directions of the signed distances (those of a nearby point).
    """
    n, nb = P.n, P.nb
    K = q.shape[0]
    out = np.full((K, nb + 2), -np.inf)
    Q = outer_products(X)
    if nb:
        q_b = np.stack([ob.center_at(t, P.scenario.t0) for ob in P.scenario.obstacles], axis=1)
        sd, _ = signed_distance_batch(
            (q[:, None, :] - q_b).reshape(-1, n),
            np.repeat(Q, nb, axis=0),
            np.tile(P.Q_b, (K, 1, 1)),
            None if l0 is None else l0.reshape(-1, n),
        )
        out[:, :nb] = P.delta + P.margin - sd.reshape(K, nb)
    if "size_max" in P.kinds or "size_min" in P.kinds:
        lam = _eigenvalues(P, Q)
        if "size_max" in P.kinds:
            out[:, nb] = (lam[:, -1] - P.r_max**2) / (2 * P.r_max) + P.margin
        if "size_min" in P.kinds:
            out[:, nb + 1] = P.r_min - np.sqrt(np.maximum(lam[:, 0], 0.0)) + P.margin
    return out


def _refinement_points(
    P: _Problem, z: FloatArray, w: FloatArray, values: _Values, fine: int = 4, window: float = 0.05
) -> tuple[np.ndarray, FloatArray]:
    """Where (4)–(6) peak between the check points: ``(steps, fractions)`` of new check points.

    On every step near an active state constraint the exact intra-step path is sampled
    ``fine`` times finer than the check points; at each interior local maximum of a
    constraint a parabola through it and its neighbours locates the peak, which is
    evaluated exactly and kept when its tightened violation exceeds ``0.9 margin``.
    """
    N, S, n = P.N, P.S, P.n
    kinds_here = [k for k in ("obstacle", "size_max", "size_min") if k in P.kinds]
    if not kinds_here:
        return np.zeros(0, dtype=int), np.zeros(0)
    base = np.full((P.C, P.nb + 2), -np.inf)
    if P.nb:
        base[:, : P.nb] = values.obstacle[: P.C]
    if "size_max" in P.kinds:
        base[:, P.nb] = values.size_max[: P.C]
    if "size_min" in P.kinds:
        base[:, P.nb + 1] = values.size_min[: P.C]
    per_step = np.concatenate([base[: N * S].reshape(N, S, -1), base[S : N * S + 1 : S][:, None]], axis=1)
    near = np.flatnonzero(np.max(per_step, axis=(1, 2)) > -window)
    if near.size == 0:
        return np.zeros(0, dtype=int), np.zeros(0)
    F = S * fine
    fractions = np.arange(F + 1) / F
    A_f, B_f, _ = _intra_step_maps(P, fractions)
    q, X = from_vector(z, n)
    u, U = from_vector(w, P.m, n)
    qf = np.einsum("fab,kb->kfa", A_f, q[near]) + np.einsum("fab,kb->kfa", B_f, u[near])
    Xf = apply(A_f, X[near]) + apply(B_f, U[near])
    tf = P.t[near][:, None] + P.h * fractions[None, :]
    # Each fine point starts its signed distances from the maximisers of the check point before it.
    check = np.minimum(near[:, None] * S + np.arange(F + 1)[None, :] // fine, P.C - 1)
    l0 = values.obstacle_l[check.ravel()] if P.nb else None
    cf = _state_constraint_values(P, qf.reshape(-1, n), Xf.reshape(-1, n, n), tf.ravel(), l0).reshape(
        near.size, F + 1, -1
    )
    left, mid, right = cf[:, :-2], cf[:, 1:-1], cf[:, 2:]
    peak = (mid >= left) & (mid >= right) & (mid > -window) & np.isfinite(mid)
    ks, idx, _ = np.nonzero(peak)
    if ks.size == 0:
        return np.zeros(0, dtype=int), np.zeros(0)
    curvature = left[peak] - 2 * mid[peak] + right[peak]
    shift = np.where(
        curvature < 0, 0.5 * (left[peak] - right[peak]) / np.where(curvature < 0, curvature, -1.0), 0.0
    )
    frac = (idx + 1 + np.clip(shift, -1.0, 1.0)) / F
    steps = near[ks]
    # A peak at a check point is enforced already; one next to it (between fine points) is not.
    off_grid = np.abs(frac * S - np.round(frac * S)) > 1e-6
    frac, steps = frac[off_grid], steps[off_grid]
    if steps.size == 0:
        return np.zeros(0, dtype=int), np.zeros(0)
    frac, unique = np.unique(np.round(steps + frac, 12), return_index=True)
    steps = steps[unique]
    frac = frac - steps
    A_e, B_e, _ = _intra_step_maps(P, frac)
    qe = np.einsum("eab,eb->ea", A_e, q[steps]) + np.einsum("eab,eb->ea", B_e, u[steps])
    Xe = np.einsum("eab,ebc->eac", A_e, X[steps]) + np.einsum("eab,ebc->eac", B_e, U[steps])
    l0e = values.obstacle_l[np.minimum(steps * S + np.floor(frac * S).astype(int), P.C - 1)] if P.nb else None
    ce = _state_constraint_values(P, qe, Xe, P.t[steps] + P.h * frac, l0e)
    keep = np.max(ce, axis=1) > 0.9 * P.margin
    return steps[keep], frac[keep]


def _add_points(P: _Problem, mult: _Multipliers, steps: np.ndarray, fractions: FloatArray) -> None:
    """Append check points (in place), with zero multipliers."""
    A_e, B_e, T_e = _intra_step_maps(P, fractions)
    t_e = P.t[steps] + P.h * fractions
    P.extra_k = np.concatenate([P.extra_k, steps])
    P.extra_s = np.concatenate([P.extra_s, fractions])
    P.extra_A = np.concatenate([P.extra_A, A_e])
    P.extra_B = np.concatenate([P.extra_B, B_e])
    P.extra_T = np.concatenate([P.extra_T, T_e])
    P.check_t = np.concatenate([P.check_t, t_e])
    if P.nb:
        q_b = np.stack([ob.center_at(t_e, P.scenario.t0) for ob in P.scenario.obstacles], axis=1)
    else:
        q_b = np.zeros((t_e.size, 0, P.n))
    P.q_b = np.concatenate([P.q_b, q_b])
    E = steps.size
    mult.obstacle = np.concatenate([mult.obstacle, np.zeros((E, P.nb))])
    mult.size_max = np.concatenate([mult.size_max, np.zeros(E)])
    mult.size_min = np.concatenate([mult.size_min, np.zeros(E)])


def _multipliers_fit(P: _Problem, v: _Values, mult: _Multipliers, slack: float) -> bool:
    """The multipliers' constraints are still active along ``v`` (to ``slack`` on average), none violated."""
    if max(v.violations(P).values(), default=0.0) > slack:
        return False
    weight = sum(float(np.sum(_enforced(kind, getattr(mult, kind)))) for kind in P.kinds)
    return weight <= 0.0 or _complementarity_gap(P, v, mult) <= slack * weight


#: ``details["warm_multipliers"]`` of the warm starts that took the previous multipliers over.
_KEPT = ("kept", "kept, Newton first", "kept, shallow contact")


#: A new contact is shallow when no constraint is violated by more than this fraction of the
#: container's smallest semi-axis along the warm start (see :func:`_shallow_contact`).
_SHALLOW = 0.25


def _shallow_contact(P: _Problem, v: _Values) -> bool:
    """Whether a warm start's violation is a new contact that moves the plan by little.

    An obstacle moved a little into the path (as between two replans of a moving obstacle):
    the old contacts still hold, and so do their multipliers, and the solve converges faster
    with them than from the controls alone. A deep one (an obstacle added onto the path) may
    change the way round and the contacts with it, and the kept multipliers then hold the
    path to the old ones (35 iterations against 11 for a small obstacle dropped onto the
    paper path): those start from the controls alone.
    """
    largest = max(v.violations(P).values(), default=0.0)
    width = float(np.min(v.sigma[1:, 0], initial=np.inf))
    return 0.0 < largest <= _SHALLOW * width


def _contacts_released(P: _Problem, v: _Values, opts: ConstrainedOptions) -> bool:
    """Whether a warm start whose multipliers do not fit violates nothing: its contacts came free.

    That is an obstacle that held the previous plan and moved away from it: the old multipliers
    sit on constraints gone inactive, and the previous point is a KKT point of a nearby problem,
    from which the Newton steps start (they release the multipliers the new problem does not
    need). With a violated constraint (an obstacle added, or moved into the path) the solver has
    a new contact to find, whose side may have to be chosen as in a cold start: not this case.
    """
    largest = max(v.violations(P).values(), default=0.0)
    return opts.newton_steps > 0 and largest <= opts.warm_multiplier_violation


def _complementarity_gap(P: _Problem, v: _Values, mult: _Multipliers) -> float:
    """``Σ λ_i max(−c_i, 0)`` over all constraints: the multipliers' weight on inactive ones."""
    total = 0.0
    for kind in P.kinds:
        lam, c = _enforced(kind, getattr(mult, kind)), _enforced(kind, getattr(v, kind))
        total += float(np.sum(lam * np.maximum(-c, 0.0)))
    return total


def _update_multipliers(P: _Problem, v: _Values, mult: _Multipliers) -> None:
    for kind in P.kinds:
        rho = mult.rho[kind]
        lam = getattr(mult, kind)
        c = getattr(v, kind)
        if kind in _STATE_KINDS:
            new = np.maximum(0.0, lam + rho * c)
            new[0] = 0.0
            setattr(mult, kind, new)
        else:
            setattr(mult, kind, np.maximum(0.0, lam + rho * np.asarray(c)))


def _hold_controls(P: _Problem, z_N: FloatArray) -> FloatArray:
    """``w`` with ``𝒜 z_N + ℬ w = 0`` in least squares (holds the terminal state; zero for ``A = 0``)."""
    sc = P.scenario
    if not np.any(sc.A):
        return np.zeros(P.nw)
    q, X = from_vector(z_N, P.n)
    pinv = np.linalg.pinv(sc.B)
    return to_vector(-pinv @ sc.A @ q, -pinv @ sc.A @ X)


def _result(
    P: _Problem,
    opts: ConstrainedOptions,
    z: FloatArray,
    w: FloatArray,
    values: _Values,
    mult: _Multipliers,
    bw: _Backward,
    converged: bool,
    iterations: int,
    outer: int,
    history: list[dict[str, float]],
    elapsed: float,
    warm_start: SolveResult | None,
    certificate: Certificate | None = None,
) -> SolveResult:
    """The :class:`~.results.SolveResult` of the point ``(z, w)``; ``certificate`` is its own if given."""
    sc = P.scenario
    trajectory = _trajectory(P, z, w)
    policy = FeedbackPolicy(
        t=P.t.copy(),
        z=z.copy(),
        w=w.copy(),
        K=bw.K.copy(),
        A=sc.A.copy(),
        B=sc.B.copy(),
        mu=P.mu,
        nu=P.nu,
        w_hold=_hold_controls(P, z[-1]),
    )
    if certificate is None:
        certificate = _certificate(sc, trajectory, opts)
    viol = values.violations(P)
    multipliers: dict[str, Any] = {
        "check_times": P.check_t.copy(),
        "check_spacing": P.h / P.S,
        "base_points": P.C,
        "step_times": P.t[:-1].copy(),
        "step": P.h,
        "obstacle_names": tuple(ob.name for ob in sc.obstacles),
        "penalties": dict(mult.rho),
        "obstacle_directions": values.obstacle_l.copy(),
    }
    for kind in P.kinds:
        value = getattr(mult, kind)
        multipliers[kind] = float(value) if np.ndim(value) == 0 else np.array(value)
    newton = int(sum(h.get("newton_passes", 0.0) for h in history))
    counts = f"{iterations} iterations ({newton} of them Newton passes; {outer} outer)"
    if converged and certificate.certified:
        message = f"certified: AL-iLQR converged in {counts}"
    else:
        worst = max(viol, key=lambda k: viol[k]) if viol else ""
        reasons = "; ".join(certificate.failures[:3])
        head = "not certified" if not certificate.certified else "certified"
        status = (
            "converged"
            if converged
            else f"did not converge (largest violation: {worst} {viol.get(worst, 0):.3g})"
        )
        message = f"{head}: AL-iLQR {status} after {counts}"
        if reasons:
            message += f"; {reasons}"
    details: dict[str, Any] = {
        "objective": values.cost,
        "multipliers": multipliers,
        "penalties": dict(mult.rho),
        "gains": bw.K.copy(),
        "value_gradient": bw.Vz.copy(),
        "value_hessian": bw.Vzz.copy(),
        "max_violation_solver": viol,
        "outer_iterations": outer,
        "warm_started": warm_start is not None,
        "substeps": P.S,
        "margin": P.margin,
        "target_enforced": P.enforce_target,
        "extra_check_points": P.E,
        "history": history,
    }
    return SolveResult(
        method="constrained",
        integrator="zoh",
        trajectory=trajectory,
        policy=policy,
        certificate=certificate,
        cost=sampled_cost(sc, trajectory),
        value_at_t0=None,
        converged=converged,
        iterations=iterations,
        solve_time_s=elapsed,
        message=message,
        details=details,
    )


def _trajectory(P: _Problem, z: FloatArray, w: FloatArray) -> Trajectory:
    """The point ``(z, w)`` as a :class:`~.results.Trajectory` (copies)."""
    q, X = from_vector(z, P.n)
    u, U = from_vector(w, P.m, P.n)
    return Trajectory(t=P.t.copy(), q=q.copy(), X=X.copy(), u=u.copy(), U=U.copy())


def _certificate(scenario: Scenario, trajectory: Trajectory, opts: ConstrainedOptions) -> Certificate:
    if opts.certify_result:
        return certify(scenario, trajectory, tolerance=opts.tolerance, substeps=opts.substeps)
    return unchecked_certificate(scenario, trajectory, "certify_result=False")
