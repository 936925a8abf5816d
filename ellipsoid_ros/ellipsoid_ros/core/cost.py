"""The sampled cost ``J_h`` of MATH §5b (the seed's cost, equation 7, on the time grid).

``J_h = Σ_k h_k L(t_k, q_k, X_k, u_k, U_k) + λ_q‖q_N − q_T‖² + λ_X‖X_N − X_T‖_F²`` with the
integrand of MATH §4,

``L = α‖u‖² + β‖U‖_F² − Σ_b γ_b ‖q − q_b(t)‖² + γ_X ‖X − X_ref‖_F²``,

obstacle centres ``q_b(t_k)`` taken at the sample times (moving obstacles move) and each
obstacle with its own weight ``γ_b``. Every method reports this number along the
trajectory it produced (ARCHITECTURE, "Scenario files"), so methods compare on one scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ScenarioError
from .results import Trajectory
from .scenario import Scenario

__all__ = ["CostTerms", "sampled_cost", "sampled_cost_terms"]


@dataclass(frozen=True)
class CostTerms:
    """The parts of ``J_h`` (MATH §5b); ``total`` is their sum.

    ``obstacle`` is ``−Σ_k h_k Σ_b γ_b ‖q_k − q_b(t_k)‖²`` and so is ``≤ 0``.
    """

    control_center: float
    control_shape: float
    obstacle: float
    shape: float
    terminal_center: float
    terminal_shape: float

    @property
    def total(self) -> float:
        return (
            self.control_center
            + self.control_shape
            + self.obstacle
            + self.shape
            + self.terminal_center
            + self.terminal_shape
        )


def sampled_cost_terms(scenario: Scenario, trajectory: Trajectory) -> CostTerms:
    """The terms of ``J_h`` (MATH §5b) along ``trajectory``.

    The step of sample ``k`` is ``h_k = t_{k+1} − t_k`` from ``trajectory.t``, so a
    trajectory on another grid than the scenario's is measured on its own grid.

    Parameters
    ----------
    scenario : Scenario
        Weights (``scenario.weights``), obstacles (each with its ``gamma``), target and ``X_ref``.
    trajectory : Trajectory
        ``t (N + 1,)``, ``q (N + 1, n)``, ``X (N + 1, n, n)``, ``u (N, m)``, ``U (N, m, n)``.

    Raises
    ------
    ScenarioError
        When the scenario has no target, or the trajectory's sizes do not match it.
    """
    target = scenario.require_target()
    t = np.asarray(trajectory.t, dtype=np.float64)
    q = np.asarray(trajectory.q, dtype=np.float64)
    X = np.asarray(trajectory.X, dtype=np.float64)
    u = np.asarray(trajectory.u, dtype=np.float64)
    U = np.asarray(trajectory.U, dtype=np.float64)
    N = u.shape[0]
    n, m = scenario.n, scenario.m
    if t.shape != (N + 1,) or q.shape != (N + 1, n) or X.shape != (N + 1, n, n) or U.shape != (N, m, n):
        raise ScenarioError(
            f"{scenario.name}: trajectory: expected t ({N + 1},), q ({N + 1}, {n}), X ({N + 1}, {n}, {n}), "
            f"U ({N}, {m}, {n}) for u ({N}, {m}); got t {t.shape}, q {q.shape}, X {X.shape}, U {U.shape}"
        )
    if u.shape[1:] != (m,):
        raise ScenarioError(f"{scenario.name}: trajectory.u: expected shape ({N}, {m}), got {u.shape}")
    w = scenario.weights
    dt = t[1:] - t[:-1]
    control_center = w.alpha * float(np.einsum("k,ki,ki->", dt, u, u))
    control_shape = w.beta * float(np.einsum("k,kij,kij->", dt, U, U))
    obstacle = 0.0
    for ob in scenario.obstacles:
        if ob.gamma == 0.0:
            continue
        d = q[:-1] - ob.center_at(t[:-1], scenario.t0)
        obstacle -= ob.gamma * float(np.einsum("k,ki,ki->", dt, d, d))
    shape = 0.0
    if w.gamma_shape != 0.0:
        D = X[:-1] - scenario.X_ref
        shape = w.gamma_shape * float(np.einsum("k,kij,kij->", dt, D, D))
    eq = q[-1] - target.center
    eX = X[-1] - target.shape
    return CostTerms(
        control_center=control_center,
        control_shape=control_shape,
        obstacle=obstacle,
        shape=shape,
        terminal_center=w.lambda_center * float(np.dot(eq, eq)),
        terminal_shape=w.lambda_shape * float(np.vdot(eX, eX)),
    )


def sampled_cost(scenario: Scenario, trajectory: Trajectory) -> float:
    """``J_h`` of MATH §5b along ``trajectory`` (see :func:`sampled_cost_terms`)."""
    return sampled_cost_terms(scenario, trajectory).total
