"""The planner node in-process: parameter validation, and callbacks fed directly (no other process)."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import re
import time
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from visualization_msgs.msg import MarkerArray

from ellipsoid_ros.core.errors import ParameterError
from ellipsoid_ros.core.manoeuvre import same_obstacles
from ellipsoid_ros.core.scenario import load_scenario
from ellipsoid_ros.ros import conversions as conv
from ellipsoid_ros.ros.planner import PlannerNode, build_config, default_values

SCENARIO = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "paper_obstacle.yaml"


def values(**changes: Any) -> dict[str, Any]:
    v = {"scenario": str(SCENARIO), **default_values(load_scenario(SCENARIO))}
    v.update(changes)
    return v


def test_defaults_come_from_the_scenario_file() -> None:
    config = build_config(values())
    scenario = load_scenario(SCENARIO)
    assert config.horizon == pytest.approx(scenario.t1 - scenario.t0)
    assert config.step == pytest.approx(scenario.h)
    assert config.base.weights == scenario.weights
    assert config.base.constraints == scenario.constraints
    assert config.method == "paper" and config.publish_rate == 50.0


def test_overrides_replace_single_fields() -> None:
    config = build_config(values(**{"weights.alpha": 4.0, "constraints.delta": 0.1, "horizon": 5}))
    assert config.base.weights.alpha == 4.0 and config.base.weights.beta == 1.0
    assert config.base.constraints.delta == 0.1 and config.horizon == 5.0


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("publish_rate", 0.0),
        ("publish_rate", "fast"),
        ("horizon", math.nan),
        ("weights.alpha", -1.0),
        ("weights.gamma_obstacle", -0.1),
        ("constraints.r_min", 0.9),  # above r_max 0.7
        ("method", "magic"),
        ("integrator", "leapfrog"),
        ("frame_id", ""),
        ("use_feedback", "yes"),
        ("layout", [0.1, 0.2, 0.3]),  # not 2 per member
        ("tube_markers", -1),
        ("start_settle", -0.5),
        ("solve_time_limit", -1.0),
        ("scenario", "/no/such/scenario.yaml"),
    ],
)
def test_a_bad_value_is_refused_with_its_name(name: str, value: Any) -> None:
    with pytest.raises(ParameterError, match=name.split(".")[-1]):
        build_config(values(**{name: value}))


def test_feedback_needs_a_layout_of_at_least_n_plus_one_members() -> None:
    with pytest.raises(ParameterError, match="layout"):
        build_config(values(use_feedback=True, layout=[0.5, 0.0, -0.5, 0.0]))
    config = build_config(values(use_feedback=True, layout=[0.5, 0.0, -0.5, 0.0, 0.0, 0.5]))
    assert config.use_feedback and len(config.layout) == 6


@contextlib.contextmanager
def running_node(**parameters: Any) -> Iterator[PlannerNode]:
    """A planner node in a context of its own, with these parameter overrides; destroyed after."""
    context = rclpy.context.Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    overrides = [Parameter(name, value=value) for name, value in parameters.items()]
    planner = PlannerNode(context=context, parameter_overrides=overrides)
    try:
        yield planner
    finally:
        planner.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.fixture
def node() -> Iterator[PlannerNode]:
    # start_wait keeps the solver idle: only the callbacks are tested
    with running_node(scenario=str(SCENARIO), start_wait=30.0, solver_process=False) as planner:
        yield planner


def test_a_bad_marker_array_is_refused_whole_and_counted(node: PlannerNode) -> None:
    good = conv.marker_from_ellipsoid(
        np.array([2.0, 2.6]), np.diag([0.09, 0.25]), ns="o", id=0, frame_id="map"
    )
    node._on_obstacles(MarkerArray(markers=[conv.delete_all_marker("map"), good]))
    assert node.diagnostics_values()["obstacles"] == 1
    bad = conv.marker_from_ellipsoid(np.array([1.0, 1.0]), np.eye(2) * 0.1, ns="o", id=1, frame_id="map")
    bad.scale.x = math.nan
    node._on_obstacles(MarkerArray(markers=[conv.delete_all_marker("map"), bad]))
    values = node.diagnostics_values()
    assert values["obstacles"] == 1  # the last good set is kept
    assert values["refused_geometry"] == 1 and values["refused_total"] == 1
    assert "scale" in values["last_refusal"]


def test_a_set_sent_again_through_a_marker_round_trip_is_not_a_change(node: PlannerNode) -> None:
    marker = conv.marker_from_ellipsoid(
        np.array([2.0, 2.6]), np.diag([0.09, 0.25]), ns="o", id=0, frame_id="map"
    )
    node._on_obstacles(MarkerArray(markers=[conv.delete_all_marker("map"), marker]))
    first = dict(node.manoeuvre.obstacles)
    center, Q = node._raw_obstacles[("o", 0)]
    again = conv.marker_from_ellipsoid(center, Q, ns="o", id=0, frame_id="map")
    node._on_obstacles(MarkerArray(markers=[conv.delete_all_marker("map"), again]))
    assert same_obstacles(first, node.manoeuvre.obstacles, node.config.geometry_tolerance)
    moved = conv.marker_from_ellipsoid(center + 0.01, Q, ns="o", id=0, frame_id="map")
    node._on_obstacles(MarkerArray(markers=[conv.delete_all_marker("map"), moved]))
    assert not same_obstacles(first, node.manoeuvre.obstacles, node.config.geometry_tolerance)


def test_diagnostics_keys(node: PlannerNode) -> None:
    values = node.diagnostics_values()
    for key in (
        "phase", "method", "t", "t_final", "plan_id", "plan_started_stamp", "solve_time_s", "replan_time_s",
        "replan_latency_s", "min_clearance", "certified", "reached_target", "obstacles", "replans",
        "replans_failed", "last_failure", "refused_total", "last_refusal",
    ):  # fmt: skip
        assert key in values, key
    assert values["phase"] == "planning"  # the scenario has a target; the first plan waits for obstacles


def test_a_constrained_solve_may_take_solve_time_limit_and_at_most_the_horizon_left(
    node: PlannerNode,
) -> None:
    request = types.SimpleNamespace(t_start=3.0, t_final=3.8)  # 0.8 s left
    assert node.config.solve_time_limit == 0.0 and node._time_limit(request) == pytest.approx(0.8)  # type: ignore[arg-type]
    node.config = dataclasses.replace(node.config, solve_time_limit=0.5)
    assert node._time_limit(request) == 0.5  # type: ignore[arg-type]
    node.config = dataclasses.replace(node.config, solve_time_limit=2.0)
    assert node._time_limit(request) == pytest.approx(0.8)  # type: ignore[arg-type]


def test_a_method_whose_module_is_missing_is_refused_in_diagnostics(monkeypatch: pytest.MonkeyPatch) -> None:
    """As the planner behaved before core/ilqr.py landed: the last good plan is kept and the reason shown."""
    import ellipsoid_ros.ros.planner as planner_module

    def missing(*args: Any, **kwargs: Any) -> Any:
        raise ModuleNotFoundError("No module named 'ellipsoid_ros.core.ilqr'")

    monkeypatch.setattr(planner_module, "solve", missing)
    # solver_process false: the patched solve lives in this process
    with running_node(scenario=str(SCENARIO), start_wait=0.0, solver_process=False) as node:
        deadline = time.monotonic() + 10.0
        while node.diagnostics_values()["replans_failed"] == 0:
            assert time.monotonic() < deadline, "no failed replan reported"
            time.sleep(0.01)  # polling the node's own state; the deadline is the synchronisation
        values = node.diagnostics_values()
        assert "not available" in values["last_failure"] and "ilqr" in values["last_failure"]
        assert values["phase"] == "planning" and values["plan_id"] == -1


def test_a_plan_solved_after_its_horizon_is_reported_and_its_target_not_held(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """A target on the topic with a 0.3 s horizon and a solve that takes 0.8 s (a slow machine)."""
    import yaml

    import ellipsoid_ros.ros.planner as planner_module

    real_solve = planner_module.solve

    def slow(*args: Any, **kwargs: Any) -> Any:
        time.sleep(0.8)
        return real_solve(*args, **kwargs)

    monkeypatch.setattr(planner_module, "solve", slow)
    data = yaml.safe_load(SCENARIO.read_text(encoding="utf-8"))
    del data["target"]
    scenario = tmp_path / "no_target.yaml"
    scenario.write_text(yaml.safe_dump(data), encoding="utf-8")
    parameters = {"scenario": str(scenario), "method": "paper", "horizon": 0.3, "solver_process": False}
    with running_node(**parameters) as node:
        node._on_target(conv.pose_covariance_from_ellipsoid(np.array([2.0, 1.0]), np.eye(2) * 0.2, "map"))
        deadline = time.monotonic() + 10.0
        while node.diagnostics_values()["replans"] == 0:
            assert time.monotonic() < deadline, "no plan accepted"
            node._on_tick()  # the setpoint timer's tick, without spinning the node
            time.sleep(0.02)
        node._on_tick()
        values = node.diagnostics_values()
        assert values["phase"] == "holding" and values["reached_target"] is False
        assert values["holding_target"] is False  # held where it is: no jump to the unflown plan's target
        np.testing.assert_array_equal(np.array(values["center"].split(), dtype=float), [0.0, 0.0])
        err = capfd.readouterr().err
        warning = r"plan 0 took \d+\.\d\d s, longer than the 0\.[23]\d s its horizon had left"
        assert re.search(warning, err), err


def obstacle_set(*extra: tuple[float, float, float]) -> MarkerArray:
    """The scenario's obstacle and balls ``(x, y, radius)``, as one full set on the topic."""
    rock = load_scenario(SCENARIO).obstacles[0]
    markers = [conv.delete_all_marker("map")]
    markers.append(conv.marker_from_ellipsoid(rock.center, rock.configuration, ns="o", id=0, frame_id="map"))
    for i, (x, y, r) in enumerate(extra, start=1):
        markers.append(
            conv.marker_from_ellipsoid(np.array([x, y]), np.eye(2) * r * r, ns="o", id=i, frame_id="map")
        )
    return MarkerArray(markers=markers)


