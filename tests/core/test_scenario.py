"""Scenario files (ARCHITECTURE "Scenario files"): the example loads into typed objects, and every bad
file is refused with one line that names the file and the field."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from ellipsoid_ros.core.ellipsoid import polar, spd_sqrt
from ellipsoid_ros.core.errors import ScenarioError
from ellipsoid_ros.core.scenario import Scenario, load_scenario, scenario_from_dict

REPO = Path(__file__).resolve().parents[2]

# The example of ARCHITECTURE.md, verbatim.
EXAMPLE = """\
dimension: 2
time: {t0: 0.0, t1: 1.0, steps: 100}
dynamics: {A: [[0, 0], [0, 0]], B: [[1, 0], [0, 1]]}
initial: {center: [0, 0], shape: [[0.5, 0], [0, 0.5]]}        # X0; or configuration: Q0
target:
  center: [4, 4]
  configuration: [[0.36, 0], [0, 0.16]]                        # Q_T; optional attitude
  tolerance: {center: 0.05, configuration: 0.05}               # eps_q, eps_Q
obstacles:
  - {center: [2.0, 2.6], configuration: [[0.09, 0], [0, 0.25]], velocity: [0, 0]}
constraints: {mu: 12.0, nu: 5.0, r_min: 0.2, r_max: 0.7, delta: 0.05}
weights: {alpha: 1.0, beta: 1.0, gamma_obstacle: 6.0, gamma_shape: 0.0,
          lambda_center: 1000.0, lambda_shape: 1000.0}
