"""The recorder as a real process: what it writes is read back by rosbags and compared field by field.

A probe publishes on the topics of the ARCHITECTURE table (a transient-local one
before the recorder starts, the others after it, so they are picked up when they
appear); the recording is then decoded by rosbags, which also checks the
metadata.yaml ↔ MCAP channel match (QoS included) and the type hashes.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from geometry_msgs.msg import Pose, PoseArray, PoseWithCovarianceStamped
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as RosbagsReader
from visualization_msgs.msg import Marker, MarkerArray

from ellipsoid_ros.core.errors import RecordingError
from ellipsoid_ros.io.bag import BagReader
from ellipsoid_ros.io.commands import run_reindex
from ellipsoid_ros.io.reindex import ScanResult, scan_records
from tests.io.fields import assert_fields_equal

pytestmark = pytest.mark.system

NS = "/robot1"


def setpoint(i: int) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = "map"
    msg.header.stamp.sec = i // 100
    msg.header.stamp.nanosec = (i % 100) * 10_000_000
    msg.pose.pose.position.x = 0.02 * i
    msg.pose.pose.position.y = 0.01 * i
    msg.pose.pose.orientation.w = 1.0
    cov = [0.0] * 36
    cov[0], cov[1], cov[6], cov[7] = 0.25 + 1e-3 * i, 0.01, 0.01, 0.16
    msg.pose.covariance = cov
    return msg


def obstacle_set(x: float) -> MarkerArray:
    clear = Marker(action=Marker.DELETEALL)
    clear.header.frame_id = "map"
    rock = Marker(ns="obstacles", id=0, type=Marker.SPHERE, action=Marker.ADD, text="rock")
    rock.header.frame_id = "map"
    rock.pose.position.x, rock.pose.position.y = x, 2.6
    rock.pose.orientation.w = 1.0
    rock.scale.x, rock.scale.y, rock.scale.z = 0.6, 1.0, 0.01
    return MarkerArray(markers=[clear, rock])


def member_poses(i: int) -> PoseArray:
    msg = PoseArray()
    msg.header.frame_id = "map"
    for k in range(4):
        p = Pose()
        p.position.x, p.position.y = 0.02 * i + 0.3 * k, 0.01 * i - 0.2 * k
        p.orientation.w = 1.0
        msg.poses.append(p)
    return msg


def counts_in_file(mcap: Path) -> dict[str, int]:
    """Messages per topic readable from the file as it is on disk now (whole chunks only)."""
    counts: dict[str, int] = {}
    if not mcap.exists():
        return counts
    scan = ScanResult()
    with open(mcap, "rb") as stream:
        for message in scan_records(stream, scan):
            topic = scan.channels[message.channel_id].topic
            counts[topic] = counts.get(topic, 0) + 1
    return counts


def messages_in_file(mcap: Path) -> int:
    return sum(counts_in_file(mcap).values())


def publish_paced(probe: Any, topic: str, messages: list[Any], period: float) -> None:
    """Publish ``messages`` one per ``period`` seconds from a probe timer; return when all went out."""
    publisher = probe.publisher(topic, type(messages[0]))
    pending = list(messages)

    def tick() -> None:
        if pending:
            publisher.publish(pending.pop(0))

    timer = probe.node.create_timer(period, tick)
    try:
        probe.wait_for(lambda: not pending, timeout=30 + len(messages) * period, what=f"publishing {topic}")
    finally:
        probe.node.destroy_timer(timer)


def decode_all(folder: Path) -> dict[str, list[tuple[int, Any]]]:
    got: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([folder]) as reader:
        for connection, timestamp, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            got.setdefault(connection.topic, []).append((timestamp, msg))
    return got


def test_recording_read_back_by_rosbags_matches_what_was_published(
    tmp_path: Path, start_node: Any, probe: Any
) -> None:
    folder = tmp_path / "run"
    obstacles_topic = f"{NS}/obstacles"
    setpoint_topic = f"{NS}/container/setpoint"
    poses_topic = f"{NS}/formation/poses"
    first_obstacles = obstacle_set(2.0)
    probe.publish(obstacles_topic, first_obstacles)  # transient local, there before the recorder
    recorder = start_node(
        "recorder",
        parameters={"output": str(folder), "chunk_size": 8192, "flush_period": 0.2},
        extra_args=["-r", f"__ns:={NS}"],
    )
    recorder.wait_for_log(r"recording to", timeout=30)
    # topics that appear only now are picked up when discovered
    setpoints = [setpoint(i) for i in range(200)]
    poses = [member_poses(i) for i in range(40)]
    publishers = [
        probe.publisher(setpoint_topic, PoseWithCovarianceStamped),
        probe.publisher(poses_topic, PoseArray),
        probe.publisher(obstacles_topic, MarkerArray),
    ]
    probe.wait_for(
        lambda: all(p.get_subscription_count() >= 1 for p in publishers),
        timeout=30,
        what="the recorder to subscribe to the three topics",
    )
    recorder.wait_for_log(r"recording /robot1/obstacles .*transient_local", timeout=10)
    publish_paced(probe, setpoint_topic, setpoints, 0.005)
    publish_paced(probe, poses_topic, poses, 0.01)
    second_obstacles = obstacle_set(2.5)
    probe.publish(obstacles_topic, second_obstacles)
    mcap = folder / "run_0.mcap"
    # every reliable message must be there; best effort may in principle lose some on a busy host
    probe.wait_for(
        lambda: (
            (c := counts_in_file(mcap)).get(obstacles_topic) == 2
            and c.get(setpoint_topic) == len(setpoints)
            and c.get(poses_topic, 0) >= len(poses) // 2
            and c.get(f"{NS}/diagnostics", 0) >= 1
        ),
        timeout=30,
        what="the recorder to write the messages",
    )
    recorder.send_signal(signal.SIGTERM)
    assert recorder.wait_exit(timeout=20) == 0, recorder.log_tail()
    assert (folder / "metadata.yaml").is_file(), "SIGTERM closes the file and writes metadata.yaml"

    got = decode_all(folder)
    # the recorder's own diagnostics are on a default topic too
    assert set(got) == {obstacles_topic, setpoint_topic, poses_topic, f"{NS}/diagnostics"}
    statuses = [s for _, m in got[f"{NS}/diagnostics"] for s in m.status]
    assert statuses and all(s.name == "ellipsoid_recorder: recording" for s in statuses)
    last = {kv.key: kv.value for kv in statuses[-1].values}
    assert int(last["messages"]) > 0 and last["output"] == str(folder)
    assert len(got[setpoint_topic]) == len(setpoints)
    for expected, (_, actual) in zip(setpoints, got[setpoint_topic], strict=True):
        assert_fields_equal(expected, actual, setpoint_topic)
    assert len(got[obstacles_topic]) == 2
    for expected, (_, actual) in zip([first_obstacles, second_obstacles], got[obstacles_topic], strict=True):
        assert_fields_equal(expected, actual, obstacles_topic)
    # best effort: every recorded message is one that was sent, in order
    sent_x = [p.poses[0].position.x for p in poses]
    recorded_x = [m.poses[0].position.x for _, m in got[poses_topic]]
    assert len(recorded_x) >= len(poses) // 2
    assert all(x in sent_x for x in recorded_x) and recorded_x == sorted(recorded_x)
    for _, actual in got[poses_topic]:
        assert_fields_equal(poses[sent_x.index(actual.poses[0].position.x)], actual, poses_topic)
    for topic, items in got.items():
        stamps = [t for t, _ in items]
        assert stamps == sorted(stamps), f"{topic}: log times in receive order"

    # metadata.yaml counts and QoS as recorded
    info = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts == {topic: len(items) for topic, items in got.items()}
    assert info["message_count"] == sum(counts.values())
    qos = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"][0]
        for t in info["topics_with_message_count"]
    }
    assert qos[obstacles_topic]["durability"] == "transient_local"
    assert qos[poses_topic]["reliability"] == "best_effort"
    assert (qos[setpoint_topic]["reliability"], qos[setpoint_topic]["durability"]) == ("reliable", "volatile")
    hashes = [t["topic_metadata"]["type_description_hash"] for t in info["topics_with_message_count"]]
    assert all(h.startswith("RIHS01_") for h in hashes), hashes
    with RosbagsReader(folder) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == counts
        assert reader.duration > 0


def test_sigkill_leaves_a_readable_file_and_reindex_restores_the_metadata(
    tmp_path: Path, start_node: Any, probe: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "killed"
    topic = "/container/setpoint"
    recorder = start_node(
        "recorder",
        parameters={"output": str(folder), "topics": [topic], "chunk_size": 4096, "flush_period": 0.2},
    )
    publisher = probe.publisher(topic, PoseWithCovarianceStamped)
    probe.wait_for(lambda: publisher.get_subscription_count() >= 1, 30, "the recorder to subscribe")
    sent = [setpoint(i) for i in range(300)]
    publish_paced(probe, topic, sent, 0.002)
    mcap = folder / "killed_0.mcap"
    probe.wait_for(lambda: messages_in_file(mcap) == len(sent), timeout=30, what="all messages on disk")
    started = time.monotonic()
    recorder.kill()  # SIGKILL: no summary, no footer, no metadata.yaml
    assert time.monotonic() - started < 10
    assert not (folder / "metadata.yaml").exists()
    with pytest.raises(RecordingError, match="truncated"):
        BagReader(folder)
    scan = ScanResult()
    with open(mcap, "rb") as stream:
        assert sum(1 for _ in scan_records(stream, scan)) == len(sent)
    assert not scan.complete

    assert run_reindex(str(folder)) == 0
    assert "recovered" in capsys.readouterr().out
    info = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == len(sent)
    assert info["topics_with_message_count"][0]["message_count"] == len(sent)
    got = decode_all(folder)
    assert len(got[topic]) == len(sent)
    for expected, (_, actual) in zip(sent, got[topic], strict=True):
        assert_fields_equal(expected, actual, topic)
