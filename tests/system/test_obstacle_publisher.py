"""The obstacle publisher as a real process: full sets, late joiners, moving obstacles, parameters."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import Marker, MarkerArray

from ellipsoid_ros.ros import conversions as cv
from tests.support.nodes import CONFIG, Probe

pytestmark = pytest.mark.system

PARAMS = CONFIG / "obstacles.yaml"

SCENARIO = """\
dimension: 2
frame_id: world
time: {t0: 0.0, t1: 1.0, steps: 10}
initial: {center: [0.0, 0.0], shape: [[0.5, 0.0], [0.0, 0.5]]}
obstacles:
  - {name: rock, center: [2.0, 2.6], configuration: [[0.09, 0.0], [0.0, 0.25]]}
  - {name: tilted, center: [-1.0, 0.5], configuration: [[0.2, 0.05], [0.05, 0.1]]}
  - {name: drifter, center: [0.0, -2.0], configuration: [[0.04, 0.0], [0.0, 0.04]], velocity: [0.5, -0.25]}
"""


def write_scenario(tmp_path: Path, text: str = SCENARIO, name: str = "obstacles_scenario.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def check_full_set(msg: MarkerArray) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """DELETEALL first, then one SPHERE per obstacle; returns {id: (center, Q)}."""
    assert msg.markers[0].action == Marker.DELETEALL
    updates, refusals = cv.obstacle_updates(msg, 2, "world")
    assert refusals == []
    assert updates[0].action == cv.DELETE_ALL and all(u.action == cv.SET for u in updates[1:])
    state = cv.apply_obstacle_updates({("old", 7): (np.zeros(2), np.eye(2))}, updates)
    assert {ns for ns, _ in state} == {"rocks"}
    return {i: v for (_, i), v in state.items()}


def test_late_joiner_gets_the_full_set_and_moving_obstacles_move(
    start_node, tmp_path: Path, probe: Probe
) -> None:
    # One set per 20 s: whatever arrives within the first seconds is the set sent at start-up,
    # before the probe subscribed, which only the transient-local history can deliver.
    process = start_node(
        "obstacle_publisher",
        PARAMS,
        {"scenario": str(write_scenario(tmp_path)), "publish_rate": 0.05, "namespace": "rocks"},
    )
    process.wait_for_log("obstacle_publisher ready: 3 obstacles \\(1 moving\\)", timeout=40)
    started = time.monotonic()
    volatile = QoSProfile(
        depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE
    )
    late = probe.subscribe("obstacles", MarkerArray)
    control: list[MarkerArray] = []
    probe.node.create_subscription(MarkerArray, "obstacles", control.append, volatile)
    probe.wait_for(lambda: late, 10, "the transient-local set")
    assert late[0].t - started < 15, "that was a periodic set, not the durable one"
    probe.spin_for(0.5)
    assert control == [], "a volatile late subscriber got the old set: it was not the durable history"
    assert len(late) == 1

    obstacles = check_full_set(late[0].msg)
    assert sorted(obstacles) == [0, 1, 2]
    np.testing.assert_allclose(obstacles[0][0], [2.0, 2.6], atol=1e-12)
    np.testing.assert_allclose(obstacles[0][1], [[0.09, 0.0], [0.0, 0.25]], atol=1e-12)
    np.testing.assert_allclose(obstacles[1][1], [[0.2, 0.05], [0.05, 0.1]], atol=1e-12)
    assert all(m.header.frame_id == "world" for m in late[0].msg.markers)

    # A faster rate (set_parameters) shows the drifter at q_b + (t - t0)·v, t from node start.
    (ok,) = probe.set_parameters("obstacle_publisher", {"publish_rate": 10.0})
    assert ok.successful
    probe.wait_for(lambda: len(late) >= 8, 10, "periodic sets at 10 Hz")
    stamps, drifter = [], []
    for received in late[1:]:
        obstacles = check_full_set(received.msg)
        np.testing.assert_allclose(obstacles[0][0], [2.0, 2.6], atol=1e-12)  # static ones stay
        stamps.append(cv.seconds_from_stamp(received.msg.markers[3].header.stamp))
        drifter.append(obstacles[2][0])
    velocity = (drifter[-1] - drifter[0]) / (stamps[-1] - stamps[0])
    np.testing.assert_allclose(velocity, [0.5, -0.25], atol=5e-3)
    # the first set is at t = t0 and every set is stamped with the instant it shows
    first = cv.seconds_from_stamp(late[0].msg.markers[3].header.stamp)
    np.testing.assert_allclose(check_full_set(late[0].msg)[2][0], [0.0, -2.0], atol=1e-12)
    for stamp, center in zip(stamps, drifter, strict=True):
        np.testing.assert_allclose(center, [0.0, -2.0] + (stamp - first) * np.array([0.5, -0.25]), atol=1e-6)


def test_set_parameters_refused_with_reason(start_node, tmp_path: Path, probe: Probe) -> None:
    process = start_node("obstacle_publisher", PARAMS, {"scenario": str(write_scenario(tmp_path))})
    process.wait_for_log("obstacle_publisher ready", timeout=40)
    (bad_rate,) = probe.set_parameters("obstacle_publisher", {"publish_rate": 0.0})
    assert not bad_rate.successful and "publish_rate" in bad_rate.reason
    (bad_color,) = probe.set_parameters("obstacle_publisher", {"color": [1.0, 0.0]})
    assert not bad_color.successful and "color" in bad_color.reason
    (read_only,) = probe.set_parameters("obstacle_publisher", {"scenario": "other.yaml"})
    assert not read_only.successful
    process.wait_for_log("refused set_parameters: parameter 'publish_rate'")
    assert process.running


def test_bad_parameters_or_scenario_refuse_to_start(start_node, tmp_path: Path) -> None:
    not_spd = write_scenario(
        tmp_path,
        SCENARIO.replace("[[0.09, 0.0], [0.0, 0.25]]", "[[0.09, 0.0], [0.0, -0.25]]"),
        "not_spd.yaml",
    )
    cases = {
        "missing": (
            {"scenario": str(tmp_path / "missing.yaml")},
            r"parameter 'scenario': .*missing.yaml: cannot read",
        ),
        "not_spd": (
            {"scenario": str(not_spd)},
            r"parameter 'scenario': not_spd.yaml: obstacles\[0\] \('rock'\).configuration: not positive",
        ),
        "rate": (
            {"scenario": str(write_scenario(tmp_path)), "publish_rate": -2.0},
            r"parameter 'publish_rate'",
        ),
        "empty": ({"scenario": ""}, r"parameter 'scenario': must not be empty"),
    }
    processes = {
        name: (start_node("obstacle_publisher", PARAMS, p, label=name), pattern)
        for name, (p, pattern) in cases.items()
    }
    for name, (process, pattern) in processes.items():
        assert process.wait_exit(40) == 2, f"{name}: {process.log_tail()}"
        process.wait_for_log(pattern, timeout=1)
        assert "Traceback" not in process.log()
