"""Node helpers in-process: parameter validation, the refusal log, topic QoS, path resolution."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

from ellipsoid_ros.core.errors import ParameterError
from ellipsoid_ros.ros import node_support as ns

SPECS = [
    ns.ParameterSpec("rate", 10.0, "Hz", ns.greater_than(0.0)),
    ns.ParameterSpec("count", 3, "members", ns.at_least(1), read_only=True),
    ns.ParameterSpec("mode", "paper", "method", ns.one_of("paper", "constrained")),
    ns.ParameterSpec("flag", False, "a switch"),
    ns.ParameterSpec("layout", [], "flat list"),
    ns.ParameterSpec("low", 0.1, "lower bound", ns.at_least(0.0)),
    ns.ParameterSpec("high", 1.0, "upper bound", ns.at_least(0.0)),
]


def _order(values: dict) -> str | None:
    return (
        None
        if values["low"] <= values["high"]
        else f"parameter 'low': greater than high ({values['high']:g})"
    )


@pytest.fixture
def context():
    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


def make_node(context: Context, overrides: dict | None = None) -> Node:
    return Node(
        "node_support_test",
        context=context,
        parameter_overrides=[Parameter(k, value=v) for k, v in (overrides or {}).items()],
    )


def test_defaults_and_overrides_are_coerced(context: Context) -> None:
    node = make_node(context, {"rate": 5, "layout": [0.5, 1.0], "mode": "constrained"})
    try:
        params = ns.Parameters(node, SPECS, _order)
        assert params["rate"] == 5.0 and isinstance(params["rate"], float)  # YAML's 5 for 5.0 is fine
        assert params["layout"] == [0.5, 1.0] and params["mode"] == "constrained" and params["count"] == 3
    finally:
        node.destroy_node()


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"rate": -1.0}, "parameter 'rate': expected a number > 0, got -1.0"),
        ({"rate": "fast"}, "parameter 'rate': expected a number, got 'fast'"),
        ({"rate": float("nan")}, "parameter 'rate': expected a finite number"),
        ({"count": 0}, "parameter 'count': expected a number >= 1"),
        ({"count": 2.5}, "parameter 'count': expected an integer"),
        ({"mode": "fast"}, "parameter 'mode': expected one of 'paper', 'constrained', got 'fast'"),
        ({"flag": 1}, "parameter 'flag': expected a boolean"),
        ({"layout": ["a", "b"]}, "parameter 'layout': expected a list of numbers"),
        ({"low": 2.0}, "parameter 'low': greater than high"),
    ],
)
def test_bad_start_up_values_name_the_parameter(context: Context, overrides: dict, message: str) -> None:
    node = make_node(context, overrides)
    try:
        with pytest.raises(ParameterError) as info:
            ns.Parameters(node, SPECS, _order)
        assert message in str(info.value)
    finally:
        node.destroy_node()


def test_set_parameters_refused_with_reason_and_applied_when_good(context: Context) -> None:
    node = make_node(context)
    changes: list[set[str]] = []
    try:
        params = ns.Parameters(node, SPECS, _order, on_change=changes.append)
        (bad,) = node.set_parameters([Parameter("rate", value=0.0)])
        assert not bad.successful and "parameter 'rate'" in bad.reason
        (cross,) = node.set_parameters([Parameter("low", value=5.0)])
        assert not cross.successful and "greater than high" in cross.reason
        (read_only,) = node.set_parameters([Parameter("count", value=4)])
        assert not read_only.successful
        assert params["rate"] == 10.0 and node.get_parameter("rate").value == 10.0 and changes == []
        (good,) = node.set_parameters([Parameter("rate", value=25)])
        assert good.successful and params["rate"] == 25.0 and changes == [{"rate"}]
    finally:
        node.destroy_node()


class FakeLogger:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def warning(self, line: str) -> None:
        self.lines.append(line)


def test_refusal_log_rate_limits_per_kind_and_counts_all() -> None:
    now = [0.0]
    logger = FakeLogger()
    log = ns.RefusalLog(logger, period=5.0, clock=lambda: now[0])
    assert log.refuse("geometry", "pose: NaN")
    assert not log.refuse("geometry", "pose: NaN")
    assert log.refuse("frame", "pose: frame_id 'odom' is not 'map'")  # another kind logs at once
    now[0] = 6.0
    assert log.refuse("geometry", "pose: zero-size")
    assert logger.lines == [
        "refused: pose: NaN",
        "refused: pose: frame_id 'odom' is not 'map'",
        "refused: pose: zero-size (1 more geometry refusals not logged)",
    ]
    assert log.diagnostic_values() == {
        "refused_total": 4,
        "refused_frame": 1,
        "refused_geometry": 3,
        "last_refusal": "pose: zero-size",
    }


def test_topic_qos_follows_the_architecture_table() -> None:
    for topic in ("obstacles", "target", "/robot1/obstacles"):
        qos = ns.qos_for(topic)
        assert (
            qos.reliability == ReliabilityPolicy.RELIABLE
            and qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
        )
    for topic in (
        "container/setpoint",
        "container/plan",
        "container/markers",
        "formation/goals",
        "diagnostics",
    ):
        qos = ns.qos_for(topic)
        assert qos.reliability == ReliabilityPolicy.RELIABLE and qos.durability == DurabilityPolicy.VOLATILE
    assert ns.qos_for("formation/poses").reliability == ReliabilityPolicy.BEST_EFFORT
    assert ns.qos_for("member_3/goal").reliability == ReliabilityPolicy.RELIABLE
    with pytest.raises(KeyError):
        ns.qos_for("chatter")


def test_resolve_path_cwd_then_package(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "local.yaml").write_text("x: 1\n")
    assert ns.resolve_path("local.yaml") == Path("local.yaml")
    # not in the cwd: found beside the package (its share folder, or the checkout's config/ link)
    found = ns.resolve_path("config/formation_agent.yaml")
    assert found.is_absolute() and found.is_file()
    assert ns.resolve_path("config/nothing_here.yaml") == Path("config/nothing_here.yaml")
    assert ns.resolve_path(os.fspath(tmp_path / "local.yaml")) == tmp_path / "local.yaml"


def test_errors_from_a_context_shut_down_by_a_signal_count_as_a_stop() -> None:
    """After SIGINT/SIGTERM rclpy's context is down and a take interrupted by the signal raises
    RCLError or pybind11's RuntimeError: a stop. With the context up, or another error, it is not."""
    interrupted = RuntimeError("Unable to convert call argument '0' to Python object")
    assert not rclpy.ok()
    assert ns._is_context_shutdown_error(interrupted)
    assert not ns._is_context_shutdown_error(ValueError("a bug"))
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    try:
        assert not ns._is_context_shutdown_error(interrupted)  # a real fault while running
    finally:
        rclpy.try_shutdown()
