"""Replay as a real process: same messages, same order, spacing kept, QoS kept; it drives the agent.

The timing test replays a recording with irregular, known gaps at ``rate`` 2 and
measures the arrival times at a probe. The agent test records a live run (planner
→ formation agent), then replays only ``container/setpoint`` into a fresh agent
and checks that every goal set it publishes is the one a recorded setpoint gives,
in order, ending on the live run's final goals.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import MarkerArray

from ellipsoid_ros.io.bag import BagReader, BagWriter, TopicInfo
from ellipsoid_ros.io.bag import QosProfile as RecordedQos
from ellipsoid_ros.ros import conversions as cv
from ellipsoid_ros.ros.node_support import latched_qos
from ellipsoid_ros.ros.replay import run_replay
from tests.io.fields import assert_fields_equal
from tests.support.nodes import CONFIG
from tests.system.test_recording import counts_in_file, member_poses, obstacle_set, setpoint

pytestmark = pytest.mark.system

SETPOINT_TYPE = "geometry_msgs/msg/PoseWithCovarianceStamped"
BEST_EFFORT = RecordedQos(reliability="best_effort")
RATE = 2.0
#: Body coordinates of four members (both agents), x1, y1, x2, y2, ...
LAYOUT = [0.5, 0.0, 0.0, 0.5, -0.5, 0.0, 0.0, -0.5]
#: Allowed error of one replayed gap (arrival spacing vs recorded spacing / rate): median and 95th pct.
GAP_MEDIAN_TOL = 0.004
GAP_P95_TOL = 0.020


def test_replay_keeps_order_spacing_content_and_qos(tmp_path: Path, start_node: Any, probe: Any) -> None:
    folder = tmp_path / "timed"
    rng = np.random.default_rng(7)
    gaps = rng.uniform(0.004, 0.040, size=119)
    t0 = 1_750_000_000_000_000_000
    times = t0 + 50_000_000 + np.concatenate([[0], np.cumsum(np.round(gaps * 1e9))]).astype(np.int64)
    sent = [setpoint(i) for i in range(times.size)]
    obstacles = obstacle_set(2.0)
    poses = [member_poses(i) for i in range(10)]
    with BagWriter(folder) as bag:
        latched = RecordedQos(depth=1, durability="transient_local")
        bag.add_topic(TopicInfo("/obstacles", "visualization_msgs/msg/MarkerArray", (latched,)))
        bag.add_topic(TopicInfo("/container/setpoint", SETPOINT_TYPE, (RecordedQos(),)))
        bag.add_topic(
            TopicInfo(
                "/formation/poses", "geometry_msgs/msg/PoseArray", (RecordedQos(reliability="best_effort"),)
            )
        )
        bag.write("/obstacles", serialize_message(obstacles), t0)
        for i, (t, msg) in enumerate(zip(times, sent, strict=True)):
            bag.write("/container/setpoint", serialize_message(msg), int(t))
            if i % 12 == 0:
                bag.write("/formation/poses", serialize_message(poses[i // 12]), int(t) + 1000)

    deep = QoSProfile(depth=1000)  # the probe spins only in wait_for: keep every reliable sample
    got = probe.subscribe("/container/setpoint", PoseWithCovarianceStamped, qos=deep)
    got_poses = probe.subscribe(
        "/formation/poses", PoseArray, qos=QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
    )
    replay = start_node(
        "replay",
        parameters={"recording": str(folder), "rate": RATE, "wait_for_subscribers": 1, "delay": 0.0},
    )
    probe.wait_for(lambda: len(got) >= 10, 30, "the first replayed setpoints")
    # a subscriber that joins after the obstacles went out still gets them: transient local kept
    late = probe.subscribe("/obstacles", MarkerArray, qos=latched_qos(1))
    publishers = {
        topic: probe.node.get_publishers_info_by_topic(topic)
        for topic in ("/obstacles", "/container/setpoint", "/formation/poses")
    }
    probe.wait_for(lambda: len(got) == len(sent) and late, 60, "every setpoint and the latched obstacles")
    probe.wait_for(lambda: not replay.running, 20, "the replay to end")
    assert replay.returncode == 0

    # same messages, same order
    for expected, actual in zip(sent, [r.msg for r in got], strict=True):
        assert_fields_equal(expected, actual)
    assert_fields_equal(obstacles, late[0].msg)
    assert len(got_poses) >= 1  # best effort: each one that came is one that was recorded
    sent_x = [p.poses[0].position.x for p in poses]
    for received in got_poses:
        assert_fields_equal(poses[sent_x.index(received.msg.poses[0].position.x)], received.msg)
    # the recorded QoS is offered again
    assert publishers["/obstacles"][0].qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert publishers["/container/setpoint"][0].qos_profile.reliability == ReliabilityPolicy.RELIABLE
    assert publishers["/formation/poses"][0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT

    # spacing: arrival gaps against the recorded gaps scaled by the rate
    arrivals = np.array([r.t for r in got])
    expected_gaps = np.diff(times) * 1e-9 / RATE
    errors = np.abs(np.diff(arrivals) - expected_gaps)
    span_error = abs((arrivals[-1] - arrivals[0]) - (times[-1] - times[0]) * 1e-9 / RATE)
    print(
        f"replay spacing at rate {RATE:g}: median gap error {np.median(errors) * 1e3:.2f} ms, "
        f"95th percentile {np.percentile(errors, 95) * 1e3:.2f} ms, max {errors.max() * 1e3:.2f} ms, "
        f"span error {span_error * 1e3:.2f} ms over {(times[-1] - times[0]) * 1e-9 / RATE:.3f} s"
    )
    assert np.median(errors) <= GAP_MEDIAN_TOL
    assert np.percentile(errors, 95) <= GAP_P95_TOL
    assert span_error <= 0.02 + 0.02 * (times[-1] - times[0]) * 1e-9 / RATE


def test_replay_from_a_start_point_first_restores_the_latched_state(
    tmp_path: Path, start_node: Any, probe: Any
) -> None:
    folder = tmp_path / "start"
    t0 = 1_750_000_000_000_000_000
    sent = [setpoint(i) for i in range(60)]
    times = [t0 + 20_000_000 * i for i in range(60)]  # 50 Hz over 1.18 s
    with BagWriter(folder) as bag:
        latched = RecordedQos(depth=1, durability="transient_local")
        bag.add_topic(TopicInfo("/obstacles", "visualization_msgs/msg/MarkerArray", (latched,)))
        bag.add_topic(TopicInfo("/container/setpoint", SETPOINT_TYPE, (RecordedQos(),)))
        bag.write("/obstacles", serialize_message(obstacle_set(1.0)), t0)
        bag.write("/obstacles", serialize_message(obstacle_set(1.5)), t0 + 300_000_000)  # in force at 0.5 s
        bag.write("/obstacles", serialize_message(obstacle_set(2.0)), t0 + 900_000_000)
        for t, msg in zip(times, sent, strict=True):
            bag.write("/container/setpoint", serialize_message(msg), t)
    got = probe.subscribe("/container/setpoint", PoseWithCovarianceStamped, qos=QoSProfile(depth=1000))
    obstacles = probe.subscribe("/obstacles", MarkerArray, qos=latched_qos(10))
    replay = start_node(
        "replay",
        parameters={"recording": str(folder), "start": 0.5, "rate": 4.0, "wait_for_subscribers": 1},
    )
    probe.wait_for(lambda: not replay.running, 30, "the replay to end")
    assert replay.returncode == 0, replay.log_tail()
    first = next(i for i, t in enumerate(times) if t >= t0 + 500_000_000)
    probe.wait_for(lambda: len(got) == len(sent) - first and len(obstacles) == 2, 10, "the replayed tail")
    for expected, actual in zip(sent[first:], [r.msg for r in got], strict=True):
        assert_fields_equal(expected, actual)
    # the obstacles in force at 0.5 s come first, then the later change
    assert_fields_equal(obstacle_set(1.5), obstacles[0].msg)
    assert_fields_equal(obstacle_set(2.0), obstacles[1].msg)


def test_replay_refuses_bad_input_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run_replay(str(tmp_path / "missing")) == 2
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run_replay(str(empty)) == 2
    folder = tmp_path / "run"
    with BagWriter(folder) as bag:
        bag.add_topic(TopicInfo("/container/setpoint", SETPOINT_TYPE, (RecordedQos(),)))
        bag.write("/container/setpoint", serialize_message(setpoint(0)), 1000)
    assert run_replay(str(folder), topics=["/nope"]) == 2
    assert run_replay(str(folder), rate=0.0) == 2
    assert run_replay(str(folder), start=5.0) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 5 and all(line.startswith("ellipsoid replay: ") for line in lines)
    assert "topic /nope is not in" in lines[2] and "Traceback" not in "".join(lines)


def _statuses(msg: DiagnosticArray) -> dict[str, dict[str, str]]:
    return {s.name: {kv.key: kv.value for kv in s.values} for s in msg.status}


def _planner_phase(probe: Any) -> str:
    for msg in reversed(probe.messages("diagnostics")):
        for name, values in _statuses(msg).items():
            if name.endswith(": planner") and "phase" in values:
                return values["phase"]
    return ""


def test_replay_drives_the_formation_agent_to_the_same_goals_as_the_live_run(
    tmp_path: Path, start_node: Any, probe: Any
) -> None:
    folder = tmp_path / "live"
    agent_params = CONFIG / "formation_agent.yaml"
    probe.subscribe("diagnostics", DiagnosticArray)
    recorder = start_node(
        "recorder",
        parameters={
            "output": str(folder),
            "topics": ["container/setpoint", "formation/goals"],
            "flush_period": 0.2,
            "discovery_period": 0.05,
        },
    )
    recorder.wait_for_log("recording to", timeout=30)
    live_agent = start_node("formation_agent", agent_params, {"layout": LAYOUT}, label="agent_live")
    live_agent.wait_for_log("formation_agent ready", timeout=30)
    recorder.wait_for_log(r"recording /formation/goals", timeout=30)
    # the manoeuvre starts once both the recorder and the agent listen to the setpoints
    # start_wait long enough for a slow discovery on a loaded machine (the default 2 s is not)
    planner = start_node("planner", CONFIG / "planner.yaml", {"start_subscribers": 2, "start_wait": 20.0})
    recorder.wait_for_log(r"recording /container/setpoint", timeout=30)
    probe.wait_for(lambda: _planner_phase(probe) == "holding", 60, "the planner to reach its hold")
    mcap = folder / "live_0.mcap"
    held_at = counts_in_file(mcap).get("/formation/goals", 0)
    probe.wait_for(
        lambda: counts_in_file(mcap).get("/formation/goals", 0) >= held_at + 10,
        30,
        "goals recorded in the hold",
    )
    planner.terminate()
    live_agent.terminate()
    assert recorder.terminate() == 0

    with BagReader(folder) as bag:
        recorded = {
            topic: [(m.log_time, deserialize_message(m.data, kind)) for m in bag.messages([topic])]
            for topic, kind in (
                ("/container/setpoint", PoseWithCovarianceStamped),
                ("/formation/goals", PoseArray),
            )
        }
    containers = [cv.ellipsoid_from_pose_covariance(m, 2, "map") for _, m in recorded["/container/setpoint"]]
    first_setpoint = recorded["/container/setpoint"][0][0]
    # x_i = q + X l_i for every recorded setpoint (MATH §7), with the agents' layout
    layout = np.reshape(LAYOUT, (-1, 2))
    candidates = np.stack([q[None, :] + layout @ X.T for q, X in containers])

    def source(goals: np.ndarray) -> tuple[int, float]:
        errors = np.abs(candidates - goals[None]).max(axis=(1, 2))
        k = int(np.argmin(errors))
        return k, float(errors[k])

    def following(received: list[tuple[float, np.ndarray]]) -> tuple[float, list[tuple[int, float]]]:
        """Drop the goal sets an agent sends before its first setpoint (its initial container)."""
        sources = [source(g) for _, g in received]
        first = next((i for i, (_, err) in enumerate(sources) if err < 1e-9), None)
        assert first is not None, "no goal set comes from a recorded setpoint"
        return received[first][0], sources[first:]

    live = [(t * 1e-9, cv.points_from_pose_array(m, 2, "map")) for t, m in recorded["/formation/goals"]]
    live_start, live_sources = following(live)
    assert len(containers) > 20 and len(live_sources) > 10
    # once it follows (the agent may match the planner a little after the recorder), every goal set
    # comes from a recorded setpoint
    bad = [
        (round(t - live_start, 3), k, err)
        for (t, _), (k, err) in zip(live[-len(live_sources) :], live_sources, strict=True)
        if err >= 1e-9
    ]
    assert not bad, f"live goals no recorded setpoint gives (t, nearest, error): {bad[:8]}"
    final = live[-1][1]

    # replay the setpoints alone into a fresh agent
    replay_agent = start_node("formation_agent", agent_params, {"layout": LAYOUT}, label="agent_replay")
    replay_agent.wait_for_log("formation_agent ready", timeout=30)
    goals = probe.subscribe("formation/goals", PoseArray, qos=QoSProfile(depth=1000))
    replayed_setpoints = probe.subscribe(
        "container/setpoint", PoseWithCovarianceStamped, qos=QoSProfile(depth=1000)
    )
    replay = start_node(
        "replay",
        # the agent and the probe
        # at half speed the agent's 20 Hz ticks sample the manoeuvre twice as densely as live
        parameters={
            "recording": str(folder),
            "topics": ["/container/setpoint"],
            "wait_for_subscribers": 2,
            "rate": 0.5,
        },
    )
    probe.wait_for(lambda: not replay.running, 60, "the replay to end (the probe spins meanwhile)")
    assert replay.returncode == 0, replay.log_tail()
    probe.wait_for(
        lambda: goals and np.abs(cv.points_from_pose_array(goals[-1].msg, 2) - final).max() < 1e-12,
        10,
        "the replayed agent to reach the live run's final goals",
    )
    assert len(replayed_setpoints) == len(containers), "the probe heard every replayed setpoint"
    # goal sets from before the first replayed setpoint are the fresh agent's initial container
    began = replayed_setpoints[0].t
    _, sources = following([(r.t, cv.points_from_pose_array(r.msg, 2, "map")) for r in goals if r.t >= began])
    worst = max(err for _, err in sources)
    assert worst < 1e-9, f"a replayed goal set no recorded setpoint gives (error {worst:g})"
    replayed = sources
    indices = [k for k, _ in sources]
    assert indices == sorted(indices), "goals follow the setpoints in their recorded order"
    assert indices[-1] == len(containers) - 1 or math.isclose(
        float(np.abs(candidates[indices[-1]] - final).max()), 0.0, abs_tol=1e-12
    )
    live_distinct = {k for k, _ in live_sources}
    distinct_setpoints = len({(tuple(q), tuple(X.ravel())) for q, X in containers})
    print(
        f"live run: {len(containers)} setpoints recorded ({distinct_setpoints} distinct), agent following "
        f"{live_start - first_setpoint * 1e-9:.3f} s after the first, "
        f"{len(live_sources)} goal sets from {len(live_distinct)} setpoints; "
        f"replay: {len(replayed)} goal sets from {len(set(indices))}"
    )
    # both agents sample the latest setpoint at 20 Hz; at half speed the replayed one sees more
    assert len(set(indices)) >= max(3, len(live_distinct) // 2), "the replay drove the whole manoeuvre"
