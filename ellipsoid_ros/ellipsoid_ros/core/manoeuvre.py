"""The planner's manoeuvre logic, without ROS: what to plan, when to replan, what to command.

The planner node is an adapter around :class:`Manoeuvre`. The node feeds it
targets, obstacle sets, measured states and clock ticks; the manoeuvre answers
with plan requests (a :class:`~ellipsoid_ros.core.scenario.Scenario` to solve,
built from the current state) and with the controls and setpoint of each tick.
Solving happens elsewhere (a worker thread in the node), so this class never
blocks and never calls a solver; it is not thread-safe, the node holds a lock.

Semantics (ARCHITECTURE, planner):

- A target that arrives or changes starts a manoeuvre from the current state to
  it, over ``horizon`` seconds: the final time is ``t_final = t + horizon``.
- An obstacle set that changes (beyond ``geometry_tolerance``, compared with the
  set of the last plan, so slow drift adds up) replans from the current state
  with the same final time. Obstacle replans are at most one per
  ``replan_period``; changes in between are coalesced into the next one.
- Between ticks the container state is propagated exactly (zero-order hold,
  :func:`~ellipsoid_ros.core.dynamics.discretize`) with the controls held from
  the last tick, and renewed at the plan's grid points on the way
  (``grid_substeps``), unless a measured state is given (feedback).
- After ``t_final`` the manoeuvre holds: the target when the container reached
  the target set ``M`` (MATH §3) or the plan in force does, otherwise the state
  it ended in.
- A replan that does not certify (:func:`judge_uncertified`) keeps the plan in
  force when the rest of that plan still meets (3)–(6) for the replan's
  obstacles and bounds; otherwise the planner flies the one of the two that
  breaks them less, and says so at level ``ERROR``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from enum import StrEnum

import numpy as np

from .dynamics import discretize, step_exact
from .ellipsoid import configuration_from_shape
from .results import Certificate, SolveResult, Trajectory, worst_violation
from .scenario import Obstacle, Scenario, Target
from .validation import FloatArray

#: Obstacles keyed by ``(ns, id)``, as the ``obstacles`` topic keys its markers.
ObstacleKey = tuple[str, int]


class Phase(StrEnum):
    """What the manoeuvre is doing."""

    #: No target yet: the container stays where it is.
    IDLE = "idle"
    #: A target is set but no plan has been accepted yet (first solve running or failed).
    PLANNING = "planning"
    #: Following the plan's feedback law towards ``t_final``.
    MOVING = "moving"
    #: After ``t_final``: holding the target (or the final state).
    HOLDING = "holding"


@dataclass(frozen=True)
class PlanRequest:
    """A problem to solve: Problem 1 from the state at ``t_start`` to the target at ``t_final``.

    Attributes
    ----------
    id : int
        Increasing request number.
    reasons : tuple of str
        Why (``"target"``, ``"obstacles"``), coalesced.
    scenario : Scenario
        The problem, with ``t0 = t_start``, ``t1 = t_final``, the current state as
        initial state, the current target and obstacles.
    t_start, t_final : float
        Manoeuvre times (the scenario's time axis).
    target_version : int
        Which target the request was built for.
    obstacles : mapping of key to Obstacle
        The obstacle snapshot of the request.
    """

    id: int
    reasons: tuple[str, ...]
    scenario: Scenario
    t_start: float
    t_final: float
    target_version: int
    obstacles: Mapping[ObstacleKey, Obstacle]


@dataclass(frozen=True)
class Plan:
    """An accepted solution and the request it answers."""

    request: PlanRequest
    result: SolveResult


@dataclass(frozen=True)
class Command:
    """What one tick commands.

    Attributes
    ----------
    t : float
        Manoeuvre time of the tick.
    phase : Phase
    q : ndarray, shape (n,)
        The container state used at this tick (propagated or measured).
    X : ndarray, shape (n, n)
    u : ndarray, shape (m,)
        Controls held until the next tick.
    U : ndarray, shape (m, n)
    setpoint_q : ndarray, shape (n,)
        The setpoint: the state predicted ``lookahead`` seconds ahead with the held
        controls (equal to ``q`` for a zero lookahead or while holding).
    setpoint_X : ndarray, shape (n, n)
    plan_id : int
        The request id of the plan in force, or -1.
    """

    t: float
    phase: Phase
    q: FloatArray
    X: FloatArray
    u: FloatArray
    U: FloatArray
    setpoint_q: FloatArray
    setpoint_X: FloatArray
    plan_id: int


@dataclass
class ManoeuvreOptions:
    """Tunables of :class:`Manoeuvre` (the planner's parameters of the same names).

    Attributes
    ----------
    horizon : float
        Seconds from a new target to its final time.
    step : float
        Grid step ``h`` of the plans; a replan over a shorter remaining time uses
        fewer steps of the same length (at least ``min_steps``).
    replan_period : float
        Least time between obstacle-triggered replans (coalescing).
    geometry_tolerance : float
        Obstacle or target changes below this (centre norm, configuration
        Frobenius norm) are not changes.
    min_remaining : float
        No replan when less than this remains before ``t_final``.
    min_steps : int
    grid_substeps : bool
        Between two ticks, also apply the feedback law at the plan's grid points
        (the plan's own zero-order hold), so the propagated container follows the
        plan's closed loop whatever the tick rate; otherwise the controls of a tick
        are held until the next tick.
    """

    horizon: float
    step: float
    replan_period: float = 0.5
    geometry_tolerance: float = 1e-6
    min_remaining: float = 0.05
    min_steps: int = 5
    grid_substeps: bool = True


@dataclass
class _Stats:
    replans_requested: int = 0
    replans_accepted: int = 0
    replans_failed: int = 0
    replans_discarded: int = 0
    last_failure: str = ""
    reasons: dict[str, int] = field(default_factory=dict)


class Manoeuvre:
    """The manoeuvre state machine of the planner (see the module docstring).

    Parameters
    ----------
    base : Scenario
        Dynamics, constraints, weights, initial state, method and integrator; its
        target (if any) starts the manoeuvre at ``base.t0``; its obstacles are
        *not* used (the planner takes obstacles from the topic).
    options : ManoeuvreOptions
    start_with_target : bool
        Whether the scenario's target starts the manoeuvre at once.
    """

    def __init__(self, base: Scenario, options: ManoeuvreOptions, *, start_with_target: bool = True) -> None:
        if not options.horizon > 0.0 or not math.isfinite(options.horizon):
            raise ValueError(f"horizon: expected a finite number > 0, got {options.horizon}")
        if not options.step > 0.0 or not math.isfinite(options.step):
            raise ValueError(f"step: expected a finite number > 0, got {options.step}")
        self.base = base
        self.options = options
        self.t = base.t0
        self.q = base.q0.copy()
        self.X = base.X0.copy()
        self.u = np.zeros(base.m)
        self.U = np.zeros((base.m, base.n))
        self.target: Target | None = None
        self.target_version = 0
        self.t_final: float | None = None
        self.obstacles: dict[ObstacleKey, Obstacle] = {}
        self._obstacles_t = base.t0
        self.plan: Plan | None = None
        self.stats = _Stats()
        self._pending: set[str] = set()
        self._planned_obstacles: dict[ObstacleKey, Obstacle] = {}
        self._last_obstacle_request_t = -math.inf
        self._parameters_retry_t = -math.inf  # a failed parameter replan is retried from then on
        self._problem_version = 0  # set_problem calls, so a failure does not delay a newer change
        self._requested_problem_version = 0
        self._next_id = 0
        self._in_flight: PlanRequest | None = None
        self._hold: tuple[FloatArray, FloatArray] | None = None
        #: The state at ``t_final``, before the hold (``None`` until then).
        self.terminal_state: tuple[FloatArray, FloatArray] | None = None
        self._terminal_in_target = False
        self._discretized: dict[float, tuple[FloatArray, FloatArray]] = {}
        self._controls_cell: tuple[int, int] | None = None
        #: The id of the last plan whose feedback law was applied before ``t_final``.
        self._flown_plan_id = -1
        if start_with_target and base.target is not None:
            self.set_target(base.target, base.t0)

    # ------------------------------------------------------------------ inputs

    @property
    def phase(self) -> Phase:
        if self._hold is not None:
            return Phase.HOLDING
        if self.target is None:
            return Phase.IDLE
        if self.plan is None:
            return Phase.PLANNING
        return Phase.MOVING

    @property
    def hold_state(self) -> tuple[FloatArray, FloatArray] | None:
        """The held ``(q, X)`` after the final time, else ``None``."""
        return self._hold

    def set_target(self, target: Target, t: float) -> bool:
        """A target arrived at time ``t``; returns whether it is a change (and starts a manoeuvre)."""
        if self.target is not None and _same_target(self.target, target, self.options.geometry_tolerance):
            return False
        self.target = target
        self.target_version += 1
        self.t_final = t + self.options.horizon
        self._hold = None
        self._pending.add("target")
        return True

    def set_obstacles(self, obstacles: Mapping[ObstacleKey, Obstacle], t: float | None = None) -> bool:
        """Replace the obstacle set; returns whether it differs from the last plan's set.

        ``t`` is the manoeuvre time at which the centres hold (default: the current
        time); a plan requested later moves each obstacle on by its velocity.
        """
        self.obstacles = dict(obstacles)
        self._obstacles_t = self.t if t is None else float(t)
        changed = not same_obstacles(self._planned_obstacles, self.obstacles, self.options.geometry_tolerance)
        if changed:
            self._pending.add("obstacles")
        else:
            self._pending.discard("obstacles")
        return changed

    def set_problem(self, base: Scenario) -> None:
        """New dynamics, weights, constraints or method (a parameter change): replan at once."""
        self.base = base
        self._discretized.clear()
        self._parameters_retry_t = -math.inf
        self._problem_version += 1
        if self.target is not None and self._hold is None:
            self._pending.add("parameters")

    def _obstacles_at(self, t: float) -> dict[ObstacleKey, Obstacle]:
        """The obstacles with their centres at time ``t`` (``q_b + (t − t_set)·v``; ARCHITECTURE)."""
        dt = t - self._obstacles_t
        return {
            key: replace(ob, center=ob.center + dt * ob.velocity) if ob.moving and dt != 0.0 else ob
            for key, ob in self.obstacles.items()
        }

    @property
    def pending(self) -> frozenset[str]:
        """Reasons for a replan that has not been requested yet."""
        return frozenset(self._pending)

    @property
    def solving(self) -> bool:
        return self._in_flight is not None

    def seconds_until_request(self, t: float) -> float | None:
        """When :meth:`next_request` would give a request: 0 now, a delay, or ``None`` (nothing pending)."""
        if not self._pending or self._in_flight is not None or self.target is None:
            return None
        if self.t_final is None or self.t_final - t < self.options.min_remaining:
            return None
        if "target" in self._pending:
            return 0.0
        waits = []
        if "parameters" in self._pending:
            waits.append(max(0.0, self._parameters_retry_t - t))
        if "obstacles" in self._pending:
            waits.append(max(0.0, self._last_obstacle_request_t + self.options.replan_period - t))
        return min(waits, default=0.0)

    def next_request(self, t: float) -> PlanRequest | None:
        """The problem to solve now, if a replan is due at time ``t`` (state: the current one).

        Marks the request as in flight: the caller must answer it with :meth:`accept`
        or :meth:`fail`. Pending reasons that cannot lead to a plan (no target,
        too little time left) are dropped.
        """
        if self._pending and (
            self.target is None or self.t_final is None or self.t_final - t < self.options.min_remaining
        ):
            self._pending.clear()
            return None
        wait = self.seconds_until_request(t)
        if wait is None or wait > 0.0:
            return None
        assert self.target is not None and self.t_final is not None
        remaining = self.t_final - t
        steps = max(self.options.min_steps, math.ceil(remaining / self.options.step - 1e-9))
        scenario = self.base.replace(
            t0=float(t),
            t1=float(self.t_final),
            steps=int(steps),
            q0=self.q.copy(),
            X0=self.X.copy(),
            target=self.target,
            obstacles=tuple(self._obstacles_at(t).values()),
        )
        reasons = tuple(sorted(self._pending))
        request = PlanRequest(
            id=self._next_id,
            reasons=reasons,
            scenario=scenario,
            t_start=float(t),
            t_final=float(self.t_final),
            target_version=self.target_version,
            obstacles=dict(self.obstacles),
        )
        self._next_id += 1
        self._pending.clear()
        self._planned_obstacles = dict(self.obstacles)
        if "obstacles" in reasons:
            self._last_obstacle_request_t = t
        self._in_flight = request
        self._requested_problem_version = self._problem_version
        self.stats.replans_requested += 1
        for reason in reasons:
            self.stats.reasons[reason] = self.stats.reasons.get(reason, 0) + 1
        return request

    def accept(self, request: PlanRequest, result: SolveResult) -> bool:
        """Swap in the solution of ``request``; returns whether it was taken.

        A solution for a target that has since been replaced is discarded (its
        replan is already pending).
        """
        self._finish(request)
        if request.target_version != self.target_version:
            self.stats.replans_discarded += 1
            return False
        self.plan = Plan(request=request, result=result)
        self.stats.replans_accepted += 1
        return True

    def fail(self, request: PlanRequest, message: str) -> None:
        """The solve of ``request`` failed: keep the last good plan, remember why.

        It is retried at the replan rate (``replan_period`` after the failed request): for an
        obstacle change while the obstacles still differ from the plan in force's, for a
        parameter change until a plan for the new parameters is taken (or they change again).
        """
        self._finish(request)
        self.stats.replans_failed += 1
        self.stats.last_failure = message
        # The failed snapshot is not a plan: compare with the plan in force, and retry (at the
        # obstacle replan rate) while the obstacles still differ from it.
        self._planned_obstacles = dict(self.plan.request.obstacles) if self.plan is not None else {}
        if "obstacles" in request.reasons:
            self._last_obstacle_request_t = request.t_start
        if "parameters" in request.reasons and self._hold is None:
            if self._problem_version == self._requested_problem_version:  # else a newer change is pending
                self._parameters_retry_t = request.t_start + self.options.replan_period
            self._pending.add("parameters")
        self.set_obstacles(self.obstacles, self._obstacles_t)

    def _finish(self, request: PlanRequest) -> None:
        if self._in_flight is None or self._in_flight.id != request.id:
            raise ValueError(f"plan request {request.id} is not the one in flight")
        self._in_flight = None

    # ------------------------------------------------------------------ ticks

    def tick(
        self,
        t: float,
        measured: tuple[FloatArray, FloatArray] | None = None,
        lookahead: float = 0.0,
    ) -> Command:
        """Advance to time ``t`` and command the next interval.

        Parameters
        ----------
        t : float
            Manoeuvre time, not before the previous tick.
        measured : (q, X), optional
            A measured state (feedback); replaces the propagated one.
        lookahead : float
            The setpoint is the state predicted this far ahead with the held controls.
        """
        t = max(float(t), self.t)
        if measured is not None and self._hold is None:
            # The measurement is the state now: nothing to propagate.
            self.q = np.asarray(measured[0], dtype=np.float64).copy()
            self.X = np.asarray(measured[1], dtype=np.float64).copy()
            self.t = t
            if self.t_final is not None and self.plan is not None and t >= self.t_final:
                self._enter_hold()
        else:
            self._advance(t)
        if self._hold is not None:
            q, X = self._hold
            self.q, self.X = q.copy(), X.copy()
            self._zero_controls()
            return self._command(t, q, X)
        if self.plan is not None:
            fresh_state = measured is not None or not self.options.grid_substeps
            if fresh_state or self._cell(t) != self._controls_cell:
                self._apply_policy(t)
            # else: the controls of this grid step are already in force (from its grid point)
        else:
            self._zero_controls()
        if lookahead > 0.0:
            A_d, B_d = self._discretize(lookahead)
            sq, sX = step_exact(A_d, B_d, self.q, self.X, self.u, self.U)
            return self._command(t, sq, sX)
        return self._command(t, self.q, self.X)

    def _command(self, t: float, sq: FloatArray, sX: FloatArray) -> Command:
        return Command(
            t=t,
            phase=self.phase,
            q=self.q.copy(),
            X=self.X.copy(),
            u=self.u.copy(),
            U=self.U.copy(),
            setpoint_q=np.array(sq, dtype=np.float64),
            setpoint_X=np.array(sX, dtype=np.float64),
            plan_id=self.plan.request.id if self.plan is not None else -1,
        )

    def _zero_controls(self) -> None:
        self._controls_cell = None
        self.u = np.zeros(self.base.m)
        self.U = np.zeros((self.base.m, self.base.n))

    def _advance(self, t: float) -> None:
        """Propagate from ``self.t`` to ``t`` with the held controls; enter the hold at ``t_final``."""
        if self._hold is not None:
            self.t = t
            return
        if self.t_final is not None and self.plan is not None and t >= self.t_final:
            self._propagate_to(self.t_final)
            self.t = t
            self._enter_hold()
            return
        self._propagate_to(t)
        self.t = t

    def _propagate_to(self, t_end: float) -> None:
        """Exact steps from ``self.t`` to ``t_end``; with ``grid_substeps`` the feedback law is applied
        afresh at every grid point of the plan on the way, as the plan's own closed loop does."""
        if self.plan is None and self.target is None:
            self.t = max(self.t, t_end)
            return  # idle: nothing moves (controls are zero; with A != 0 the plant would drift)
        if self.plan is not None and self.options.grid_substeps and self._cell(self.t) != self._controls_cell:
            # A plan that came in since the last tick takes over from the last tick's state.
            self._apply_policy(self.t)
        while t_end - self.t > 1e-12:
            stop = t_end
            grid = (
                self.plan.request.scenario if self.plan is not None and self.options.grid_substeps else None
            )
            if grid is not None:
                k = math.floor((self.t - grid.t0) / grid.h + 1e-9) + 1
                next_point = grid.t0 + k * grid.h
                if next_point < t_end - 1e-9:
                    stop = next_point
            A_d, B_d = self._discretize(stop - self.t)
            self.q, self.X = step_exact(A_d, B_d, self.q, self.X, self.u, self.U)
            self.t = stop
            if stop < t_end and self.plan is not None:
                self._apply_policy(stop)

    def _cell(self, t: float) -> tuple[int, int] | None:
        """``(plan id, grid step)`` at time ``t`` (``None`` without a plan or without grid substeps)."""
        if self.plan is None or not self.options.grid_substeps:
            return None
        grid = self.plan.request.scenario
        return self.plan.request.id, math.floor((t - grid.t0) / grid.h + 1e-9)

    def _apply_policy(self, t: float) -> None:
        assert self.plan is not None
        self._controls_cell = self._cell(t)
        if self.t_final is None or t < self.t_final:
            self._flown_plan_id = self.plan.request.id
        u, U = self.plan.result.policy.control(t, self.q, self.X)
        self.u = np.asarray(u, dtype=np.float64).reshape(self.base.m)
        self.U = np.asarray(U, dtype=np.float64).reshape(self.base.m, self.base.n)

    def _discretize(self, dt: float) -> tuple[FloatArray, FloatArray]:
        # Ticks repeat the same few intervals; cache on a rounded key.
        key = round(dt, 6)
        cached = self._discretized.get(key)
        if cached is None:
            if len(self._discretized) > 256:
                self._discretized.clear()
            cached = discretize(self.base.A, self.base.B, dt)
            self._discretized[key] = cached
        return cached

    def _enter_hold(self) -> None:
        assert self.target is not None
        self.terminal_state = (self.q.copy(), self.X.copy())
        self._terminal_in_target = in_target_set(self.q, self.X, self.target)
        # Hold the target when the container is in M, or when the plan in force gets there (with
        # feedback the measured members lag their setpoints; holding the target lets them arrive).
        # Only a plan that was flown: one solved after t_final never moved the container, and
        # holding its target would make the setpoint jump there.
        plan_arrives = (
            self.plan is not None
            and self._flown_plan_id == self.plan.request.id
            and bool(self.plan.result.certificate.reached_target)
        )
        if self._terminal_in_target or plan_arrives:
            self._hold = (self.target.center.copy(), self.target.shape.copy())
        else:
            self._hold = (self.q.copy(), self.X.copy())
        self._pending.clear()
        self._zero_controls()

    @property
    def reached_target(self) -> bool | None:
        """Whether the state at ``t_final`` was in the target set ``M`` (``None`` before the hold)."""
        if self._hold is None or self.target is None:
            return None
        return self._terminal_in_target

    @property
    def holding_target(self) -> bool:
        """Whether the hold is the target itself (not the final state)."""
        return (
            self._hold is not None
            and self.target is not None
            and bool(np.array_equal(self._hold[0], self.target.center))
        )


def in_target_set(q: FloatArray, X: FloatArray, target: Target) -> bool:
    """``(q, X X ᵀ) ∈ M``: ``‖q − q_T‖ ≤ ε_q`` and ``‖Q − Q_T‖_F ≤ ε_Q`` (MATH §3)."""
    Q = configuration_from_shape(X)
    return bool(
        np.linalg.norm(q - target.center) <= target.tolerance_center
        and np.linalg.norm(Q - target.configuration) <= target.tolerance_configuration
    )


def _same_target(a: Target, b: Target, tol: float) -> bool:
    return bool(
        a.center.shape == b.center.shape
        and np.linalg.norm(a.center - b.center) <= tol
        and np.linalg.norm(a.shape - b.shape) <= tol
        and abs(a.tolerance_center - b.tolerance_center) <= tol
        and abs(a.tolerance_configuration - b.tolerance_configuration) <= tol
    )


def same_obstacle(a: Obstacle, b: Obstacle, tol: float) -> bool:
    """Equal geometry within ``tol``: centre (Euclidean), configuration (Frobenius), velocity, weight."""
    return bool(
        a.center.shape == b.center.shape
        and np.linalg.norm(a.center - b.center) <= tol
        and np.linalg.norm(a.configuration - b.configuration) <= tol
        and np.linalg.norm(a.velocity - b.velocity) <= tol
        and abs(a.gamma - b.gamma) <= tol
    )


def same_obstacles(a: Mapping[ObstacleKey, Obstacle], b: Mapping[ObstacleKey, Obstacle], tol: float) -> bool:
    """Same keys and, key by key, :func:`same_obstacle`."""
    return a.keys() == b.keys() and all(same_obstacle(a[k], b[k], tol) for k in a)


# --------------------------------------------------------------------------- replans that do not certify


@dataclass(frozen=True)
class Verdict:
    """What to do with a replan whose plan is not certified (:func:`judge_uncertified`).

    Attributes
    ----------
    fly_new : bool
        Swap in the new plan (else keep the plan in force and count the replan as failed).
    level : str
        ``"WARN"`` when the plan in force is kept because its rest is still certified (it
        meets (3)–(6) and reaches the target set); ``"ERROR"`` otherwise: the plan flown is
        not certified for the current problem (it breaks (3)–(6), or misses the target set),
        and the planner says so loudly.
    message : str
        One line: which plan is flown and why.
    """

    fly_new: bool
    level: str
    message: str


def remaining_trajectory(trajectory: Trajectory, t: float) -> Trajectory:
    """The steps of ``trajectory`` from the one that holds at time ``t`` to its end (at least one)."""
    k = int(np.searchsorted(trajectory.t, t, side="right")) - 1
    k = min(max(k, 0), trajectory.steps - 1)
    return Trajectory(
        t=trajectory.t[k:], q=trajectory.q[k:], X=trajectory.X[k:], u=trajectory.u[k:], U=trajectory.U[k:]
    )


def meets_constraints(certificate: Certificate) -> bool:
    """Whether (3)–(6) hold to the certificate's tolerance (the target set aside)."""
    return worst_violation(certificate) <= certificate.tolerance


def _first_failure(certificate: Certificate) -> str:
    return certificate.failures[0] if certificate.failures else "not certified"


def _what_it_misses(certificate: Certificate) -> str:
    if not meets_constraints(certificate):
        return f"it breaks (3)-(6) by up to {worst_violation(certificate):.3g}"
    return "(3)-(6) hold" + ("" if certificate.reached_target else ", the target set is missed")


def judge_uncertified(
    request: PlanRequest,
    result: SolveResult,
    plan: Plan | None,
    remainder: Certificate | None,
    candidate: Certificate | None = None,
) -> Verdict:
    """Keep the plan in force or fly the new one, for a replan whose plan is not certified.

    ``remainder`` is the certificate of the rest of ``plan`` (:func:`remaining_trajectory`
    from the current time) against ``request.scenario``: the current obstacles and bounds.
    It is ``None`` when there is no plan in force, that plan is for another target, or the
    check failed; the new plan is then flown. ``candidate`` is the certificate of the rest of
    the new plan from the same time (default: its whole certificate), so that the two are
    compared over what is left to fly. Otherwise the plan in force is kept while its rest meets (3)–(6)
    (the new problem may be feasible and the solve have stalled, or the target set be out of
    reach while the old path still is clear). When it does not, the one of the two plans with
    the smaller largest violation of (3)–(6) is flown (the new one on a tie, so a new plan
    that only misses the target set is flown).
    """
    cut = ", cut off by its time limit" if result.details.get("time_limit_reached") else ""
    head = f"plan {request.id} not certified{cut} ({_first_failure(result.certificate)})"
    if plan is None or remainder is None:
        why = (
            "no plan in force"
            if plan is None
            else f"plan {plan.request.id} in force is for another target or unchecked"
        )
        return Verdict(True, "ERROR", f"{head}; flying it ({why}): {_what_it_misses(result.certificate)}")
    old = plan.request.id
    if meets_constraints(remainder):
        if remainder.reached_target:
            return Verdict(
                False,
                "WARN",
                f"{head}; keeping plan {old}, whose rest still meets (3)-(6) for the current obstacles",
            )
        return Verdict(  # as when the plan in force was itself flown without reaching the target set
            False,
            "ERROR",
            f"{head}; keeping plan {old}, whose rest meets (3)-(6) for the current obstacles but "
            "misses the target set",
        )
    broken = f"the rest of plan {old} breaks (3)-(6) for the current obstacles ({_first_failure(remainder)})"
    new = candidate if candidate is not None else result.certificate
    if worst_violation(new) <= worst_violation(remainder):
        return Verdict(True, "ERROR", f"{head}; flying it, since {broken}: {_what_it_misses(new)}")
    return Verdict(
        False, "ERROR", f"{head}; keeping plan {old} although {broken}: the new plan breaks them more"
    )
