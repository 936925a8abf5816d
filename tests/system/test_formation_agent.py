"""The formation agent as a real process: goals inside the container, hold on stale setpoints, refusals."""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped, PoseWithCovarianceStamped

from ellipsoid_ros.ros import conversions as cv
from tests.support.nodes import CONFIG, Probe

pytestmark = pytest.mark.system

PARAMS = CONFIG / "formation_agent.yaml"
RHO = 0.04


def write_scenario(tmp_path: Path, center: tuple[float, float] = (0.0, 0.0)) -> Path:
    path = tmp_path / "agent_scenario.yaml"
    path.write_text(
        "dimension: 2\n"
        "time: {t0: 0.0, t1: 1.0, steps: 10}\n"
        f"initial: {{center: [{center[0]}, {center[1]}], shape: [[0.5, 0.0], [0.0, 0.5]]}}\n"
    )
    return path


def container(t: float, offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A moving, turning, breathing container (q, X) with σmin(X) ≥ 0.3."""
    angle = 0.8 * t
    W = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    root = np.diag([0.6 + 0.1 * math.sin(t), 0.35])
    return np.array([offset + 0.5 * t, 0.2 * t]), root @ W


def statuses(msg: DiagnosticArray) -> dict[str, tuple[bytes, str, dict[str, str]]]:
    return {s.name: (s.level, s.message, {kv.key: kv.value for kv in s.values}) for s in msg.status}


def last_status(probe: Probe, suffix: str) -> tuple[bytes, str, dict[str, str]] | None:
    for msg in reversed(probe.messages("diagnostics")):
        for name, status in statuses(msg).items():
            if name.endswith(suffix):  # "formation_agent: setpoint", or just ": setpoint"
                return status
    return None


def balls_inside(goals: np.ndarray, q: np.ndarray, X: np.ndarray, rho: float) -> bool:
    """Whether every ball(goal, ρ) lies in E(q, X Xᵀ), by support functions over 720 directions."""
    angles = np.linspace(0.0, 2 * math.pi, 720, endpoint=False)
    L = np.column_stack([np.cos(angles), np.sin(angles)])
    Q = X @ X.T
    h_container = L @ q + np.sqrt(np.einsum("ki,ij,kj->k", L, Q, L))
    return all(np.all(L @ g + rho <= h_container + 1e-9) for g in goals)


@pytest.fixture
def agent(start_node, tmp_path: Path):
    process = start_node(
        "formation_agent",
        PARAMS,
        {
            "scenario": str(write_scenario(tmp_path)),
            "simulate": True,
            "max_speed": 2.0,
            "setpoint_timeout": 0.4,
            "publish_rate": 20.0,
            "diagnostics_rate": 5.0,
            "member_radius": RHO,
            "per_member_topics": True,
        },
    )
    process.wait_for_log("formation_agent ready", timeout=40)
    return process


def test_goals_inside_container_hold_when_stale_and_resume(agent, probe: Probe) -> None:
    goals = probe.subscribe("formation/goals", PoseArray)
    poses = probe.subscribe("formation/poses", PoseArray)
    member_goal = probe.subscribe("member_2/goal", PoseStamped)
    probe.subscribe("diagnostics", DiagnosticArray)

    # Before any setpoint the agent holds the scenario's initial container; the simulated members start there.
    probe.wait_for(lambda: poses and goals, 20, "initial goals and poses")
    q0, X0 = np.zeros(2), 0.5 * np.eye(2)
    initial = cv.points_from_pose_array(poses[0].msg, 2, "map")
    assert initial.shape == (4, 2)
    assert balls_inside(initial, q0, X0, RHO)

    # Stream setpoints of a moving container far away (offset 5): goals must lie inside the
    # container of one of the setpoints sent so far, with their safety spheres.
    sent: list[tuple[np.ndarray, np.ndarray]] = []
    t_start = time.monotonic()

    def next_setpoint() -> PoseWithCovarianceStamped:
        q, X = container(time.monotonic() - t_start, offset=5.0)
        sent.append((q, X))
        return cv.pose_covariance_from_container(q, X, "map")

    timer = probe.publish_periodically("container/setpoint", next_setpoint, 0.05)
    n_before = len(goals)
    probe.wait_for(lambda: len(goals) >= n_before + 30, 10, "30 goal sets while setpoints stream")
    following = [cv.points_from_pose_array(r.msg, 2, "map") for r in goals[n_before + 2 :]]
    following = [g for g in following if g[:, 0].min() > 3.0]  # sets computed from streamed setpoints
    assert len(following) >= 20
    for g in following:
        assert any(balls_inside(g, q, X, RHO) for q, X in sent[-200:]), "a goal set outside every container"
    assert len(member_goal) > 0

    # The simulated members start 5 m away and may move at 2 m/s: they cannot arrive in under ~2.3 s.
    def arrived() -> bool:
        if not poses or not goals:
            return False
        p = cv.points_from_pose_array(poses[-1].msg, 2)
        return float(np.max(np.linalg.norm(p - cv.points_from_pose_array(goals[-1].msg, 2), axis=1))) < 0.2

    probe.wait_for(arrived, 15, "simulated members at their goals")
    travel = time.monotonic() - t_start
    assert travel >= 0.9 * (5.0 - 0.6) / 2.0, f"members moved faster than max_speed ({travel:.2f} s)"
    steps = [
        np.max(
            np.linalg.norm(cv.points_from_pose_array(b.msg, 2) - cv.points_from_pose_array(a.msg, 2), axis=1)
        )
        for a, b in itertools.pairwise(poses)
    ]
    assert max(steps) <= 2.0 * 0.5 + 1e-9  # per-tick step bounded by max_speed · (dt clamped to 0.5 s)

    # Setpoints stop: the agent reports it and holds the last goals.
    timer.cancel()
    probe.wait_for(lambda: (s := last_status(probe, ": setpoint")) and s[2]["holding"] == "true", 10, "stale")
    agent.wait_for_log("holding the last goals")
    level, message, _values = last_status(probe, ": setpoint")
    assert level == cv.DIAGNOSTIC_LEVELS["WARN"] and "holding" in message
    held_from = len(goals)
    probe.wait_for(lambda: len(goals) >= held_from + 10, 5, "goals while holding")
    held = [cv.points_from_pose_array(r.msg, 2) for r in goals[held_from - 1 :]]
    for g in held[1:]:
        np.testing.assert_array_equal(g, held[0])
    q_last, X_last = sent[-1]
    assert balls_inside(held[0], q_last, X_last, RHO)

    # Setpoints come back somewhere else: it follows them again.
    q_new, X_new = np.array([-3.0, 1.0]), np.array([[0.5, 0.1], [0.0, 0.4]])
    timer2 = probe.publish_periodically(
        "container/setpoint", lambda: cv.pose_covariance_from_container(q_new, X_new, "map"), 0.05
    )

    def resumed() -> bool:
        s = last_status(probe, ": setpoint")
        g = cv.points_from_pose_array(goals[-1].msg, 2)
        return bool(
            s and s[2]["holding"] == "false" and s[0] == cv.DIAGNOSTIC_LEVELS["OK"] and g[:, 0].max() < 0
        )

    probe.wait_for(resumed, 10, "following setpoints again")
    assert balls_inside(cv.points_from_pose_array(goals[-1].msg, 2), q_new, X_new, RHO)
    agent.wait_for_log("setpoints are back")
    assert int(last_status(probe, ": setpoint")[2]["stale_events"]) == 1
    timer2.cancel()


def test_bad_setpoints_refused_counted_and_last_good_state_kept(agent, probe: Probe) -> None:
    goals = probe.subscribe("formation/goals", PoseArray)
    probe.subscribe("diagnostics", DiagnosticArray)
    probe.wait_for_subscribers("container/setpoint")
    good = cv.pose_covariance_from_container(np.array([2.0, 0.0]), 0.5 * np.eye(2), "map")
    probe.publish("container/setpoint", good)
    probe.wait_for(
        lambda: goals and cv.points_from_pose_array(goals[-1].msg, 2)[:, 0].min() > 1.0, 10, "goals"
    )
    reference = cv.points_from_pose_array(goals[-1].msg, 2)

    nan_msg = cv.pose_covariance_from_container(np.array([9.0, 0.0]), 0.5 * np.eye(2), "map")
    nan_msg.pose.covariance[0] = math.nan
    wrong_frame = cv.pose_covariance_from_container(np.array([9.0, 0.0]), 0.5 * np.eye(2), "odom")
    zero = cv.pose_covariance_from_container(np.array([9.0, 0.0]), 0.5 * np.eye(2), "map")
    zero.pose.covariance[:] = 0.0
    for msg in (nan_msg, wrong_frame, zero, nan_msg):
        probe.publish("container/setpoint", msg)

    def counted() -> Any:
        s = last_status(probe, ": setpoint")
        return s if s and s[2].get("refused_total") == "4" else None

    _level, _, values = probe.wait_for(counted, 10, "4 refusals in diagnostics")
    assert values["refused_frame"] == "1" and values["refused_geometry"] == "3"
    assert "container/setpoint" in values["last_refusal"]
    # one log line per kind within the rate-limit period, not one per message
    log = agent.log()
    assert log.count("refused: container/setpoint.covariance") == 1
    assert log.count("refused: container/setpoint: frame_id 'odom' is not 'map'") == 1
    assert agent.running
    n = len(goals)
    probe.wait_for(lambda: len(goals) >= n + 3, 5, "goals after the bad messages")
    np.testing.assert_array_equal(cv.points_from_pose_array(goals[-1].msg, 2), reference)


def test_set_parameters_validated(agent, probe: Probe) -> None:
    probe.subscribe("diagnostics", DiagnosticArray)
    (bad,) = probe.set_parameters("formation_agent", {"setpoint_timeout": -1.0})
    assert not bad.successful and "setpoint_timeout" in bad.reason and ">" in bad.reason
    (wrong_type,) = probe.set_parameters("formation_agent", {"max_speed": "fast"})
    assert not wrong_type.successful and "max_speed" in wrong_type.reason
    (read_only,) = probe.set_parameters("formation_agent", {"dimension": 3})
    assert not read_only.successful
    agent.wait_for_log("refused set_parameters: parameter 'setpoint_timeout'")

    # a good change is applied: a member radius too big for r_min makes the safety check warn
    (ok,) = probe.set_parameters("formation_agent", {"member_radius": 0.3})
    assert ok.successful
    probe.wait_for(
        lambda: (s := last_status(probe, ": safety")) and s[2]["safety_ok"] == "false", 10, "safety warning"
    )
    level, message, values = last_status(probe, ": safety")
    assert level == cv.DIAGNOSTIC_LEVELS["WARN"] and "r_min" in message
    assert float(values["required_r_min"]) > float(values["r_min"])
    agent.wait_for_log("safety check: r_min 0.2 is below")
    assert agent.running


def test_bad_parameters_refuse_to_start(start_node, tmp_path: Path) -> None:
    bad_scenario = tmp_path / "bad.yaml"
    bad_scenario.write_text("dimension: 2\ntime: {t1: 1.0, steps: 10}\ninitial: {center: [0.0]}\n")
    cases = {
        "member_radius": ({"member_radius": -0.1}, r"parameter 'member_radius': expected a number >= 0"),
        "layout": (
            {"layout": [0.5, 0.0, 0.0, 0.5, 0.1]},
            r"parameter 'layout': expected a multiple of dimension",
        ),
        "outside": (
            {"member_count": 2, "layout": [1.5, 0.0, 0.0, 0.5]},
            r"parameter 'layout': member 0 is outside",
        ),
        "dimension": ({"dimension": 4}, r"parameter 'dimension': expected one of 2, 3"),
        "scenario": ({"scenario": str(bad_scenario)}, r"parameter 'scenario': bad.yaml: initial.center"),
    }
    processes = {
        name: (start_node("formation_agent", PARAMS, p, label=name), pattern)
        for name, (p, pattern) in cases.items()
    }
    for name, (process, pattern) in processes.items():
        assert process.wait_exit(40) == 2, f"{name}: {process.log_tail()}"
        process.wait_for_log(pattern, timeout=1)
        error_lines = [line for line in process.log().splitlines() if "ERROR" in line]
        assert len(error_lines) == 1 and "Traceback" not in process.log(), process.log()


def test_with_the_real_planner_killing_it_makes_the_agent_hold_and_a_restart_recovers(
    start_node, probe: Probe
) -> None:
    setpoints = probe.subscribe("container/setpoint", PoseWithCovarianceStamped)
    goals = probe.subscribe("formation/goals", PoseArray)
    probe.subscribe("diagnostics", DiagnosticArray)
    agent = start_node("formation_agent", PARAMS, {"setpoint_timeout": 0.5, "diagnostics_rate": 5.0})
    planner = start_node("planner", CONFIG / "planner.yaml", label="planner_first")
    agent.wait_for_log("formation_agent ready", timeout=40)
    probe.wait_for(
        lambda: len(setpoints) >= 20 and len(goals) >= 20, 30, "setpoints and goals from the planner"
    )

    def holding(since: float) -> bool:
        """The planner's diagnostics received after ``since`` (monotonic) say it holds the target.

        Then its container no longer moves. (The goals are checked against the setpoints this probe
        received; while the container moves, a setpoint the probe missed under load would leave the
        goal set made from it unmatched.)
        """
        for received in reversed(probe.received.get("diagnostics", [])):
            if received.t < since:
                return False
            for name, status in statuses(received.msg).items():
                if name.endswith(": planner"):
                    return status[2].get("phase") == "holding"
        return False

    def following(since: int) -> bool:
        """Every goal set after index ``since`` lies, with its spheres, in a container the planner sent."""
        containers = [cv.ellipsoid_from_pose_covariance(r.msg, 2, "map") for r in setpoints[-300:]]
        sets = [cv.points_from_pose_array(r.msg, 2, "map") for r in goals[since:]]
        return all(any(balls_inside(g, q, X, RHO) for q, X in containers) for g in sets)

    started = time.monotonic()
    probe.wait_for(lambda: holding(started), 30, "the planner holding the target")
    n = len(goals)
    probe.wait_for(lambda: len(goals) >= n + 10, 5, "goals while the planner holds")
    assert following(len(goals) - 10)
    planner.kill()  # SIGKILL: no goodbye
    probe.wait_for(
        lambda: (s := last_status(probe, "formation_agent: setpoint")) and s[2]["holding"] == "true",
        10,
        "hold",
    )
    agent.wait_for_log("holding the last goals")
    held = cv.points_from_pose_array(goals[-1].msg, 2)
    n = len(goals)
    probe.wait_for(lambda: len(goals) >= n + 5, 5, "goals while holding")
    np.testing.assert_array_equal(cv.points_from_pose_array(goals[-1].msg, 2), held)

    n_setpoints = len(setpoints)
    restarted = time.monotonic()
    start_node("planner", CONFIG / "planner.yaml", label="planner_again")
    probe.wait_for(
        lambda: (s := last_status(probe, "formation_agent: setpoint")) and s[2]["holding"] == "false",
        30,
        "resume",
    )
    probe.wait_for(lambda: len(setpoints) >= n_setpoints + 20, 10, "setpoints from the new planner")
    probe.wait_for(lambda: holding(restarted), 30, "the new planner holding")
    n = len(goals)
    probe.wait_for(lambda: len(goals) >= n + 10, 5, "goals after the restart")
    assert following(n)
    assert agent.running
