"""Typed results shared by the solvers, the certificate, the CLI and the nodes.

Shapes use ``N`` steps, state dimension ``n`` and control dimension ``m``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .ellipsoid import configuration_from_shape
from .validation import FloatArray

#: Keys of :attr:`Certificate.max_violation`, in ARCHITECTURE's order.
CONSTRAINT_KEYS = ("control_u", "control_U", "size_max", "size_min", "obstacle")


@dataclass(frozen=True)
class Trajectory:
    """Sampled states and the piecewise-constant controls between them.

    Attributes
    ----------
    t : ndarray, shape (N + 1,)
    q : ndarray, shape (N + 1, n)
        Centres ``q_k``.
    X : ndarray, shape (N + 1, n, n)
        Shape factors ``X_k``.
    u : ndarray, shape (N, m)
        Centre controls on ``[t_k, t_{k+1})``.
    U : ndarray, shape (N, m, n)
        Shape controls on ``[t_k, t_{k+1})``.
    """

    t: FloatArray
    q: FloatArray
    X: FloatArray
    u: FloatArray
    U: FloatArray

    @property
    def Q(self) -> FloatArray:
        """Configuration matrices ``Q_k = X_k X_kᵀ``, shape ``(N + 1, n, n)``."""
        Q: FloatArray = np.einsum("kij,klj->kil", self.X, self.X)
        return 0.5 * (Q + np.swapaxes(Q, 1, 2))

    @property
    def steps(self) -> int:
        return int(self.u.shape[0])

    def state_at(self, k: int) -> tuple[FloatArray, FloatArray]:
        return self.q[k], self.X[k]

    def configuration_at(self, k: int) -> FloatArray:
        return configuration_from_shape(self.X[k])


@dataclass(frozen=True)
class Certificate:
    """The exact check of (3)–(6) along a trajectory, between samples too (MATH §6).

    ``max_violation`` maps each of :data:`CONSTRAINT_KEYS` to a value ``≥ 0`` (0 is
    satisfied), in the constraint's own units. ``certified`` is true only when every
    violation is within ``tolerance`` and the terminal state is in the target set.
    """

    certified: bool
    reached_target: bool
    terminal_center_error: float
    terminal_configuration_error: float
    min_clearance: float
    max_violation: dict[str, float]
    tolerance: float
    clearance_per_obstacle: tuple[float, ...] = ()
    #: Where the smallest clearance happens (time) and against which obstacle (index), or -1.
    min_clearance_time: float = float("nan")
    min_clearance_obstacle: int = -1
    #: One line per unmet requirement, e.g. ``"obstacle 'rock': clearance -0.12 < delta 0.05 at t=0.41"``.
    failures: tuple[str, ...] = ()


def worst_violation(certificate: Certificate) -> float:
    """The largest violation of (3)–(6) in ``certificate`` (0 when all hold; the target set aside)."""
    return max((float(certificate.max_violation[key]) for key in CONSTRAINT_KEYS), default=0.0)


class Policy(Protocol):
    """A feedback law: the controls at time ``t`` from state ``(q, X)``."""

    def control(self, t: float, q: FloatArray, X: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(u, U)`` with shapes ``(m,)`` and ``(m, n)``."""
        ...


@dataclass(frozen=True)
class SolveResult:
    """What a solver returns (python-control's ``OptimalControlResult`` in spirit).

    Attributes
    ----------
    method : ``"paper"`` or ``"constrained"``
    integrator : ``"euler"``, ``"zoh"`` or ``"rk4"``
    trajectory : the closed-loop (paper) or nominal (constrained) trajectory
    policy : the feedback law, usable between samples and away from the nominal
    certificate : the exact check of (3)–(6) and of the target set
    cost : the sampled cost ``J_h`` of MATH §5b along ``trajectory``
    value_at_t0 : ``V(t0, q0, X0)`` where it applies, else ``None``
    converged : whether the solver met its own stopping test
    iterations : solver iterations (1 for the Riccati sweep)
    solve_time_s : wall time of the solve
    message : one line for people (why not converged, which constraint failed)
    details : method-specific extras (multipliers, penalties, gains, Riccati arrays)
    """

    method: str
    integrator: str
    trajectory: Trajectory
    policy: Policy
    certificate: Certificate
    cost: float
    value_at_t0: float | None
    converged: bool
    iterations: int
    solve_time_s: float
    message: str = ""
    details: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The JSON object of ``ellipsoid solve --json`` (ARCHITECTURE); null where a value does not apply."""
        c = self.certificate
        return {
            "method": self.method,
            "certified": bool(c.certified),
            "reached_target": bool(c.reached_target),
            "terminal_center_error": _finite_or_none(c.terminal_center_error),
            "terminal_configuration_error": _finite_or_none(c.terminal_configuration_error),
            "min_clearance": _finite_or_none(c.min_clearance),
            "max_violation": {k: float(c.max_violation[k]) for k in CONSTRAINT_KEYS},
            "cost": float(self.cost),
            "value_at_t0": None if self.value_at_t0 is None else float(self.value_at_t0),
            "iterations": int(self.iterations),
            "steps": int(self.trajectory.steps),
            "solve_time_s": float(self.solve_time_s),
        }


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None
