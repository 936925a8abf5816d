"""The certificate (MATH §6): each of (3)–(6) violated exactly once is caught and named, between samples
too; a clean trajectory is certified; the target set is judged; the bounds between points are sound
(never above a brute-force evaluation of the exact continuous path) and tight (within the tolerance)."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from ellipsoid_ros.core.certificate import (
    _singular_values,
    _smallest_eigenvalues,
    certify,
    unchecked_certificate,
)
from ellipsoid_ros.core.dynamics import discretize
from ellipsoid_ros.core.ellipsoid import signed_distance
from ellipsoid_ros.core.errors import EllipsoidError
from ellipsoid_ros.core.results import CONSTRAINT_KEYS, Certificate, Trajectory
from ellipsoid_ros.core.scenario import Scenario, scenario_from_dict

Array = NDArray[np.float64]

# Straight run from (0, 0) to (4, 0) while the shape goes from 0.5 I to diag(0.6, 0.4); a ball of
# radius 0.3 sits at (2, 1.5), clear of the path by about 0.75.
BASE: dict[str, Any] = {
    "dimension": 2,
    "time": {"t0": 0.0, "t1": 1.0, "steps": 100},
    "dynamics": {"A": [[0, 0], [0, 0]], "B": [[1, 0], [0, 1]]},
    "initial": {"center": [0, 0], "shape": [[0.5, 0], [0, 0.5]]},
    "target": {
        "center": [4, 0],
        "configuration": [[0.36, 0], [0, 0.16]],
        "tolerance": {"center": 0.05, "configuration": 0.05},
    },
    "obstacles": [{"name": "rock", "center": [2.0, 1.5], "configuration": [[0.09, 0], [0, 0.09]]}],
    "constraints": {"mu": 12.0, "nu": 5.0, "r_min": 0.2, "r_max": 0.7, "delta": 0.05},
}


def scenario(**changes: Any) -> Scenario:
    data = copy.deepcopy(BASE)
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key].update(value)
        else:
            data[key] = value
    return scenario_from_dict(data, "test.yaml")


def rollout(s: Scenario, u: Array, U: Array) -> Trajectory:
    """Samples of the exact (ZOH) motion under piecewise-constant controls."""
    A_d, B_d = discretize(s.A, s.B, s.h)
    q, X = [s.q0], [s.X0]
    for k in range(s.steps):
        q.append(A_d @ q[-1] + B_d @ u[k])
        X.append(A_d @ X[-1] + B_d @ U[k])
    return Trajectory(s.times, np.array(q), np.array(X), u, U)


def clean_controls(s: Scenario) -> tuple[Array, Array]:
    target = s.require_target()
    u = np.tile((target.center - s.q0) / (s.t1 - s.t0), (s.steps, 1))
    U = np.tile((target.shape - s.X0) / (s.t1 - s.t0), (s.steps, 1, 1))
    return u, U


def brute_path(s: Scenario, trajectory: Trajectory, per_step: int) -> tuple[Array, Array, Array]:
    """The exact continuous path at ``per_step`` points per step: times, centres, shape factors."""
    times, qs, Xs = [], [], []
    for j in range(per_step + 1):
        A_d, B_d = discretize(s.A, s.B, j * s.h / per_step)
        qs.append(trajectory.q[:-1] @ A_d.T + trajectory.u @ B_d.T)
        Xs.append(
            np.einsum("ij,kjl->kil", A_d, trajectory.X[:-1]) + np.einsum("ij,kjl->kil", B_d, trajectory.U)
        )
        times.append(trajectory.t[:-1] + j * s.h / per_step)
    return np.concatenate(times), np.concatenate(qs), np.concatenate(Xs)


def brute_clearance(s: Scenario, trajectory: Trajectory, per_step: int) -> float:
    times, qs, Xs = brute_path(s, trajectory, per_step)
    return min(
        signed_distance(q, X @ X.T, o.center_at(t, s.t0), o.configuration).value
        for o in s.obstacles
        for t, q, X in zip(times, qs, Xs, strict=True)
    )


def violated(certificate: Certificate, tolerance: float = 1e-6) -> list[str]:
    return [key for key in CONSTRAINT_KEYS if certificate.max_violation[key] > tolerance]


# ----------------------------------------------------------------------------- a clean plan


def test_clean_trajectory_is_certified_with_the_right_clearance() -> None:
    s = scenario()
    trajectory = rollout(s, *clean_controls(s))
    certificate = certify(s, trajectory)
    assert certificate.certified, certificate.failures
    assert certificate.reached_target
    assert certificate.failures == ()
    assert set(certificate.max_violation) == set(CONSTRAINT_KEYS)
    assert all(v == 0.0 for v in certificate.max_violation.values())
    assert certificate.terminal_center_error < 1e-12
    assert certificate.terminal_configuration_error < 1e-12
    brute = brute_clearance(s, trajectory, 40)
    # a lower bound, tight to the tolerance (the brute grid itself is within ~1e-7 of the minimum)
    assert brute - 1e-6 <= certificate.min_clearance <= brute + 1e-12
    assert certificate.clearance_per_obstacle == (certificate.min_clearance,)
    assert certificate.min_clearance_obstacle == 0
    assert 0.3 < certificate.min_clearance_time < 0.7


def test_without_obstacles_the_clearance_is_infinite() -> None:
    s = scenario(obstacles=[])
    certificate = certify(s, rollout(s, *clean_controls(s)))
    assert certificate.certified
    assert certificate.min_clearance == math.inf
    assert certificate.clearance_per_obstacle == ()
    assert certificate.min_clearance_obstacle == -1


# ----------------------------------------------------------------------------- each constraint once


def test_control_u_violated_on_one_step() -> None:
    s = scenario(constraints={"mu": 4.5})
    u, U = clean_controls(s)
    u[37] = [4.6, 0.0]
    u[38] = [3.4, 0.0]  # same end point
    certificate = certify(s, rollout(s, u, U))
    assert violated(certificate) == ["control_u"]
    assert certificate.max_violation["control_u"] == pytest.approx(0.1)
    assert certificate.reached_target and not certificate.certified
    assert len(certificate.failures) == 1
    assert "control_u" in certificate.failures[0] and "step 37" in certificate.failures[0]
    assert "t=0.37" in certificate.failures[0]


def test_control_U_violated_on_one_step() -> None:
    s = scenario(constraints={"nu": 0.2})
    u, U = clean_controls(s)
    U[20] = 2.0 * U[20]
    U[21] = 0.0
    certificate = certify(s, rollout(s, u, U))
    assert violated(certificate) == ["control_U"]
    assert certificate.max_violation["control_U"] == pytest.approx(math.sqrt(0.08) - 0.2)
    assert len(certificate.failures) == 1 and "control_U" in certificate.failures[0]
    assert "t=0.2" in certificate.failures[0]


def test_size_max_violated_at_one_sample() -> None:
    s = scenario(constraints={"r_max": 0.62, "nu": math.inf})
    u, U = clean_controls(s)
    U[50] = U[50] + 10.0 * np.eye(2)  # swell by 0.1 for one step, then shrink back
    U[51] = U[51] - 10.0 * np.eye(2)
    certificate = certify(s, rollout(s, u, U))
    assert violated(certificate) == ["size_max"]
    assert certificate.max_violation["size_max"] == pytest.approx(0.551 + 0.1 - 0.62, abs=1e-9)
    assert len(certificate.failures) == 1
    assert certificate.failures[0].startswith("size_max") and "t=0.51" in certificate.failures[0]


def test_size_min_violated_at_one_sample() -> None:
    s = scenario(constraints={"r_min": 0.35, "nu": math.inf})
    u, U = clean_controls(s)
    U[50] = U[50] - 15.0 * np.eye(2)
    U[51] = U[51] + 15.0 * np.eye(2)
    certificate = certify(s, rollout(s, u, U))
    assert violated(certificate) == ["size_min"]
    assert certificate.max_violation["size_min"] == pytest.approx(0.35 - (0.449 - 0.15), abs=1e-9)
    assert len(certificate.failures) == 1 and certificate.failures[0].startswith("size_min")


def test_size_min_violated_only_between_samples_by_a_fast_rotation() -> None:
    # X turns by 90° within one step: both samples have σmin = 0.5, the chord dips to 0.25·√2.
    s = scenario(
        time={"steps": 10},
        target={"center": [0, 0], "configuration": [[0.25, 0], [0, 0.25]]},
        obstacles=[],
        constraints={"r_min": 0.45, "r_max": 0.7, "nu": math.inf, "mu": math.inf},
    )
    u = np.zeros((10, 2))
    U = np.zeros((10, 2, 2))
    turn = 0.5 * np.array([[0.0, -1.0], [1.0, 0.0]])
    U[4] = (turn - 0.5 * np.eye(2)) / s.h
    U[5] = (0.5 * np.eye(2) - turn) / s.h
    trajectory = rollout(s, u, U)
    assert np.linalg.svd(trajectory.X, compute_uv=False).min() == pytest.approx(0.5)
    certificate = certify(s, trajectory)
    assert violated(certificate) == ["size_min"]
    assert certificate.max_violation["size_min"] == pytest.approx(0.45 - 0.25 * math.sqrt(2), abs=1e-6)
    assert certificate.reached_target and not certificate.certified


def test_obstacle_hit_at_a_sample_is_named() -> None:
    s = scenario(
        obstacles=[
            {"name": "far", "center": [2.0, 3.0], "configuration": [[0.09, 0], [0, 0.09]]},
            {"name": "rock", "center": [2.0, 0.7], "configuration": [[0.09, 0], [0, 0.09]]},
        ]
    )
    trajectory = rollout(s, *clean_controls(s))
    certificate = certify(s, trajectory)
    assert violated(certificate) == ["obstacle"]
    assert len(certificate.failures) == 1
    assert certificate.failures[0].startswith("obstacle 'rock': clearance")
    assert certificate.min_clearance_obstacle == 1
    assert certificate.min_clearance_time == pytest.approx(0.5, abs=0.02)
    brute = brute_clearance(s, trajectory, 40)
    assert brute - 1e-6 <= certificate.min_clearance <= brute + 1e-12
    assert certificate.max_violation["obstacle"] == pytest.approx(0.05 - certificate.min_clearance)
    assert certificate.clearance_per_obstacle[0] > 1.5


@pytest.mark.parametrize("substeps", [1, 8])
def test_obstacle_corner_cut_between_samples_is_caught(substeps: int) -> None:
    # Ten coarse steps; on one the container jumps from (1, 0) to (3, 0) past a ball at (2, 0.6):
    # every sample is clear (≥ 0.36) but the chord passes within -0.2 of it.
    s = scenario(
        time={"steps": 10},
        target={"center": [4, 0], "configuration": [[0.25, 0], [0, 0.25]]},
        obstacles=[{"name": "corner", "center": [2.0, 0.6], "configuration": [[0.09, 0], [0, 0.09]]}],
        constraints={"mu": math.inf, "delta": 0.05},
    )
    u = np.zeros((10, 2))
    u[:4] = [2.5, 0.0]  # to (1, 0) in four steps
    u[4] = [20.0, 0.0]  # to (3, 0) in one step
    u[5:] = [2.0, 0.0]  # to (4, 0)
    trajectory = rollout(s, u, np.zeros((10, 2, 2)))
    sample_clearance = min(
        signed_distance(q, X @ X.T, s.obstacles[0].center, s.obstacles[0].configuration).value
        for q, X in zip(trajectory.q, trajectory.X, strict=True)
    )
    assert sample_clearance > 0.3
    certificate = certify(s, trajectory, substeps=substeps)
    assert not certificate.certified and certificate.reached_target
    assert violated(certificate) == ["obstacle"]
    assert certificate.min_clearance == pytest.approx(-0.2, abs=1e-6)
    assert certificate.min_clearance_time == pytest.approx(0.45, abs=1e-3)
    assert "obstacle 'corner'" in certificate.failures[0]


def test_chord_sag_around_a_ball_is_measured_not_missed() -> None:
    # Samples on a circle of radius 1 around a ball: clearance exactly 0.2 at the samples, the
    # straight pieces between them sag inside by R(1 − cos(π h / 2)) ≈ 1.2e-4.
    s = scenario(
        initial={"center": [1, 0], "shape": [[0.3, 0], [0, 0.3]]},
        obstacles=[{"name": "ball", "center": [0, 0], "configuration": [[0.25, 0], [0, 0.25]]}],
        constraints={"delta": 0.2 - 1e-5, "mu": math.inf},
        target={"center": [-1, 0], "configuration": [[0.09, 0], [0, 0.09]]},
    )
    angles = np.pi * s.times
    q = np.column_stack([np.cos(angles), np.sin(angles)])
    X = np.tile(s.X0, (s.steps + 1, 1, 1))
    trajectory = Trajectory(s.times, q, X, np.diff(q, axis=0) / s.h, np.zeros((s.steps, 2, 2)))
    certificate = certify(s, trajectory, substeps=1)
    sag = 1.0 - math.cos(math.pi * s.h / 2.0)
    assert certificate.min_clearance == pytest.approx(0.2 - sag, abs=1e-6)
    assert certificate.min_clearance < 0.2 - 1e-5  # below delta although every sample is at 0.2
    assert violated(certificate) == ["obstacle"]


def test_moving_obstacle_crossing_between_samples_is_caught() -> None:
    # The container rests at the origin; a small ball sweeps across it within one step: it is at
    # x = -0.75 at t = 0.25 and at x = 0.75 at t = 0.5, clear of the container both times.
    s = scenario(
        time={"steps": 4},
        target={"center": [0, 0], "configuration": [[0.25, 0], [0, 0.25]]},
        obstacles=[
            {
                "name": "bird",
                "center": [-2.25, 0.0],
                "configuration": [[0.01, 0], [0, 0.01]],
                "velocity": [6, 0],
            }
        ],
    )
    trajectory = rollout(s, np.zeros((4, 2)), np.zeros((4, 2, 2)))
    obstacle = s.obstacles[0]
    for t in s.times:
        clearance = signed_distance(
            np.zeros(2), 0.25 * np.eye(2), obstacle.center_at(t, 0.0), obstacle.configuration
        )
        assert clearance.value >= 0.15 - 1e-12
    certificate = certify(s, trajectory, substeps=1)
    assert certificate.min_clearance == pytest.approx(-0.6, abs=1e-6)
    assert certificate.min_clearance_time == pytest.approx(0.375, abs=1e-4)
    assert violated(certificate) == ["obstacle"]
    assert "obstacle 'bird'" in certificate.failures[0]


def test_container_flattened_to_a_segment_is_checked_without_nan() -> None:
    # X passes through diag(0.5, 0) at t = 0.5 (allowed: r_min absent); the clearance to a ball
    # above the path grows while it is flat. Nothing may turn into NaN and pass as clear.
    s = scenario(
        time={"steps": 10},
        target={"center": [4, 0], "configuration": [[0.25, 0], [0, 0.25]]},
        obstacles=[{"name": "lid", "center": [2.0, 0.9], "configuration": [[0.09, 0], [0, 0.09]]}],
        constraints={"r_min": 0.0, "nu": math.inf, "delta": 0.05},
    )
    u = np.tile([4.0, 0.0], (10, 1))
    U = np.zeros((10, 2, 2))
    U[:5] = np.diag([0.0, -1.0])  # the y axis shrinks from 0.5 to 0 by t = 0.5 ...
    U[5:] = np.diag([0.0, 1.0])  # ... and grows back
    trajectory = rollout(s, u, U)
    assert np.linalg.svd(trajectory.X[5], compute_uv=False)[-1] == pytest.approx(0.0, abs=1e-15)
    certificate = certify(s, trajectory)
    assert math.isfinite(certificate.min_clearance)
    brute = brute_clearance(s, trajectory, 400)
    assert brute - 1e-6 <= certificate.min_clearance <= brute + 1e-12
    assert certificate.certified == (brute >= 0.05)


# ----------------------------------------------------------------------------- soundness with A ≠ 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bounds_are_sound_and_tight_for_drifting_dynamics(seed: int) -> None:
    # A rotates and damps the state: the path between samples is curved, not a chord.
    rng = np.random.default_rng(seed)
    s = scenario(
        time={"steps": 12},
        dynamics={"A": [[-0.5, 2.0], [-2.0, -0.3]], "B": [[1, 0], [0, 1]]},
        obstacles=[
            {"name": "a", "center": [1.0, 0.8], "configuration": [[0.2, 0.05], [0.05, 0.1]]},
            {
                "name": "b",
                "center": [2.5, -0.5],
                "configuration": [[0.05, 0], [0, 0.3]],
                "velocity": [-1, 0.5],
            },
        ],
        constraints={"mu": math.inf, "nu": math.inf, "r_min": 0.45, "r_max": 0.55},
    )
    u = rng.normal(0.0, 3.0, (12, 2)) + np.array([3.0, 0.0])
    U = rng.normal(0.0, 0.5, (12, 2, 2))
    trajectory = rollout(s, u, U)
    certificate = certify(s, trajectory, substeps=2)
    Xs = brute_path(s, trajectory, 200)[2]
    brute = brute_clearance(s, trajectory, 100)
    assert brute - 1e-5 <= certificate.min_clearance <= brute + 1e-12
    sigma = np.linalg.svd(Xs, compute_uv=False)
    assert certificate.max_violation["size_max"] >= max(0.0, sigma[:, 0].max() - 0.55) - 1e-12
    assert certificate.max_violation["size_max"] <= max(0.0, sigma[:, 0].max() - 0.55) + 1e-5
    assert certificate.max_violation["size_min"] >= max(0.0, 0.45 - sigma[:, -1].min()) - 1e-12
    assert certificate.max_violation["size_min"] <= max(0.0, 0.45 - sigma[:, -1].min()) + 1e-5


@pytest.mark.parametrize(("n", "seed"), [(2, 10), (2, 11), (3, 12), (3, 13)])
def test_never_claims_more_clearance_than_the_continuous_path_has(n: int, seed: int) -> None:
    # Random coarse plans past static and moving obstacles, some colliding: the reported clearance
    # is never above a brute-force minimum over 300 points per step of the exact path, and is
    # within the tolerance of it.
    rng = np.random.default_rng(seed)
    eye = np.eye(n)
    obstacles = [
        {
            "name": f"o{i}",
            "center": rng.uniform(-1.0, 3.0, n).tolist(),
            "configuration": (0.05 * eye + 0.05 * np.diag(rng.uniform(0, 1, n))).tolist(),
            "velocity": (rng.normal(0.0, 1.5, n) if i % 2 else np.zeros(n)).tolist(),
        }
        for i in range(3)
    ]
    s = scenario(
        dimension=n,
        time={"steps": 6},
        dynamics={"A": np.zeros((n, n)).tolist(), "B": eye.tolist()},
        initial={"center": np.zeros(n).tolist(), "shape": (0.4 * eye).tolist()},
        target=None,
        obstacles=obstacles,
        constraints={"mu": math.inf, "nu": math.inf, "r_min": 0.0, "r_max": math.inf, "delta": 0.0},
    )
    u = rng.normal(2.0, 3.0, (6, n))
    U = rng.normal(0.0, 1.0, (6, n, n))
    trajectory = rollout(s, u, U)
    certificate = certify(s, trajectory, substeps=2)
    times, qs, Xs = brute_path(s, trajectory, 300)
    for b, obstacle in enumerate(s.obstacles):
        values = [
            signed_distance(q, X @ X.T, obstacle.center_at(t, s.t0), obstacle.configuration).value
            for t, q, X in zip(times, qs, Xs, strict=True)
        ]
        # overlapping minima can be kinks: resample densely around the coarse minimum
        j = int(np.argmin(values))
        k = min(int(np.searchsorted(s.times, times[j], side="right")) - 1, s.steps - 1)
        around = np.linspace(
            max(times[j] - 2 * s.h / 300, s.times[k]), min(times[j] + 2 * s.h / 300, s.times[k + 1]), 801
        )
        for t in around:
            q = trajectory.q[k] + (t - s.times[k]) * trajectory.u[k]  # A = 0, B = I: exact
            X = trajectory.X[k] + (t - s.times[k]) * trajectory.U[k]
            values.append(
                signed_distance(q, X @ X.T, obstacle.center_at(t, s.t0), obstacle.configuration).value
            )
        brute = min(values)
        assert certificate.clearance_per_obstacle[b] <= brute + 1e-12
        assert certificate.clearance_per_obstacle[b] >= brute - 1e-5


# ----------------------------------------------------------------------------- the target set


def test_terminal_state_just_outside_the_target_set() -> None:
    s = scenario()
    u, U = clean_controls(s)
    u[-1] = u[-1] + [6.0, 0.0]  # the last step overshoots by 0.06 > 0.05
    certificate = certify(s, rollout(s, u, U))
    assert certificate.terminal_center_error == pytest.approx(0.06)
    assert not certificate.reached_target and not certificate.certified
    assert violated(certificate) == []
    assert certificate.failures == ("target: terminal centre error 0.06 > tolerance 0.05 at t=1",)


def test_terminal_configuration_outside_and_inside_the_target_set() -> None:
    s = scenario(constraints={"nu": math.inf})
    u, U = clean_controls(s)
    U[-1] = U[-1] + 8.0 * np.eye(2)  # X_N = X_T + 0.08 I
    certificate = certify(s, rollout(s, u, U))
    XT = s.require_target().shape
    error = float(np.linalg.norm((XT + 0.08 * np.eye(2)) @ (XT + 0.08 * np.eye(2)).T - XT @ XT.T))
    assert certificate.terminal_configuration_error == pytest.approx(error)
    assert error > 0.05 and not certificate.reached_target
    assert certificate.failures[-1].startswith("target: terminal configuration error")
    U[-1] = U[-1] - 6.0 * np.eye(2)  # X_N = X_T + 0.02 I: inside
    inside = certify(s, rollout(s, u, U))
    assert inside.reached_target and inside.certified
    assert 0.0 < inside.terminal_configuration_error < 0.05


def test_no_target_is_never_certified() -> None:
    s = scenario()
    trajectory = rollout(s, *clean_controls(s))
    no_target = s.replace(target=None)
    certificate = certify(no_target, trajectory)
    assert not certificate.reached_target and not certificate.certified
    assert violated(certificate) == []
    assert certificate.failures == ("target: the scenario has no target set",)
    assert math.isnan(certificate.terminal_center_error)


# ----------------------------------------------------------------------------- bad input


def test_non_finite_trajectory_is_refused_as_uncertified() -> None:
    s = scenario()
    u, U = clean_controls(s)
    trajectory = rollout(s, u, U)
    q = trajectory.q.copy()
    q[30] = np.nan
    certificate = certify(s, Trajectory(trajectory.t, q, trajectory.X, u, U))
    assert not certificate.certified
    assert all(certificate.max_violation[key] == math.inf for key in CONSTRAINT_KEYS)
    assert certificate.failures[0].startswith("trajectory: non-finite") and "t=0.3" in certificate.failures[0]


def test_trajectory_of_the_wrong_size_is_an_error() -> None:
    s = scenario()
    trajectory = rollout(s, *clean_controls(s))
    with pytest.raises(EllipsoidError, match=r"trajectory.q: expected shape \(101, 2\)"):
        certify(s, Trajectory(trajectory.t, trajectory.q[:-1], trajectory.X, trajectory.u, trajectory.U))
    three = scenario(
        dimension=3,
        dynamics={"A": np.zeros((3, 3)).tolist(), "B": np.eye(3).tolist()},
        initial={"center": [0, 0, 0], "shape": (0.5 * np.eye(3)).tolist()},
        target=None,
        obstacles=[],
    )
    with pytest.raises(EllipsoidError, match=r"trajectory.q: expected shape \(101, 3\)"):
        certify(three, trajectory)
    with pytest.raises(ValueError, match="substeps"):
        certify(s, trajectory, substeps=0)


def test_an_unchecked_certificate_is_never_certified_and_says_why() -> None:
    s = scenario()
    trajectory = rollout(s, *clean_controls(s))
    full = certify(s, trajectory)
    unchecked = unchecked_certificate(s, trajectory, "certify_result=False")
    assert full.certified and not unchecked.certified
    assert unchecked.terminal_center_error == pytest.approx(full.terminal_center_error, abs=1e-12)
    assert unchecked.reached_target == full.reached_target
    assert all(math.isnan(unchecked.max_violation[k]) for k in CONSTRAINT_KEYS)
    assert unchecked.failures == (
        "certificate not computed (certify_result=False): constraints (3)-(6) unchecked",
    )


def test_closed_form_singular_values_and_eigenvalues_agree_with_lapack() -> None:
    """The certificate's 2 × 2 closed forms, against LAPACK, on random, tiny and near-singular matrices."""
    rng = np.random.default_rng(11)
    X = rng.normal(size=(2000, 2, 2))
    X[:20] *= 1e-8
    X[20:40, 1] = X[20:40, 0] * (1.0 + 1e-12)  # rank one to rounding
    X[40] = 0.0
    expected = np.linalg.svd(X, compute_uv=False)
    assert np.allclose(_singular_values(X), expected, rtol=0.0, atol=1e-14 * np.abs(X).max())
    S = X @ np.swapaxes(X, 1, 2) - 0.3 * np.eye(2)
    assert np.allclose(_smallest_eigenvalues(S), np.linalg.eigvalsh(S)[:, 0], rtol=0.0, atol=1e-14)
    Y = rng.normal(size=(50, 3, 3))  # other sizes go to LAPACK
    assert np.array_equal(_singular_values(Y), np.linalg.svd(Y, compute_uv=False))