method: paper
integrator: zoh
"""


def write(tmp_path: Path, text: str, name: str = "case.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def example() -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load(EXAMPLE)
    return data


def test_architecture_example_loads_into_typed_objects(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, EXAMPLE, "paper.yaml"))
    assert isinstance(s, Scenario)
    assert (s.n, s.m, s.steps) == (2, 2, 100)
    assert s.name == "paper"
    assert s.h == pytest.approx(0.01)
    assert s.times.shape == (101,) and s.times[-1] == pytest.approx(1.0)
    np.testing.assert_array_equal(s.A, np.zeros((2, 2)))
    np.testing.assert_array_equal(s.B, np.eye(2))
    np.testing.assert_array_equal(s.q0, [0.0, 0.0])
    np.testing.assert_array_equal(s.X0, 0.5 * np.eye(2))
    np.testing.assert_allclose(s.Q0, 0.25 * np.eye(2))
    target = s.require_target()
    np.testing.assert_array_equal(target.center, [4.0, 4.0])
    np.testing.assert_allclose(target.shape, np.diag([0.6, 0.4]), atol=1e-15)  # X_T = Q_T^{1/2}
    assert (target.tolerance_center, target.tolerance_configuration) == (0.05, 0.05)
    np.testing.assert_allclose(s.X_ref, target.shape)
    (obstacle,) = s.obstacles
    assert obstacle.name == "obstacle_0" and not obstacle.moving
    assert obstacle.gamma == 6.0  # from weights.gamma_obstacle
    np.testing.assert_array_equal(s.obstacle_gammas(), [6.0])
    c = s.constraints
    assert (c.mu, c.nu, c.r_min, c.r_max, c.delta) == (12.0, 5.0, 0.2, 0.7, 0.05)
    w = s.weights
    assert (w.alpha, w.beta, w.gamma_obstacle, w.gamma_shape) == (1.0, 1.0, 6.0, 0.0)
    assert (w.lambda_center, w.lambda_shape) == (1000.0, 1000.0)
    assert (s.method, s.integrator, s.frame_id) == ("paper", "zoh", "map")
    for array in (s.A, s.B, s.q0, s.X0, target.configuration, obstacle.configuration):
        assert array.dtype == np.float64


@pytest.mark.parametrize("path", sorted((REPO / "config" / "scenarios").glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_scenario_loads(path: Path) -> None:
    s = load_scenario(path)
    assert s.n >= 2 and s.steps >= 1


def test_optional_parts_and_their_defaults() -> None:
    data = example()
    data["initial"] = {"center": [1, 2], "configuration": [[0.5, 0.1], [0.1, 0.3]]}
    theta = 0.4
    W = [[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]]
    data["target"]["attitude"] = W
    data["obstacles"] = [
        {"name": "rock", "center": [2, 2], "configuration": [[0.1, 0], [0, 0.1]], "gamma": 2.5},
        {"center": [0, 3], "configuration": [[0.1, 0], [0, 0.2]], "velocity": [1.0, -0.5]},
    ]
    del data["constraints"]
    del data["weights"]
    del data["dynamics"]
    s = scenario_from_dict(data, "opt.yaml")
    np.testing.assert_allclose(s.X0, spd_sqrt(np.array([[0.5, 0.1], [0.1, 0.3]])))  # symmetric root
    np.testing.assert_allclose(s.X0, s.X0.T)
    Q_T, W_T = polar(s.require_target().shape)
    np.testing.assert_allclose(Q_T, [[0.36, 0], [0, 0.16]], atol=1e-12)
    np.testing.assert_allclose(W_T, W, atol=1e-12)
    rock, moving = s.obstacles
    assert rock.name == "rock" and rock.gamma == 2.5 and moving.gamma == 0.0
    assert moving.moving
    np.testing.assert_allclose(moving.center_at(2.0, s.t0), [2.0, 2.0])
    np.testing.assert_allclose(moving.center_at(np.array([0.0, 1.0]), s.t0), [[0, 3], [1, 2.5]])
    c = s.constraints
    assert (c.mu, c.nu, c.r_min, c.r_max, c.delta) == (math.inf, math.inf, 0.0, math.inf, 0.0)
    np.testing.assert_array_equal(s.A, np.zeros((2, 2)))
    np.testing.assert_array_equal(s.B, np.eye(2))


def test_infinite_bounds_and_exponent_floats_are_read(tmp_path: Path) -> None:
    text = EXAMPLE.replace("mu: 12.0, nu: 5.0", "mu: .inf, nu: null").replace(
        "lambda_center: 1000.0", "lambda_center: 1e3"
    )
    text = text.replace("lambda_shape: 1000.0", "lambda_shape: 2.5E+2")
    s = load_scenario(write(tmp_path, text))
    assert s.constraints.mu == math.inf and s.constraints.nu == math.inf
    assert s.weights.lambda_center == 1000.0 and s.weights.lambda_shape == 250.0


def test_three_dimensional_scenario_with_a_rectangular_input_matrix() -> None:
    data = {
        "dimension": 3,
        "time": {"t1": 2.0, "steps": 10},
        "dynamics": {"A": np.zeros((3, 3)).tolist(), "B": [[1, 0], [0, 1], [0, 0]]},
        "initial": {"center": [0, 0, 0], "shape": np.eye(3).tolist()},
        "target": None,
    }
    s = scenario_from_dict(data)
    assert (s.n, s.m, s.t0, s.target) == (3, 2, 0.0, None)
    with pytest.raises(ScenarioError, match="target: this operation needs a target"):
        s.require_target()


def test_replace_revalidates() -> None:
    s = scenario_from_dict(example(), "paper.yaml")
    assert s.replace(method="constrained").method == "constrained"
    with pytest.raises(ScenarioError, match="method: expected one of paper, constrained, got 'fast'"):
        s.replace(method="fast")
    with pytest.raises(ScenarioError, match=r"q0: expected shape \(2,\)"):
        s.replace(q0=np.zeros(3))


# ----------------------------------------------------------------------------- refusals

Mutation = Callable[[dict[str, Any]], None]


def _set(path: str, value: Any) -> Mutation:
    def mutate(data: dict[str, Any]) -> None:
        *parents, last = path.split("/")
        node: Any = data
        for key in parents:
            node = node[int(key)] if isinstance(node, list) else node[key]
        node[int(last) if isinstance(node, list) else last] = value

    return mutate


def _delete(path: str) -> Mutation:
    def mutate(data: dict[str, Any]) -> None:
        *parents, last = path.split("/")
        node: Any = data
        for key in parents:
            node = node[int(key)] if isinstance(node, list) else node[key]
        del node[last]

    return mutate


REFUSALS: list[tuple[str, Mutation, str]] = [
    # missing keys
    ("missing dimension", _delete("dimension"), "dimension: missing"),
    ("missing time", _delete("time"), "time: missing"),
    ("missing t1", _delete("time/t1"), "time.t1: missing"),
    ("missing steps", _delete("time/steps"), "time.steps: missing"),
    ("missing initial", _delete("initial"), "initial: missing"),
    ("missing initial centre", _delete("initial/center"), "initial.center: missing"),
    ("missing initial shape", _delete("initial/shape"), "initial: give exactly one of 'shape'"),
    ("missing target centre", _delete("target/center"), "target.center: missing"),
    ("missing target configuration", _delete("target/configuration"), "target.configuration: missing"),
    ("missing obstacle centre", _delete("obstacles/0/center"), r"obstacles\[0\].center: missing"),
    # wrong sizes
    (
        "A wrong size",
        _set("dynamics/A", np.zeros((3, 3)).tolist()),
        r"dynamics.A: expected shape \(2, 2\), got \(3, 3\)",
    ),
    ("B wrong rows", _set("dynamics/B", [[1, 0]]), r"dynamics.B: expected shape \(2, n\), got \(1, 2\)"),
    ("B no columns", _set("dynamics/B", [[], []]), r"dynamics.B: expected shape \(2, m\) with m >= 1"),
    (
        "centre too long",
        _set("initial/center", [0, 0, 0]),
        r"initial.center: expected shape \(2,\), got \(3,\)",
    ),
    (
        "obstacle centre scalar",
        _set("obstacles/0/center", 2.0),
        r"obstacles\[0\].center: expected shape \(2,\)",
    ),
    (
        "velocity wrong size",
        _set("obstacles/0/velocity", [1]),
        r"obstacles\[0\].velocity: expected shape \(2,\)",
    ),
    ("ragged matrix", _set("dynamics/A", [[0, 0], [0]]), "dynamics.A: expected numbers"),
    ("text in matrix", _set("dynamics/A", [[0, "x"], [0, 0]]), "dynamics.A: expected numbers"),
    # not symmetric positive definite
    (
        "obstacle not PD",
        _set("obstacles/0/configuration", [[0.09, 0], [0, -0.25]]),
        r"obstacles\[0\].configuration: not positive definite",
    ),
    (
        "named obstacle not PD",
        _set("obstacles/0", {"name": "rock", "center": [2, 2], "configuration": [[1, 2], [2, 1]]}),
        r"obstacles\[0\] \('rock'\).configuration: not positive definite",
    ),
    (
        "target asymmetric",
        _set("target/configuration", [[0.36, 0.1], [0, 0.16]]),
        "target.configuration: not symmetric",
    ),
    (
        "initial configuration singular",
        _set("initial", {"center": [0, 0], "configuration": [[1, 1], [1, 1]]}),
        "initial.configuration: not positive definite",
    ),
    (
        "shape factor reflection",
        _set("initial/shape", [[0.5, 0], [0, -0.5]]),
        "initial.shape: shape factor must have a positive determinant",
    ),
    (
        "attitude not orthogonal",
        _set("target/attitude", [[1, 0.2], [0, 1]]),
        "target.attitude: expected a rotation matrix",
    ),
    (
        "attitude a reflection",
        _set("target/attitude", [[1, 0], [0, -1]]),
        "target.attitude: expected a rotation matrix",
    ),
    # non-finite numbers
    (
        "NaN in shape",
        _set("initial/shape", [[math.nan, 0], [0, 0.5]]),
        "initial.shape: contains a non-finite number",
    ),
    (
        "inf in obstacle centre",
        _set("obstacles/0/center", [math.inf, 0]),
        r"obstacles\[0\].center: contains a non-finite number",
    ),
    ("NaN weight", _set("weights/alpha", math.nan), "weights.alpha: expected a finite number, got nan"),
    ("inf time", _set("time/t1", math.inf), "time.t1: expected a finite number, got inf"),
    ("NaN delta", _set("constraints/delta", math.nan), "constraints.delta: expected a finite number"),
    # negative or zero weights and bounds
    (
        "negative gamma",
        _set("weights/gamma_obstacle", -1.0),
        "weights.gamma_obstacle: expected a number >= 0, got -1",
    ),
    ("zero alpha", _set("weights/alpha", 0.0), "weights.alpha: expected a number > 0, got 0"),
    (
        "negative lambda",
        _set("weights/lambda_shape", -5),
        "weights.lambda_shape: expected a number > 0, got -5",
    ),
    (
        "negative obstacle gamma",
        _set("obstacles/0/gamma", -0.5),
        r"obstacles\[0\].gamma: expected a number >= 0",
    ),
    ("negative mu", _set("constraints/mu", -1.0), "constraints.mu: expected a number > 0, got -1"),
    (
        "zero tolerance",
        _set("target/tolerance/center", 0.0),
        "target.tolerance.center: expected a number > 0",
    ),
    ("weight as text", _set("weights/beta", "heavy"), "weights.beta: expected a number, got 'heavy'"),
    # cross-field and enumerations
    (
        "r_min above r_max",
        _set("constraints/r_min", 0.8),
        r"constraints.r_min: greater than r_max \(0.8 > 0.7\)",
    ),
    ("bad method", _set("method", "fast"), "method: expected one of paper, constrained, got 'fast'"),
    ("bad integrator", _set("integrator", "rk45"), "integrator: expected one of euler, zoh, rk4, got 'rk45'"),
    ("t1 before t0", _set("time/t1", -1.0), r"time.t1: must be greater than time.t0 \(0\), got -1"),
    ("zero steps", _set("time/steps", 0), "time.steps: expected a positive integer, got 0"),
    ("fractional steps", _set("time/steps", 10.5), "time.steps: expected a positive integer, got 10.5"),
    ("dimension one", _set("dimension", 1), "dimension: expected an integer >= 2, got 1"),
    ("dimension text", _set("dimension", "two"), "dimension: expected an integer >= 2, got 'two'"),
    ("empty frame", _set("frame_id", ""), "frame_id: expected a non-empty string"),
    # unknown keys and wrong types
    ("unknown top key", _set("colour", "red"), "colour: unknown key"),
    ("unknown time key", _set("time/dt", 0.01), "time.dt: unknown key"),
    ("unknown obstacle key", _set("obstacles/0/radius", 1.0), r"obstacles\[0\].radius: unknown key"),
    ("unknown tolerance key", _set("target/tolerance/angle", 1.0), "target.tolerance.angle: unknown key"),
    ("section not a mapping", _set("constraints", [1, 2]), "constraints: expected a mapping, got list"),
    ("obstacles not a list", _set("obstacles", {"center": [0, 0]}), "obstacles: expected a list, got dict"),
    ("obstacle not a mapping", _set("obstacles", [3]), r"obstacles\[0\]: expected a mapping, got int"),
]


@pytest.mark.parametrize(
    ("mutation", "message"), [(m, e) for _, m, e in REFUSALS], ids=[r[0] for r in REFUSALS]
)
def test_bad_file_is_refused_with_one_line_naming_the_field(
    tmp_path: Path, mutation: Mutation, message: str
) -> None:
    data = copy.deepcopy(example())
    mutation(data)
    path = write(tmp_path, yaml.safe_dump(data), "bad.yaml")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith("bad.yaml: ")
    assert info.match(message)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("dimension: [2\n", r"bad\.yaml: bad YAML at line 2"),
        ("dimension: 2\n  time: {t1: 1}\n", r"bad\.yaml: bad YAML at line 2"),
        ("a: b: c\n", r"bad\.yaml: bad YAML at line 1"),
        ("- 1\n- 2\n", "bad.yaml: expected a mapping at the top level, got list"),
        ("", "bad.yaml: expected a mapping at the top level, got NoneType"),
    ],
)
def test_bad_yaml_is_refused_with_the_line(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(ScenarioError, match=message) as info:
        load_scenario(write(tmp_path, text, "bad.yaml"))
    assert "\n" not in str(info.value)


def test_unreadable_files_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read scenario file") as info:
        load_scenario(tmp_path / "absent.yaml")
    assert "absent.yaml" in str(info.value)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"dimension: 2\n\xff\xfe\x00")
    with pytest.raises(ScenarioError, match=r"binary\.yaml: not a UTF-8 text file"):
        load_scenario(binary)


def test_scenario_error_is_a_value_error_and_the_label_is_used() -> None:
    data = example()
    data["weights"]["beta"] = -1
    with pytest.raises(ValueError, match=r"^mine: weights\.beta: expected a number > 0, got -1$"):
        scenario_from_dict(data, "mine")
