"""Scenario files (ARCHITECTURE "Scenario files") loaded into typed, validated objects.

Every refusal is a :class:`ScenarioError` whose message names the file and the
field, on one line: ``paper.yaml: obstacles[0].configuration: not positive definite``.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .ellipsoid import configuration_from_shape, shape_from_configuration
from .errors import ScenarioError
from .validation import (
    FloatArray,
    check_matrix,
    check_scalar,
    check_shape_factor,
    check_spd,
    check_vector,
)

METHODS = ("paper", "constrained")


class _Loader(yaml.SafeLoader):  # type: ignore[misc]  # PyYAML ships no type hints
    """``yaml.SafeLoader`` that also reads YAML 1.2 floats such as ``1e3`` (YAML 1.1 makes them strings)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)
INTEGRATORS = ("euler", "zoh", "rk4")

_TOP_KEYS = {
    "name",
    "description",
    "dimension",
    "time",
    "dynamics",
    "initial",
    "target",
    "obstacles",
    "constraints",
    "weights",
    "method",
    "integrator",
    "frame_id",
}


@dataclass(frozen=True)
class Obstacle:
    """An ellipsoidal obstacle ``E(center + (t − t0)·velocity, configuration)``."""

    center: FloatArray
    configuration: FloatArray
    velocity: FloatArray
    gamma: float
    name: str

    def center_at(self, t: float | FloatArray, t0: float) -> FloatArray:
        """The centre at time(s) ``t``: shape ``(n,)`` for a scalar, ``(len(t), n)`` for an array."""
        dt = np.asarray(t, dtype=np.float64) - t0
        if dt.ndim == 0:
            return self.center + float(dt) * self.velocity
        return self.center[None, :] + dt[:, None] * self.velocity[None, :]

    @property
    def moving(self) -> bool:
        return bool(np.any(self.velocity != 0.0))


@dataclass(frozen=True)
class Target:
    """The target ellipsoid ``E(center, configuration)`` with shape ``X_T`` and the set ``M`` (MATH §3)."""

    center: FloatArray
    configuration: FloatArray
    shape: FloatArray
    tolerance_center: float = 0.05
    tolerance_configuration: float = 0.05


@dataclass(frozen=True)
class Constraints:
    """Constraints (3)–(6): ``‖u‖ ≤ mu``, ``‖U‖_F ≤ nu``, ``r_min ≤ σ(X) ≤ r_max``, clearance ``≥ delta``.

    ``inf`` (or 0 for ``r_min``) means the constraint is absent.
    """

    mu: float = math.inf
    nu: float = math.inf
    r_min: float = 0.0
    r_max: float = math.inf
    delta: float = 0.0


@dataclass(frozen=True)
class Weights:
    """Cost weights of MATH §4 (seed equation 7)."""

    alpha: float = 1.0
    beta: float = 1.0
    gamma_obstacle: float = 0.0
    gamma_shape: float = 0.0
    lambda_center: float = 1000.0
    lambda_shape: float = 1000.0


