"""The benchmark's scenarios: the repository's scenario files and deterministic generated ones.

Everything here is built through :func:`ellipsoid_ros.core.scenario.scenario_from_dict`,
so the generated scenarios pass the same validation as a user's file.

* ``paper``: ``config/scenarios/paper_obstacle.yaml`` (2-D, one obstacle, N = 100).
* ``3d``: ``config/scenarios/example_3d.yaml`` (3-D, one obstacle).
* ``obstacles_K`` (K = 1, 5, 20): the paper's container, start and target
  (``(0, 0) → (4, 4)``) with K ellipsoidal obstacles drawn with a fixed seed:
  semi-axes in ``[0.1, 0.25]``, random orientation, centres in a band around the
  straight path (half-width 0.35 for one obstacle, 3.2 for twenty), each at
  least ``r_b + r_max + δ + 0.1`` from the start and the target, and every pair
  of obstacles far enough apart (enclosing balls ``2 r_min + 2δ + 0.1`` apart)
  that the container, shrunk to its smallest size, fits between them. So every
  generated scenario has a collision-free corridor (feasible), though not
  necessarily a straight one.

For the constrained method the obstacle reward is switched off (``γ_b = 0``,
MATH §6), so that ``J_h`` — the number both solvers are compared on — is the same
function for both.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ellipsoid_ros.core.results import Trajectory
from ellipsoid_ros.core.scenario import Obstacle, Scenario, scenario_from_dict

REPO = Path(__file__).resolve().parents[1]
SCENARIO_DIR = REPO / "config" / "scenarios"

#: How far the into-the-path warm starts move the obstacle towards the previous path.
INTO_PATH = 0.02

#: Used when the repository's file is missing (the values of ARCHITECTURE's schema example).
_PAPER_FALLBACK: dict[str, Any] = {
    "name": "paper_obstacle",
    "dimension": 2,
    "time": {"t0": 0.0, "t1": 1.0, "steps": 100},
    "dynamics": {"A": [[0, 0], [0, 0]], "B": [[1, 0], [0, 1]]},
    "initial": {"center": [0, 0], "shape": [[0.5, 0], [0, 0.5]]},
    "target": {
        "center": [4, 4],
        "configuration": [[0.36, 0], [0, 0.16]],
        "tolerance": {"center": 0.05, "configuration": 0.05},
    },
    "obstacles": [{"name": "rock", "center": [2.0, 2.6], "configuration": [[0.09, 0], [0, 0.25]]}],
    "constraints": {"mu": 12.0, "nu": 5.0, "r_min": 0.2, "r_max": 0.7, "delta": 0.05},
    "weights": {
        "alpha": 1.0,
        "beta": 1.0,
        "gamma_obstacle": 6.0,
        "gamma_shape": 0.0,
        "lambda_center": 1000.0,
        "lambda_shape": 1000.0,
    },
    "method": "paper",
    "integrator": "zoh",
}


def _load_dict(name: str, fallback: dict[str, Any] | None = None) -> tuple[dict[str, Any], str]:
    path = SCENARIO_DIR / f"{name}.yaml"
    if path.exists():
        return yaml.safe_load(path.read_text(encoding="utf-8")), str(path.relative_to(REPO))
    if fallback is None:
        raise FileNotFoundError(f"{path} is missing and has no built-in fallback")
    return copy.deepcopy(fallback), f"built-in copy of ARCHITECTURE's example ({name}.yaml missing)"


def _build(data: dict[str, Any], label: str) -> Scenario:
    return scenario_from_dict(data, label, default_name=str(data.get("name", label)))


def _constrained(data: dict[str, Any]) -> dict[str, Any]:
    data = copy.deepcopy(data)
    data["method"] = "constrained"
    data["integrator"] = "zoh"
    data.setdefault("weights", {})["gamma_obstacle"] = 0.0
    for ob in data.get("obstacles") or []:
        ob["gamma"] = 0.0
    return data


def paper_data() -> tuple[dict[str, Any], str]:
    """The paper scenario as a mapping, and where it came from."""
    return _load_dict("paper_obstacle", _PAPER_FALLBACK)


def paper(method: str = "paper", steps: int | None = None) -> Scenario:
    """``paper_obstacle.yaml``; ``method="constrained"`` switches the obstacle reward off."""
    data, _ = paper_data()
    data = _constrained(data) if method == "constrained" else copy.deepcopy(data)
    if steps is not None:
        data["time"]["steps"] = int(steps)
    return _build(data, "paper_obstacle")


def three_d(method: str = "paper", steps: int | None = None) -> Scenario:
    """``example_3d.yaml`` (3-D)."""
    data, _ = _load_dict("example_3d")
    data = _constrained(data) if method == "constrained" else copy.deepcopy(data)
    if steps is not None:
        data["time"]["steps"] = int(steps)
    return _build(data, "example_3d")


def _rotation(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def generated_obstacles(count: int, seed: int = 20260, steps: int | None = None) -> Scenario:
    """The paper's container and target with ``count`` seeded obstacles (constrained, ``γ_b = 0``).

    Deterministic for a given ``(count, seed)``; raises if the rejection sampler
    cannot place them (it can for the counts used here).
    """
    data, _ = paper_data()
    data = _constrained(data)
    data["name"] = f"obstacles_{count}"
    if steps is not None:
        data["time"]["steps"] = int(steps)
    c = data["constraints"]
    r_max, r_min, delta = float(c["r_max"]), float(c["r_min"]), float(c["delta"])
    q0 = np.array(data["initial"]["center"], dtype=float)
    qT = np.array(data["target"]["center"], dtype=float)
    axis = (qT - q0) / np.linalg.norm(qT - q0)
    normal = np.array([-axis[1], axis[0]])
    length = float(np.linalg.norm(qT - q0))
    rng = np.random.default_rng(seed + count)
    spread = 0.35 if count == 1 else min(3.2, 0.6 + 0.13 * count)  # wider band for more obstacles
    placed: list[tuple[np.ndarray, float, np.ndarray]] = []
    attempts = 0
    while len(placed) < count:
        attempts += 1
        if attempts > 200_000:
            raise RuntimeError(f"could not place {count} obstacles (seed {seed})")
        radii = rng.uniform(0.1, 0.25, size=2)
        R = _rotation(rng.uniform(0.0, math.pi))
        Qb = (R * radii**2) @ R.T
        Qb = 0.5 * (Qb + Qb.T)
        rb = float(radii.max())
        center = q0 + rng.uniform(0.15, 0.85) * length * axis + rng.uniform(-spread, spread) * normal
        if min(np.linalg.norm(center - q0), np.linalg.norm(center - qT)) < rb + r_max + delta + 0.1:
            continue
        if any(np.linalg.norm(center - c2) < rb + r2 + 2 * r_min + 2 * delta + 0.1 for c2, r2, _ in placed):
            continue
        placed.append((center, rb, Qb))
    data["obstacles"] = [
        {
            "name": f"gen_{i}",
            "center": [round(float(v), 6) for v in center],
            "configuration": [[float(v) for v in row] for row in Qb],
            "gamma": 0.0,
        }
        for i, (center, _, Qb) in enumerate(placed)
    ]
    return _build(data, data["name"])


def moved_obstacle(scenario: Scenario, index: int = 0, shift: float = 0.15) -> Scenario:
    """Perturbation for warm starts: obstacle ``index`` moved by ``shift`` across the straight path."""
    target = scenario.require_target()
    axis = target.center - scenario.q0
    axis = axis / np.linalg.norm(axis)
    direction = np.zeros(scenario.n)
    direction[0], direction[1] = -axis[1], axis[0]
    obstacles = list(scenario.obstacles)
    ob = obstacles[index]
    obstacles[index] = Obstacle(
        center=ob.center + shift * direction,
        configuration=ob.configuration,
        velocity=ob.velocity,
        gamma=ob.gamma,
        name=ob.name,
    )
    return scenario.replace(obstacles=tuple(obstacles))


def added_obstacle(scenario: Scenario, radius: float = 0.15) -> Scenario:
    """Perturbation for warm starts: a round obstacle added near the straight path.

    The candidate place closest to the path (offsets 0.1 … 1.0 across it, at 25–80 %
    of its length, nearest 65 % first) that keeps the same spacing rules as :func:`generated_obstacles`
    (clear of the start, the target and, by a container's smallest width, of every
    other obstacle), so the perturbed problem stays feasible.
    """
    target = scenario.require_target()
    c = scenario.constraints
    r_max = c.r_max if math.isfinite(c.r_max) else 1.0
    axis = target.center - scenario.q0
    length = float(np.linalg.norm(axis))
    axis = axis / length
    normal = np.zeros(scenario.n)
    normal[0], normal[1] = -axis[1], axis[0]
    candidates = [
        (abs(offset), abs(fraction - 0.65), fraction, offset)
        for fraction in np.arange(0.25, 0.80, 0.05)
        for offset in np.arange(-1.0, 1.01, 0.1)
        if abs(offset) >= 0.1  # near the path, not on it: the warm start must bend, not reverse
    ]
    for _, _, fraction, offset in sorted(candidates):
        center = scenario.q0 + fraction * length * axis + offset * normal
        ends = min(np.linalg.norm(center - scenario.q0), np.linalg.norm(center - target.center))
        if ends < radius + r_max + c.delta + 0.1:
            continue
        gap = radius + 2 * c.r_min + 2 * c.delta + 0.1
        if all(
            np.linalg.norm(center - ob.center) >= gap + math.sqrt(np.linalg.eigvalsh(ob.configuration)[-1])
            for ob in scenario.obstacles
        ):
            new = Obstacle(
                center=center,
                configuration=radius**2 * np.eye(scenario.n),
                velocity=np.zeros(scenario.n),
                gamma=0.0,
                name="added",
            )
            return scenario.replace(obstacles=(*scenario.obstacles, new))
    raise RuntimeError(f"{scenario.name}: no free place near the path for an added obstacle")


def describe(scenario: Scenario) -> dict[str, Any]:
    """A small JSON-able description for the results files."""
    return {
        "name": scenario.name,
        "dimension": scenario.n,
        "steps": scenario.steps,
        "obstacles": len(scenario.obstacles),
        "method": scenario.method,
    }


def shifted(scenario: Scenario, trajectory: Trajectory, k: int) -> tuple[Scenario, Trajectory]:
    """The replan ``k`` steps in: the problem from ``trajectory``'s state at step ``k`` on (same ``t1``,
    obstacles where they are then), and the tail of ``trajectory`` as its initial guess."""
    t_k = float(trajectory.t[k])
    obstacles = tuple(
        Obstacle(
            center=ob.center_at(t_k, scenario.t0),
            configuration=ob.configuration,
            velocity=ob.velocity,
            gamma=ob.gamma,
            name=ob.name,
        )
        for ob in scenario.obstacles
    )
    later = scenario.replace(
        t0=t_k, steps=scenario.steps - k, q0=trajectory.q[k], X0=trajectory.X[k], obstacles=obstacles
    )
    tail = Trajectory(
        t=trajectory.t[k:], q=trajectory.q[k:], X=trajectory.X[k:], u=trajectory.u[k:], U=trajectory.U[k:]
    )
    return later, tail