def wait_for(node: PlannerNode, key: str, count: int, timeout: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while node.diagnostics_values()[key] < count:
        assert time.monotonic() < deadline, f"{key} did not reach {count}: {node.diagnostics_values()}"
        time.sleep(0.02)  # polling the node's own state; the deadline is the synchronisation
    return node.diagnostics_values()


def test_a_replan_that_does_not_certify_keeps_the_plan_in_force_while_its_rest_holds(
    monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    """Replans after the first are solved, then marked not certified (as a solve that stalled).

    A far obstacle: the first plan still clears it and is kept (WARN). An obstacle on the first
    plan's path: it no longer holds, and the planner says so at level ERROR, in the log too.
    """
    import ellipsoid_ros.ros.planner as planner_module

    real_solve = planner_module.solve
    solves = []

    def stalling_after_the_first(*args: Any, **kwargs: Any) -> Any:
        solves.append(kwargs)
        result = real_solve(*args, **kwargs)
        if len(solves) == 1:
            return result
        stalled = dataclasses.replace(result.certificate, certified=False, failures=("stalled (test)",))
        return dataclasses.replace(result, certificate=stalled)

    monkeypatch.setattr(planner_module, "solve", stalling_after_the_first)
    parameters = {
        "scenario": str(SCENARIO), "method": "constrained", "horizon": 10.0, "step": 0.1,
        "start_wait": 30.0, "start_subscribers": 0, "solver_process": False,
    }  # fmt: skip
    with running_node(**parameters) as node:
        node._on_obstacles(obstacle_set())
        values = wait_for(node, "replans", 1)
        assert values["certified"] is True and values["plan_id"] == 0
        assert node.status(values)[0] == "OK"

        node._on_obstacles(obstacle_set((-3.0, 5.0, 0.3)))
        values = wait_for(node, "replans_failed", 1)
        assert values["plan_id"] == 0 and values["certified"] is True  # the first plan is kept
        assert values["min_clearance"] >= 0.05  # its rest, checked against both obstacles
        assert values["uncertified_replan"].startswith("plan 1 not certified (stalled (test))")
        assert "keeping plan 0, whose rest still meets (3)-(6)" in values["uncertified_replan"]
        assert node.status(values) == ("WARN", values["uncertified_replan"])
        node._on_obstacles(obstacle_set((-3.0, 5.0, 0.3)))  # the same set again (publishers repeat it)
        assert node.diagnostics_values()["uncertified_replan"]  # still not the kept plan's obstacles

        node._on_obstacles(obstacle_set())  # back to the first plan's obstacles: the verdict is void
        deadline = time.monotonic() + 60.0
        while node.diagnostics_values()["uncertified_replan"]:
            assert time.monotonic() < deadline, node.diagnostics_values()
            time.sleep(0.02)
        values = node.diagnostics_values()
        assert values["plan_id"] == 0 and values["certified"] is True and node.status(values)[0] == "OK"
        assert values["min_clearance"] == node.manoeuvre.plan.result.certificate.min_clearance  # type: ignore[union-attr]

        path = node.manoeuvre.plan.result.trajectory.q  # type: ignore[union-attr]
        x, y = path[len(path) // 2]
        node._on_obstacles(obstacle_set((-3.0, 5.0, 0.3), (float(x), float(y), 0.15)))
        deadline = time.monotonic() + 60.0
        while (
            "breaks (3)-(6) for the current obstacles" not in node.diagnostics_values()["uncertified_replan"]
        ):
            assert time.monotonic() < deadline, node.diagnostics_values()
            time.sleep(0.02)
        values = node.diagnostics_values()
        level, message = node.status(values)
        assert level == "ERROR" and message == values["uncertified_replan"]
        assert (
            values["certified"] is False
        )  # whichever plan is flown, it is not certified for these obstacles
        assert "the rest of plan 0 breaks (3)-(6)" in message
        err = capfd.readouterr().err
        assert "keeping plan 0, whose rest still meets" in err and message in err
    # Each solve had the time its horizon had left (solve_time_limit 0), less than the 10 s horizon.
    assert len(solves) >= 3 and all(0.0 < kwargs["time_limit"] <= 10.0 for kwargs in solves)
