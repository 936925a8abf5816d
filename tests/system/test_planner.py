"""The planner as a real process (``ellipsoid run planner --params-file config/planner.yaml``).

A probe in the test feeds ``obstacles`` and ``target`` and watches
``container/setpoint`` and ``diagnostics``. Scenarios are written into the
test's folder; the paper's values stretched to a 3 s horizon (``α = β = 9``
keeps ``Γ T² / α`` of the paper's 1 s case, so the Riccati equation does not
escape, MATH §4) give the manoeuvre time to be watched and replanned.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Path as PathMsg
from visualization_msgs.msg import Marker, MarkerArray

from ellipsoid_ros.core.ellipsoid import configuration_from_shape, signed_distance
from ellipsoid_ros.core.manoeuvre import in_target_set
from ellipsoid_ros.core.scenario import load_scenario
from ellipsoid_ros.core.solve import solve
from ellipsoid_ros.ros import conversions as conv
from tests.support.nodes import planner_status

pytestmark = pytest.mark.system

PLANNER_YAML = "config/planner.yaml"
ROCK_Q = [[0.09, 0.0], [0.0, 0.25]]


def write_scenario(folder: Path, name: str = "stretched", target: bool = True, **changes: Any) -> Path:
    data: dict[str, Any] = {
        "name": name,
        "dimension": 2,
        "time": {"t0": 0.0, "t1": 3.0, "steps": 300},
        "dynamics": {"A": [[0.0, 0.0], [0.0, 0.0]], "B": [[1.0, 0.0], [0.0, 1.0]]},
        "initial": {"center": [0.0, 0.0], "shape": [[0.5, 0.0], [0.0, 0.5]]},
        "target": {
            "center": [4.0, 4.0],
            "configuration": [[0.36, 0.0], [0.0, 0.16]],
            "tolerance": {"center": 0.05, "configuration": 0.05},
        },
        "constraints": {"mu": 12.0, "nu": 5.0, "r_min": 0.2, "r_max": 0.7, "delta": 0.05},
        "weights": {"alpha": 9.0, "beta": 9.0, "gamma_obstacle": 6.0, "lambda_center": 1000.0,
                    "lambda_shape": 1000.0},
        "integrator": "zoh",
    }  # fmt: skip
    # No "method": config/planner.yaml sets it (constrained); tests that need the paper method say so.
    if not target:
        del data["target"]
    data.update(changes)
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def obstacle_array(*obstacles: tuple[list[float], list[list[float]]], frame_id: str = "map") -> MarkerArray:
    """A full set: DELETEALL, then one SPHERE per obstacle (ns 'test', ids 0, 1, …)."""
    markers = [conv.delete_all_marker(frame_id)]
    for i, (center, Q) in enumerate(obstacles):
        markers.append(conv.marker_from_ellipsoid(np.array(center), np.array(Q), ns="test", id=i,
                                                  frame_id=frame_id))  # fmt: skip
    return MarkerArray(markers=markers)


def decoded(setpoints: list[Any]) -> list[tuple[float, float, np.ndarray, np.ndarray]]:
    """(receive time, header stamp, q, X) of each setpoint."""
    out = []
    for r in setpoints:
        q, X = conv.ellipsoid_from_pose_covariance(r.msg, 2, "map")
        out.append((r.t, conv.seconds_from_stamp(r.msg.header.stamp), q, X))
    return out


def clearance(q: np.ndarray, X: np.ndarray, center: list[float], Q: list[list[float]]) -> float:
    return signed_distance(q, configuration_from_shape(X), np.array(center), np.array(Q)).value


@pytest.fixture
def watch(probe: Any) -> Any:
    probe.subscribe("container/setpoint", PoseWithCovarianceStamped)
    probe.subscribe("diagnostics", DiagnosticArray)
    return probe


def test_setpoints_arrive_at_the_publish_rate(tmp_path: Path, start_node: Any, watch: Any) -> None:
    scenario = write_scenario(tmp_path)
    planner = start_node("planner", PLANNER_YAML, {"scenario": str(scenario), "start_wait": 0.0})
    setpoints = watch.received["container/setpoint"]
    watch.wait_for(lambda: len(setpoints) >= 5, 30.0, "the first setpoints")
    # The solver process keeps the memory its solves free (glibc, as on these machines).
    planner.wait_for_log(r"solver process heap: freed memory kept \(glibc", 30.0)
    # The probe did not spin while the log was polled: the setpoints of that time wait in its
    # reader's queue (up to the QoS depth) and would all arrive at the window's start, a burst
    # that inflates the rate (111 messages in 2 s once). Take them before the window opens.
    watch.spin_for(0.5)
    first = len(setpoints)
    watch.spin_for(2.0)  # a measuring window, not synchronisation
    window = setpoints[first:]
    times = np.array([r.t for r in window])
    rate = (len(times) - 1) / (times[-1] - times[0])
    median_period = float(np.median(np.diff(times)))
    print(
        f"setpoint rate {rate:.1f} Hz over {len(times)} messages, median period {median_period * 1e3:.1f} ms"
    )
    (tmp_path / "setpoint_rate.json").write_text(
        json.dumps({"rate_hz": rate, "median_period_s": median_period})
    )
    # The timer keeps its period (the median); on a loaded machine a tick can come late (the mean).
    assert median_period == pytest.approx(0.02, rel=0.25)
    assert 0.6 * 50.0 <= rate <= 1.1 * 50.0
    _, X = conv.ellipsoid_from_pose_covariance(window[-1].msg, 2, "map")  # each one is a container
    assert np.linalg.det(X) > 0


def test_the_manoeuvre_starts_start_settle_seconds_after_its_subscribers_match(
    tmp_path: Path, start_node: Any, watch: Any
) -> None:
    """A subscription can learn of the publisher later than the publisher of it: the planner holds the
    start for ``start_settle`` after the match (its log's clock), and the probe sees every setpoint of
    the manoeuvre from the first one at the initial state."""
    scenario = write_scenario(tmp_path)
    watch.publish("obstacles", obstacle_array())
    settle = 1.5
    planner = start_node(
        "planner",
        PLANNER_YAML,
        {"scenario": str(scenario), "start_wait": 20.0, "start_settle": settle, "method": "paper"},
    )
    stamp = r"\[(\d+\.\d+)\] \[ellipsoid_planner\]: "
    matched = planner.wait_for_log(stamp + "container/setpoint: 1 subscriber", 30.0)
    moving = planner.wait_for_log(stamp + "phase: moving", 30.0)
    waited = float(moving.group(1)) - float(matched.group(1))
    print(f"matched to moving: {waited:.3f} s (start_settle {settle} s)")
    assert waited >= settle - 0.05
    setpoints = watch.received["container/setpoint"]
    watch.wait_for(lambda: planner_status(watch).get("phase") == "holding", 30.0, "the manoeuvre to end")
    first_q, _ = conv.ellipsoid_from_pose_covariance(setpoints[0].msg, 2, "map")
    np.testing.assert_allclose(first_q, [0.0, 0.0], atol=1e-12)  # the start, not somewhere under way


def test_with_an_obstacle_on_the_topic_the_container_stays_clear_and_ends_in_the_target_set(
    tmp_path: Path, start_node: Any, watch: Any
) -> None:
    rock = ([2.0, 2.6], ROCK_Q)
    scenario_path = write_scenario(tmp_path)
    markers = watch.subscribe("container/markers", MarkerArray)
    plans = watch.subscribe("container/plan", PathMsg)
    watch.publish("obstacles", obstacle_array(rock))  # latched: the planner gets it when it joins
    start_node("planner", PLANNER_YAML, {"scenario": str(scenario_path), "start_wait": 10.0})
    watch.wait_for(lambda: planner_status(watch).get("phase") == "holding", 40.0, "the end of the manoeuvre")
    status = planner_status(watch)
    # The first plan, for the target, already had the rock (the start_wait at start-up).
    assert status["obstacles"] == "1" and status["plan_id"] == "0" and "target" in status["plan_reason"]
    states = decoded(watch.received["container/setpoint"])
    clear = [clearance(q, X, *rock) for _, _, q, X in states]
    print(
        f"{len(states)} setpoints, smallest exact clearance {min(clear):.4f}, "
        f"plan's {status['min_clearance']}"
    )
    assert min(clear) > 0.0
    target = load_scenario(scenario_path).require_target()
    *_, (_, _, q_end, X_end) = states
    assert in_target_set(q_end, X_end, target)
    assert status["reached_target"] == "true"
    assert float(status["terminal_center_error"]) <= target.tolerance_center
    # What RViz and Foxglove draw: the plan as a path, and the scene as SPHERE markers.
    assert len(plans[-1].msg.poses) == 301 and plans[-1].msg.header.frame_id == "map"
    scene = markers[-1].msg.markers
    assert scene[0].action == Marker.DELETEALL
    assert {m.ns for m in scene[1:]} == {"container", "target", "obstacles", "plan", "plan_center"}
    (drawn_rock,) = [m for m in scene if m.ns == "obstacles"]
    center, Q = conv.ellipsoid_from_marker(drawn_rock, 2, "map")
    np.testing.assert_allclose(center, rock[0])
    np.testing.assert_allclose(Q, rock[1], atol=1e-12)


@pytest.mark.parametrize("method", ["paper", "constrained"])
def test_an_obstacle_added_mid_manoeuvre_is_taken_into_account_by_the_next_replan(
    tmp_path: Path, start_node: Any, watch: Any, method: str
) -> None:
    rock = ([2.9, 1.9], ROCK_Q)
    # The constrained method replans in seconds, not milliseconds (it iterates): a slower manoeuvre.
    slow = {"time": {"t0": 0.0, "t1": 12.0, "steps": 240}} if method == "constrained" else {}
    scenario_path = write_scenario(tmp_path, **slow)
    # Without the rock the plan runs through it: the replan is what keeps the container clear.
    free = solve(load_scenario(scenario_path), method=method).trajectory
    assert min(clearance(q, X, *rock) for q, X in zip(free.q, free.X, strict=True)) < 0.0

    watch.publish("obstacles", obstacle_array())  # an empty set: the manoeuvre starts without obstacles
    # It starts when this probe listens (start_subscribers 1), so the probe sees it from the start.
    parameters = {"scenario": str(scenario_path), "replan_period": 0.2, "start_wait": 20.0, "method": method}
    start_node("planner", PLANNER_YAML, parameters)
    setpoints = watch.received["container/setpoint"]

    def moved() -> bool:
        return bool(setpoints) and float(np.linalg.norm(decoded(setpoints[-1:])[0][2])) > 0.3

    watch.wait_for(moved, 30.0, "the container under way")
    status = watch.wait_for(lambda: planner_status(watch).get("phase") == "moving" and planner_status(watch),
                            5.0, "diagnostics of the first plan")  # fmt: skip
    first_plan = int(status["plan_id"])
    sent_at, sent_stamp = time.monotonic(), time.time()
    watch.publish("obstacles", obstacle_array(rock))
    added_at = len(setpoints)

    def replanned() -> dict[str, str] | None:
        s = planner_status(watch)
        newer = int(s.get("plan_id", "-1")) > first_plan and float(s["plan_started_stamp"]) >= sent_stamp
        return s if newer and "obstacles" in s.get("plan_reason", "") else None

    status = watch.wait_for(replanned, 10.0, "a replan for the rock")
    started = float(status["plan_started_stamp"])

    def first_of_new_plan() -> Any:
        return next(
            (r for r in setpoints if conv.seconds_from_stamp(r.msg.header.stamp) >= started - 1e-6), None
        )

    first_new = watch.wait_for(first_of_new_plan, 5.0, "the first setpoint of the new plan")
    # While the solver worked, the setpoints kept coming from the last good plan.
    during = [conv.seconds_from_stamp(r.msg.header.stamp) for r in setpoints[max(added_at - 1, 0) :]]
    during = [t for t in during if t <= started + 1e-6]
    longest_gap = float(np.max(np.diff(during))) if len(during) > 1 else 0.0
    latency = {
        "method": method,
        "message_to_first_new_setpoint_s": first_new.t - sent_at,
        "message_to_first_new_setpoint_by_stamps_s": started - sent_stamp,
        "planner_replan_latency_s": float(status["replan_latency_s"]),
        "solve_time_s": float(status["solve_time_s"]),
        "setpoints_while_solving": len(during),
        "longest_setpoint_gap_while_solving_s": longest_gap,
    }
    print("replan latency:", json.dumps(latency))
    (tmp_path / "replan_latency.json").write_text(json.dumps(latency, indent=2))
    assert all(math.isfinite(v) and v >= 0.0 for k, v in latency.items() if k != "method")
    assert longest_gap < 0.25  # the solver thread does not hold up the 50 Hz setpoint timer

    watch.wait_for(lambda: planner_status(watch).get("phase") == "holding", 40.0, "the end of the manoeuvre")
    after = decoded(setpoints[added_at:])
    clear = [clearance(q, X, *rock) for _, _, q, X in after]
    print(f"after the rock: {len(after)} setpoints, smallest exact clearance {min(clear):.4f}")
    assert min(clear) > 0.0
    assert planner_status(watch)["reached_target"] == "true"


def _bad_markers() -> dict[str, tuple[str, MarkerArray]]:
    good = conv.marker_from_ellipsoid(np.array([9.0, 9.0]), np.eye(2) * 0.04, ns="test", id=0, frame_id="map")

    def variant(**changes: Any) -> MarkerArray:
        m = conv.marker_from_ellipsoid(
            np.array([9.0, -9.0]), np.eye(2) * 0.04, ns="test", id=1, frame_id="map"
        )
        for key, value in changes.items():
            obj = m
            *path, last = key.split("__")
            for part in path:
                obj = getattr(obj, part)
            setattr(obj, last, value)
        return MarkerArray(markers=[good, m])

    return {
        "nan centre": ("geometry", variant(pose__position__x=math.nan)),
        "negative axis (not positive definite)": ("geometry", variant(scale__y=-0.2)),
        "zero size": ("geometry", variant(scale__x=0.0, scale__y=0.0)),
        "wrong frame": ("frame", variant(header__frame_id="odom")),
        "unknown action": ("action", variant(action=7)),
    }


def _bad_targets() -> dict[str, PoseWithCovarianceStamped]:
    def target(**changes: Any) -> PoseWithCovarianceStamped:
        msg = conv.pose_covariance_from_ellipsoid(np.array([1.0, 1.0]), np.eye(2) * 0.2, "map")
        for key, value in changes.items():
            if key == "covariance":
                msg.pose.covariance = value
            elif key == "frame_id":
                msg.header.frame_id = value
            elif key == "x":
                msg.pose.pose.position.x = value
        return msg

    not_pd = np.zeros(36)
    not_pd[[0, 1, 6, 7]] = [0.1, 0.5, 0.5, 0.1]
    return {
        "zero covariance": target(covariance=np.zeros(36)),
        "not positive definite": target(covariance=not_pd),
        "nan centre": target(x=math.nan),
        "wrong frame": target(frame_id="odom"),
    }


def test_bad_messages_of_each_kind_leave_the_planner_publishing(
    tmp_path: Path, start_node: Any, watch: Any
) -> None:
    scenario_path = write_scenario(tmp_path, target=False)  # idle: the refused target must not start it
    planner = start_node("planner", PLANNER_YAML, {"scenario": str(scenario_path)})
    watch.wait_for(lambda: planner_status(watch), 30.0, "planner diagnostics")
    good = obstacle_array(([9.0, 9.0], np.eye(2) * 0.04))
    watch.publish("obstacles", good)
    watch.wait_for(lambda: planner_status(watch).get("obstacles") == "1", 10.0, "the good obstacle set")
    refused = 0
    for what, (kind, msg) in _bad_markers().items():
        watch.publish("obstacles", msg)
        refused += 1
        watch.wait_for(
            lambda n=refused: int(planner_status(watch).get("refused_total", "0")) >= n,
            10.0,
            f"refusal of {what}",
        )
        status = planner_status(watch)
        assert status["obstacles"] == "1", f"{what} changed the obstacle set"
        assert int(status[f"refused_{kind}"]) >= 1, what
    for what, msg in _bad_targets().items():
        watch.publish("target", msg)
        refused += 1
        watch.wait_for(
            lambda n=refused: int(planner_status(watch).get("refused_total", "0")) >= n,
            10.0,
            f"refusal of {what}",
        )
        assert planner_status(watch)["phase"] == "idle", f"{what} was taken as a target"
    assert int(planner_status(watch)["refused_target"]) == len(_bad_targets())
    setpoints = watch.received["container/setpoint"]
    before = len(setpoints)
    watch.wait_for(lambda: len(setpoints) >= before + 20, 5.0, "setpoints after the bad messages")
    assert planner.running
    # One line per kind at most every few seconds, not one per message.
    assert planner.log().count("refused:") <= 6

    # A bad parameter value is refused with a reason that names it; the node keeps its value.
    (result,) = watch.set_parameters("ellipsoid_planner", {"publish_rate": -5.0})
    assert not result.successful and "publish_rate" in result.reason
    (result,) = watch.set_parameters("ellipsoid_planner", {"constraints.r_min": 5.0})
    assert not result.successful and "r_min" in result.reason
    (result,) = watch.set_parameters("ellipsoid_planner", {"replan_period": 0.3})
    assert result.successful
    assert planner.running


def test_a_bad_parameter_at_start_up_is_refused_with_its_name(tmp_path: Path, start_node: Any) -> None:
    scenario_path = write_scenario(tmp_path)
    planner = start_node("planner", PLANNER_YAML, {"scenario": str(scenario_path), "horizon": -1.0})
    assert planner.wait_exit(30.0) == 2
    assert "horizon" in planner.log()
    missing = start_node("planner", PLANNER_YAML, {"scenario": str(tmp_path / "nope.yaml")})
    assert missing.wait_exit(30.0) == 2
    assert "nope.yaml" in missing.log()


LAYOUT = [0.5, 0.0, 0.0, 0.5, -0.5, 0.0, 0.0, -0.5]


def test_with_feedback_it_plans_from_the_members_poses_and_still_reaches_the_target(
    tmp_path: Path, start_node: Any, watch: Any
) -> None:
    scenario_path = write_scenario(tmp_path)
    watch.publish("obstacles", obstacle_array(([2.0, 2.6], ROCK_Q)))
    common = {"scenario": str(scenario_path), "layout": LAYOUT}
    start_node("formation_agent", "config/formation_agent.yaml", {**common, "member_count": 4})
    start_node(
        "planner",
        PLANNER_YAML,
        {**common, "use_feedback": True, "start_subscribers": 2, "start_wait": 20.0},
    )
    fresh = []

    def holding() -> bool:
        status = planner_status(watch)
        if status.get("phase") == "moving":
            fresh.append(status.get("feedback_fresh") == "true")
        return status.get("phase") == "holding"

    watch.wait_for(holding, 40.0, "the end of the manoeuvre")
    status = planner_status(watch)
    print(f"feedback fresh in {sum(fresh)}/{len(fresh)} diagnostics while moving; {status}")
    # It closed the loop on the members' poses (a loaded machine may delay a pose set now and then).
    assert fresh and sum(fresh) >= 0.9 * len(fresh)
    assert status["holding_target"] == "true"  # the plan gets there: the target is held for the members
    target = load_scenario(scenario_path).require_target()

    def estimate_in_target() -> bool:
        center = planner_status(watch).get("estimated_center", "nan nan")  # from formation/poses
        return bool(np.linalg.norm(np.array(center.split(), dtype=float) - target.center) <= 0.05)

    watch.wait_for(estimate_in_target, 20.0, "the members' estimated container on the target")
    print(f"at the final time the measured centre was {status['terminal_center_error']} from the target")


def test_switching_to_the_constrained_method_replans_from_the_current_state(
    tmp_path: Path, start_node: Any, watch: Any
) -> None:
    scenario_path = write_scenario(tmp_path, time={"t0": 0.0, "t1": 20.0, "steps": 400},
                                   weights={"alpha": 400.0, "beta": 400.0})  # fmt: skip
    watch.publish("obstacles", obstacle_array())
    parameters = {"scenario": str(scenario_path), "start_wait": 0.0, "method": "paper"}
    planner = start_node("planner", PLANNER_YAML, parameters)
    watch.wait_for(lambda: planner_status(watch).get("phase") == "moving", 30.0, "a first plan")
    assert planner_status(watch)["method"] == "paper"
    (result,) = watch.set_parameters("ellipsoid_planner", {"method": "constrained"})
    assert result.successful
    status = watch.wait_for(
        lambda: (s := planner_status(watch)).get("plan_reason") == "parameters" and s,
        60.0,
        "a constrained replan",
    )
    assert status["method"] == "constrained" and float(status["t_final"]) == pytest.approx(20.0)
    watch.wait_for(lambda: planner_status(watch).get("certificate") == "done", 30.0, "its certificate")
    assert planner_status(watch)["certified"] == "true"
    assert planner.running


def test_a_replan_cut_off_by_its_time_limit_is_judged_and_a_broken_plan_is_reported_as_an_error(
    tmp_path: Path, start_node: Any, watch: Any
) -> None:
    """``solve_time_limit`` set far below a solve's set-up time, then an obstacle dropped on the target.

    The replan stops before its first iteration (its plan is the warm start's rollout, which runs
    into the new obstacle), and the rest of the plan in force runs into it too: the planner says so
    at level ERROR, in ``diagnostics`` and in its log. (Keeping a plan whose rest still holds is
    tested in-process, ``tests/ros/test_planner_node.py``: here a cut-off warm start is the plan in
    force rolled out again, which holds or breaks with it.)
    """
    scenario_path = write_scenario(tmp_path, time={"t0": 0.0, "t1": 20.0, "steps": 400},
                                   weights={"alpha": 400.0, "beta": 400.0})  # fmt: skip
    watch.publish("obstacles", obstacle_array(([2.0, 2.6], ROCK_Q)))
    planner = start_node("planner", PLANNER_YAML, {"scenario": str(scenario_path), "start_wait": 20.0})
    first = watch.wait_for(
        lambda: (s := planner_status(watch)).get("certified") == "true" and s.get("obstacles") == "1" and s,
        60.0,
        "a certified first plan with the obstacle",
    )
    (result,) = watch.set_parameters("ellipsoid_planner", {"solve_time_limit": 1e-6})
    assert result.successful
    watch.publish("obstacles", obstacle_array(([2.0, 2.6], ROCK_Q), ([4.0, 4.0], np.eye(2) * 0.09)))

    def verdict() -> Any:
        for received in reversed(watch.received.get("diagnostics", [])):
            for st in received.msg.status:
                if st.name.endswith(": planner"):
                    values = {kv.key: kv.value for kv in st.values}
                    return values.get("uncertified_replan") and (st, values)
        return False

    status, values = watch.wait_for(verdict, 60.0, "the verdict on the cut-off replan")
    message = values["uncertified_replan"]
    assert "cut off by its time limit" in message
    assert f"the rest of plan {first['plan_id']} breaks (3)-(6) for the current obstacles" in message
    assert status.level == DiagnosticStatus.ERROR and status.message == message
    assert values["certified"] == "false" and float(values["min_clearance"]) < 0.05  # the plan flown, now
    assert "[ERROR]" in planner.log() and "cut off by its time limit" in planner.log()
    assert planner.running


def test_a_moving_obstacle_is_replanned_for_at_the_replan_period_not_per_message(
    tmp_path: Path, start_node: Any, watch: Any
) -> None:
    scenario_path = write_scenario(tmp_path, time={"t0": 0.0, "t1": 8.0, "steps": 400},
                                   weights={"alpha": 64.0, "beta": 64.0, "gamma_obstacle": 2.0})  # fmt: skip
    velocity = np.array([0.0, 0.3])
    started = time.time()

    def moving_set() -> MarkerArray:
        now = time.time()
        center = np.array([3.0, -1.0]) + (now - started) * velocity
        marker = conv.marker_from_ellipsoid(
            center, np.array(ROCK_Q), ns="test", id=0, frame_id="map", stamp=now
        )
        return MarkerArray(markers=[conv.delete_all_marker("map", now), marker])

    watch.publish("obstacles", moving_set())
    # The paper method: its solves take milliseconds on any machine, so the replan rate is the
    # period's alone (a constrained solve of these 400 steps can take longer than the period).
    parameters = {"scenario": str(scenario_path), "replan_period": 0.5, "method": "paper"}
    start_node("planner", PLANNER_YAML, parameters)
    watch.wait_for(lambda: planner_status(watch).get("phase") == "moving", 30.0, "a first plan")
    watch.publish_periodically("obstacles", moving_set, 0.1)  # 10 sets a second, each one moved
    first = int(planner_status(watch)["replans"])
    t0 = time.monotonic()
    watch.wait_for(lambda: time.monotonic() - t0 > 3.0 and planner_status(watch), 10.0, "3 s of motion")
    status = planner_status(watch)
    replans = int(status["replans"]) - first
    print(
        f"{replans} replans in 3 s for 30 obstacle messages; {status['moving_obstacles']} moving obstacle(s)"
    )
    assert status["moving_obstacles"] == "1"  # its velocity is estimated from the sightings
    assert 3 <= replans <= 8  # about one per replan_period (0.5 s), not one per message
    assert "obstacles" in status["plan_reason"]


def test_a_target_on_the_topic_starts_a_manoeuvre_and_a_new_one_replans_over_the_horizon(
    tmp_path: Path, start_node: Any, watch: Any
) -> None:
    scenario_path = write_scenario(tmp_path, target=False)
    watch.publish("obstacles", obstacle_array())
    # The horizon runs from the target's arrival, so the first plan must come well within it: the
    # paper method's solves take milliseconds, but the first one can wait for the solver process's
    # warm-up (2.5 s seen on a slow machine). A plan that comes later than its horizon is tested in
    # tests/ros/test_planner_node.py.
    horizon = 5.0
    parameters = {"scenario": str(scenario_path), "horizon": horizon, "method": "paper"}
    start_node("planner", PLANNER_YAML, parameters)
    watch.wait_for(lambda: planner_status(watch).get("phase") == "idle", 30.0, "an idle planner")
    first = np.array([2.0, 1.0])
    watch.publish("target", conv.pose_covariance_from_ellipsoid(first, np.eye(2) * 0.2, "map"))
    status = watch.wait_for(
        lambda: (s := planner_status(watch)).get("phase") == "moving" and s, 10.0, "a manoeuvre"
    )
    t_final = float(status["t_final"])
    watch.wait_for(lambda: float(planner_status(watch)["t"]) > t_final - 1.0, 10.0, "half way")
    second = np.array([-1.0, 2.0])
    watch.publish("target", conv.pose_covariance_from_ellipsoid(second, np.eye(2) * 0.3, "map"))
    status = watch.wait_for(
        lambda: (s := planner_status(watch)).get("t_final") != status["t_final"] and s, 10.0, "the replan"
    )
    assert "target" in status["plan_reason"]
    assert float(status["t_final"]) - float(status["t"]) == pytest.approx(horizon, abs=0.3)  # a new horizon
    watch.wait_for(lambda: planner_status(watch).get("phase") == "holding", 15.0, "the end")
    assert planner_status(watch)["reached_target"] == "true"
    last = watch.received["container/setpoint"][-1].msg
    q, X = conv.ellipsoid_from_pose_covariance(last, 2, "map")
    np.testing.assert_allclose(q, second, atol=1e-9)  # held on the second target
    np.testing.assert_allclose(configuration_from_shape(X), np.eye(2) * 0.3, atol=1e-9)