@dataclass(frozen=True)
class Scenario:
    """One instance of Problem 1 (MATH §3) with its weights and numerical choices.

    Shapes: ``A (n, n)``, ``B (n, m)``, ``q0 (n,)``, ``X0 (n, n)``.
    """

    dimension: int
    t0: float
    t1: float
    steps: int
    A: FloatArray
    B: FloatArray
    q0: FloatArray
    X0: FloatArray
    target: Target | None
    obstacles: tuple[Obstacle, ...] = ()
    constraints: Constraints = field(default_factory=Constraints)
    weights: Weights = field(default_factory=Weights)
    method: str = "paper"
    integrator: str = "zoh"
    frame_id: str = "map"
    name: str = "scenario"
    description: str = ""

    @property
    def n(self) -> int:
        return self.dimension

    @property
    def m(self) -> int:
        return int(self.B.shape[1])

    @property
    def h(self) -> float:
        """The step ``(t1 − t0) / N``."""
        return (self.t1 - self.t0) / self.steps

    @property
    def times(self) -> FloatArray:
        """The grid ``t_k = t0 + k h``, shape ``(N + 1,)``."""
        grid: FloatArray = self.t0 + self.h * np.arange(self.steps + 1, dtype=np.float64)
        return grid

    @property
    def Q0(self) -> FloatArray:
        return configuration_from_shape(self.X0)

    @property
    def X_ref(self) -> FloatArray:
        """The shape reference of the ``γ_X`` term: ``X_T`` (or ``X0`` without a target)."""
        return self.target.shape if self.target is not None else self.X0

    def obstacle_gammas(self) -> FloatArray:
        """``γ_b`` per obstacle, shape ``(n_obstacles,)``."""
        return np.array([o.gamma for o in self.obstacles], dtype=np.float64)

    def replace(self, **changes: Any) -> Scenario:
        """A copy with fields changed (``dataclasses.replace``), re-validated for consistency."""
        new = dataclasses.replace(self, **changes)
        _check_consistent(new, new.name)
        return new

    def require_target(self) -> Target:
        if self.target is None:
            raise ScenarioError(f"{self.name}: target: this operation needs a target")
        return self.target


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario YAML file.

    Raises
    ------
    ScenarioError
        On a missing or unreadable file, bad YAML, or any schema violation; the
        message names the file and the field.
    """
    path = Path(path)
    label = path.name
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read scenario file ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{label}: not a UTF-8 text file") from None
    try:
        data = yaml.load(text, Loader=_Loader)  # a SafeLoader subclass: no arbitrary objects
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise ScenarioError(f"{label}: bad YAML{where}: {problem}") from None
    return scenario_from_dict(data, label, default_name=path.stem)


def scenario_from_dict(data: Any, label: str = "scenario", default_name: str = "scenario") -> Scenario:
    """Validate a scenario given as a mapping (the parsed YAML)."""

    def fail(field_name: str, message: str) -> ScenarioError:
        return ScenarioError(f"{label}: {field_name}: {message}")

    class _FileScenarioError(ScenarioError):
        """The check_* helpers put the field first; this puts the file label before it."""

        def __init__(self, message: str) -> None:
            super().__init__(f"{label}: {message}")

    if not isinstance(data, Mapping):
        raise ScenarioError(f"{label}: expected a mapping at the top level, got {type(data).__name__}")
    unknown = sorted(set(map(str, data)) - _TOP_KEYS)
    if unknown:
        raise fail(unknown[0], f"unknown key (expected one of {', '.join(sorted(_TOP_KEYS))})")

    def section(key: str, required: bool = True) -> Mapping[str, Any]:
        if key not in data or data[key] is None:
            if required:
                raise fail(key, "missing")
            return {}
        value = data[key]
        if not isinstance(value, Mapping):
            raise fail(key, f"expected a mapping, got {type(value).__name__}")
        return value

    def need(mapping: Mapping[str, Any], key: str, where: str) -> Any:
        if key not in mapping or mapping[key] is None:
            raise fail(f"{where}.{key}", "missing")
        return mapping[key]

    def only(mapping: Mapping[str, Any], allowed: set[str], where: str) -> None:
        extra = sorted(set(map(str, mapping)) - allowed)
        if extra:
            raise fail(f"{where}.{extra[0]}", f"unknown key (expected one of {', '.join(sorted(allowed))})")

    if "dimension" not in data:
        raise fail("dimension", "missing")
    dim_value = data["dimension"]
    if isinstance(dim_value, bool) or not isinstance(dim_value, int) or dim_value < 2:
        raise fail("dimension", f"expected an integer >= 2, got {dim_value!r}")
    n = int(dim_value)

    time_s = section("time")
    only(time_s, {"t0", "t1", "steps"}, "time")
    t0 = check_scalar(time_s.get("t0", 0.0), "time.t0", error=_FileScenarioError)
    t1 = check_scalar(need(time_s, "t1", "time"), "time.t1", error=_FileScenarioError)
    if not t1 > t0:
        raise fail("time.t1", f"must be greater than time.t0 ({t0:g}), got {t1:g}")
    steps_value = need(time_s, "steps", "time")
    if isinstance(steps_value, bool) or not isinstance(steps_value, int) or steps_value < 1:
        raise fail("time.steps", f"expected a positive integer, got {steps_value!r}")

    dyn = section("dynamics", required=False)
    only(dyn, {"A", "B"}, "dynamics")
    A = check_matrix(dyn.get("A", np.zeros((n, n))), "dynamics.A", (n, n), error=_FileScenarioError)
    B = check_matrix(dyn.get("B", np.eye(n)), "dynamics.B", (n, None), error=_FileScenarioError)
    if B.shape[1] < 1:
        raise fail("dynamics.B", f"expected shape ({n}, m) with m >= 1, got {B.shape}")

    init = section("initial")
    only(init, {"center", "shape", "configuration"}, "initial")
    q0 = check_vector(need(init, "center", "initial"), "initial.center", n, error=_FileScenarioError)
    if ("shape" in init) == ("configuration" in init):
        raise fail("initial", "give exactly one of 'shape' (X0) or 'configuration' (Q0)")
    if "shape" in init:
        X0 = check_shape_factor(init["shape"], "initial.shape", n, error=_FileScenarioError)
    else:
        X0 = shape_from_configuration(
            check_spd(init["configuration"], "initial.configuration", n, error=_FileScenarioError)
        )

    target: Target | None = None
    if data.get("target") is not None:
        tgt = section("target")
        only(tgt, {"center", "configuration", "attitude", "tolerance"}, "target")
        qT = check_vector(need(tgt, "center", "target"), "target.center", n, error=_FileScenarioError)
        QT = check_spd(
            need(tgt, "configuration", "target"), "target.configuration", n, error=_FileScenarioError
        )
        if tgt.get("attitude") is not None:
            W = check_matrix(tgt["attitude"], "target.attitude", (n, n), error=_FileScenarioError)
            if not np.allclose(W.T @ W, np.eye(n), atol=1e-6) or not np.linalg.det(W) > 0:
                raise fail("target.attitude", "expected a rotation matrix (orthogonal, det +1)")
            XT = shape_from_configuration(QT, W)
        else:
            XT = shape_from_configuration(QT)
        tol = tgt.get("tolerance") or {}
        if not isinstance(tol, Mapping):
            raise fail("target.tolerance", f"expected a mapping, got {type(tol).__name__}")
        only(tol, {"center", "configuration"}, "target.tolerance")
        target = Target(
            center=qT,
            configuration=QT,
            shape=XT,
            tolerance_center=check_scalar(
                tol.get("center", 0.05),
                "target.tolerance.center",
                minimum=0.0,
                strict=True,
                error=_FileScenarioError,
            ),
            tolerance_configuration=check_scalar(
                tol.get("configuration", 0.05),
                "target.tolerance.configuration",
                minimum=0.0,
                strict=True,
                error=_FileScenarioError,
            ),
        )

    w = section("weights", required=False)
    only(w, {f.name for f in dataclasses.fields(Weights)}, "weights")
    weights = Weights(
        alpha=check_scalar(
            w.get("alpha", 1.0), "weights.alpha", minimum=0.0, strict=True, error=_FileScenarioError
        ),
        beta=check_scalar(
            w.get("beta", 1.0), "weights.beta", minimum=0.0, strict=True, error=_FileScenarioError
        ),
        gamma_obstacle=check_scalar(
            w.get("gamma_obstacle", 0.0), "weights.gamma_obstacle", minimum=0.0, error=_FileScenarioError
        ),
        gamma_shape=check_scalar(
            w.get("gamma_shape", 0.0), "weights.gamma_shape", minimum=0.0, error=_FileScenarioError
        ),
        lambda_center=check_scalar(
            w.get("lambda_center", 1000.0),
            "weights.lambda_center",
            minimum=0.0,
            strict=True,
            error=_FileScenarioError,
        ),
        lambda_shape=check_scalar(
            w.get("lambda_shape", 1000.0),
            "weights.lambda_shape",
            minimum=0.0,
            strict=True,
            error=_FileScenarioError,
        ),
    )

    obstacles_data = data.get("obstacles") or []
    if not isinstance(obstacles_data, list):
        raise fail("obstacles", f"expected a list, got {type(obstacles_data).__name__}")
    obstacles = []
    for i, ob in enumerate(obstacles_data):
        where = f"obstacles[{i}]"
        if not isinstance(ob, Mapping):
            raise fail(where, f"expected a mapping, got {type(ob).__name__}")
        only(ob, {"name", "center", "configuration", "velocity", "gamma"}, where)
        name = str(ob.get("name", f"obstacle_{i}"))
        where_named = f"{where}" if "name" not in ob else f"{where} ('{name}')"
        obstacles.append(
            Obstacle(
                center=check_vector(
                    need(ob, "center", where), f"{where_named}.center", n, error=_FileScenarioError
                ),
                configuration=check_spd(
                    need(ob, "configuration", where),
                    f"{where_named}.configuration",
                    n,
                    error=_FileScenarioError,
                ),
                velocity=check_vector(
                    ob.get("velocity", [0.0] * n), f"{where_named}.velocity", n, error=_FileScenarioError
                ),
                gamma=check_scalar(
                    ob.get("gamma", weights.gamma_obstacle),
                    f"{where_named}.gamma",
                    minimum=0.0,
                    error=_FileScenarioError,
                ),
                name=name,
            )
        )

    c = section("constraints", required=False)
    only(c, {"mu", "nu", "r_min", "r_max", "delta"}, "constraints")

    def bound(key: str, default: float, strict: bool) -> float:
        value = c.get(key, default)
        if value is None or (isinstance(value, str) and value.strip().lower() in {"inf", ".inf"}):
            return math.inf
        return check_scalar(
            value, f"constraints.{key}", minimum=0.0, strict=strict, allow_inf=True, error=_FileScenarioError
        )

    constraints = Constraints(
        mu=bound("mu", math.inf, True),
        nu=bound("nu", math.inf, True),
        r_min=check_scalar(c.get("r_min", 0.0), "constraints.r_min", minimum=0.0, error=_FileScenarioError),
        r_max=bound("r_max", math.inf, True),
        delta=check_scalar(c.get("delta", 0.0), "constraints.delta", minimum=0.0, error=_FileScenarioError),
    )
    if constraints.r_min > constraints.r_max:
        raise fail("constraints.r_min", f"greater than r_max ({constraints.r_min:g} > {constraints.r_max:g})")

    method = data.get("method", "paper")
    if method not in METHODS:
        raise fail("method", f"expected one of {', '.join(METHODS)}, got {method!r}")
    integrator = data.get("integrator", "zoh")
    if integrator not in INTEGRATORS:
        raise fail("integrator", f"expected one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    frame_id = data.get("frame_id", "map")
    if not isinstance(frame_id, str) or not frame_id:
        raise fail("frame_id", f"expected a non-empty string, got {frame_id!r}")

    scenario = Scenario(
        dimension=n,
        t0=t0,
        t1=t1,
        steps=int(steps_value),
        A=A,
        B=B,
        q0=q0,
        X0=X0,
        target=target,
        obstacles=tuple(obstacles),
        constraints=constraints,
        weights=weights,
        method=str(method),
        integrator=str(integrator),
        frame_id=frame_id,
        name=str(data.get("name", default_name)),
        description=str(data.get("description", "")),
    )
    _check_consistent(scenario, label)
    return scenario


def _check_consistent(s: Scenario, label: str) -> None:
    """Cross-field checks that also guard :meth:`Scenario.replace`."""
    n = s.dimension
    for name, shape, value in (
        ("A", (n, n), s.A),
        ("B", (n, s.B.shape[1]), s.B),
        ("q0", (n,), s.q0),
        ("X0", (n, n), s.X0),
    ):
        if np.shape(value) != shape:
            raise ScenarioError(f"{label}: {name}: expected shape {shape}, got {np.shape(value)}")
    if s.steps < 1:
        raise ScenarioError(f"{label}: time.steps: expected a positive integer, got {s.steps}")
    if not s.t1 > s.t0:
        raise ScenarioError(f"{label}: time.t1: must be greater than time.t0")
    if s.method not in METHODS:
        raise ScenarioError(f"{label}: method: expected one of {', '.join(METHODS)}, got {s.method!r}")
    if s.integrator not in INTEGRATORS:
        raise ScenarioError(
            f"{label}: integrator: expected one of {', '.join(INTEGRATORS)}, got {s.integrator!r}"
        )
