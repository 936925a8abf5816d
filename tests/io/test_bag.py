"""io.bag / io.msgdefs / io.reindex: what lands on disk, read back by independent readers.

Messages are built and serialized with rclpy's type support (no ``rclpy.init``), written
with :class:`BagWriter`, and read back with rosbags (folder reader, with its QoS and
type-hash checks) and the mcap library, then compared byte for byte and field by field.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zlib
from pathlib import Path
from typing import Any

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseArray, PoseWithCovarianceStamped
from mcap.reader import make_reader
from mcap.records import Footer, SummaryOffset
from mcap.stream_reader import StreamReader
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as RosbagsReader
from visualization_msgs.msg import Marker, MarkerArray

from ellipsoid_ros.core.errors import RecordingError
from ellipsoid_ros.io.bag import BagReader, BagWriter, QosProfile, TopicInfo, parse_qos_profiles
from ellipsoid_ros.io.msgdefs import definition_text, find_msg_file
from ellipsoid_ros.io.reindex import ScanResult, reindex, scan_records
from tests.io.fields import assert_fields_equal

SETPOINT = "geometry_msgs/msg/PoseWithCovarianceStamped"
LATCHED = QosProfile(history="keep_last", depth=1, durability="transient_local")
BEST_EFFORT = QosProfile(history="unknown", depth=0, reliability="best_effort")


def setpoint(i: int) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = "map"
    msg.header.stamp.sec = 100 + i
    msg.header.stamp.nanosec = 1000 * i
    msg.pose.pose.position.x = 0.1 * i
    msg.pose.pose.position.y = -0.25 * i
    msg.pose.pose.orientation.z = 0.6
    msg.pose.pose.orientation.w = 0.8
    cov = [0.0] * 36
    cov[0], cov[1], cov[6], cov[7] = 0.5 + i, 0.1, 0.1, 0.3
    msg.pose.covariance = cov
    return msg


def obstacles() -> MarkerArray:
    clear = Marker(action=Marker.DELETEALL)
    clear.header.frame_id = "map"
    rock = Marker(ns="obstacles", id=3, type=Marker.SPHERE, action=Marker.ADD)
    rock.header.frame_id = "map"
    rock.pose.position.x, rock.pose.position.y = 2.0, 2.6
    rock.pose.orientation.w = 1.0
    rock.scale.x, rock.scale.y, rock.scale.z = 0.6, 1.0, 0.01
    rock.text = "rock"
    return MarkerArray(markers=[clear, rock])


def poses(i: int) -> PoseArray:
    msg = PoseArray()
    msg.header.frame_id = "map"
    for k in range(3):
        p = Pose()
        p.position.x, p.position.y = float(k) + 0.01 * i, float(-k)
        p.orientation.w = 1.0
        msg.poses.append(p)
    return msg


def diagnostics() -> DiagnosticArray:
    status = DiagnosticStatus(level=DiagnosticStatus.WARN, name="planner", message="hold", hardware_id="")
    status.values = [KeyValue(key="refused_total", value="2")]
    return DiagnosticArray(status=[status])


def write_sample(folder: Path, chunk_size: int = 64 * 1024) -> dict[str, list[tuple[int, object]]]:
    """A recording with four types and QoS kinds; returns what was written per topic."""
    sent: dict[str, list[tuple[int, object]]] = {}
    t0 = 1_700_000_000_000_000_000
    with BagWriter(folder, chunk_size=chunk_size, custom_data={"scenario": "unit"}) as bag:
        bag.add_topic(TopicInfo("/obstacles", "visualization_msgs/msg/MarkerArray", (LATCHED,)))
        bag.add_topic(TopicInfo("/container/setpoint", SETPOINT, (QosProfile(),)))
        bag.add_topic(TopicInfo("/formation/poses", "geometry_msgs/msg/PoseArray", (BEST_EFFORT,)))
        bag.add_topic(TopicInfo("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", (QosProfile(),)))
        items: list[tuple[str, int, object]] = [("/obstacles", t0, obstacles())]
        for i in range(200):
            items.append(("/container/setpoint", t0 + 1_000_000 + i * 10_000_000, setpoint(i)))
            if i % 4 == 0:
                items.append(("/formation/poses", t0 + 1_500_000 + i * 10_000_000, poses(i)))
        items.append(("/diagnostics", t0 + 2_500_000_000, diagnostics()))
        for topic, t, msg in items:
            bag.write(topic, serialize_message(msg), log_time=t, publish_time=t - 5000)
            sent.setdefault(topic, []).append((t, msg))
    return sent


def test_definition_is_the_rosbag2_concatenation() -> None:
    text = definition_text(SETPOINT)
    root = find_msg_file(SETPOINT).read_text()
    assert text.startswith(root), "the top-level .msg comes first, raw"
    parts = text.split("\n" + "=" * 80 + "\n")
    names = [p.splitlines()[0] for p in parts[1:]]
    # sorted dependencies, depth first, each once
    assert names == [
        "MSG: geometry_msgs/PoseWithCovariance",
        "MSG: geometry_msgs/Pose",
        "MSG: geometry_msgs/Point",
        "MSG: geometry_msgs/Quaternion",
        "MSG: std_msgs/Header",
        "MSG: builtin_interfaces/Time",
    ]
    assert parts[5] == "MSG: std_msgs/Header\n" + find_msg_file("std_msgs/msg/Header").read_text()
    with pytest.raises(RecordingError, match=r"no \.msg definition"):
        definition_text("geometry_msgs/msg/NoSuchType")


def test_round_trip_through_rosbags_and_mcap(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    sent = write_sample(folder, chunk_size=4096)
    assert sorted(os.listdir(folder)) == ["metadata.yaml", "run_0.mcap"]

    # rosbags' folder reader matches metadata.yaml topics to MCAP channels by type, format and QoS
    with RosbagsReader(folder) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {topic: len(items) for topic, items in sent.items()}
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        assert qos["/obstacles"][0].durability.name == "TRANSIENT_LOCAL"
        assert qos["/formation/poses"][0].reliability.name == "BEST_EFFORT"
        assert reader.message_count == sum(len(v) for v in sent.values())

    # every message, decoded by rosbags from the recorded schema text, equals what was written
    got: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([folder]) as reader:
        for connection, timestamp, raw in reader.messages():
            got.setdefault(connection.topic, []).append(
                (timestamp, reader.deserialize(raw, connection.msgtype))
            )
    assert set(got) == set(sent)
    for topic, items in sent.items():
        assert [t for t, _ in got[topic]] == [t for t, _ in items], f"{topic}: log times"
        for (_, expected), (_, actual) in zip(items, got[topic], strict=True):
            assert_fields_equal(expected, actual, topic)

    # the same through our reader (mcap_ros2's decoder) in log-time order
    with BagReader(folder) as bag:
        decoded = list(bag.decoded())
        times = [m.log_time for m, _ in decoded]
        assert times == sorted(times)
        setpoints = [d for m, d in decoded if m.topic == "/container/setpoint"]
        for (_, expected), actual in zip(sent["/container/setpoint"], setpoints, strict=True):
            assert_fields_equal(expected, actual)
        assert all(m.publish_time == m.log_time - 5000 for m, _ in decoded)


def test_mcap_layout_is_what_rosbag2_writes(tmp_path: Path) -> None:
    folder = tmp_path / "run"
    sent = write_sample(folder, chunk_size=4096)
    with open(folder / "run_0.mcap", "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert sorted(s.name for s in summary.schemas.values()) == sorted(
            {
                "visualization_msgs/msg/MarkerArray",
                SETPOINT,
                "geometry_msgs/msg/PoseArray",
                "diagnostic_msgs/msg/DiagnosticArray",
            }
        )
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr"
            assert set(channel.metadata) == {"offered_qos_profiles", "topic_type_hash"}
            profiles = yaml.safe_load(channel.metadata["offered_qos_profiles"])
            assert list(profiles[0]) == [
                "history",
                "depth",
                "reliability",
                "durability",
                "deadline",
                "lifespan",
                "liveliness",
                "liveliness_lease_duration",
                "avoid_ros_namespace_conventions",
            ]
            assert not channel.metadata["offered_qos_profiles"].endswith("\n")
        assert len(summary.chunk_indexes) > 5, "small chunks: a crash loses little"
        assert all(ci.message_index_offsets for ci in summary.chunk_indexes), "message indexes"
        assert summary.statistics.message_count == sum(len(v) for v in sent.values())
        assert {o.group_opcode for o in summary_offsets(stream)} >= {0x03, 0x04, 0x0B, 0x08, 0x0D}
        records = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert len(records) == 2, "written at open and at close"
        body = yaml.safe_load(records[-1].metadata["serialized_metadata"])
        assert body["version"] == 9 and body["message_count"] == summary.statistics.message_count

    info = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert list(info) == [
        "version",
        "storage_identifier",
        "duration",
        "starting_time",
        "message_count",
        "topics_with_message_count",
        "compression_format",
        "compression_mode",
        "relative_file_paths",
        "files",
        "custom_data",
        "ros_distro",
    ]
    first = min(t for items in sent.values() for t, _ in items)
    last = max(t for items in sent.values() for t, _ in items)
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["starting_time"]["nanoseconds_since_epoch"] == first
    assert info["duration"]["nanoseconds"] == last - first
    assert info["relative_file_paths"] == ["run_0.mcap"]
    assert info["files"][0]["message_count"] == info["message_count"] == 202 + 50
    assert info["custom_data"] == {"scenario": "unit"}
    by_topic = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert (
        by_topic["/obstacles"]["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    )
    assert {k: v["message_count"] for k, v in by_topic.items()} == {k: len(v) for k, v in sent.items()}


def summary_offsets(stream: Any) -> list[Any]:
    """The Summary Offset records (schema, channel, statistics, chunk and metadata index groups)."""
    stream.seek(0)
    return [r for r in StreamReader(stream, validate_crcs=True).records if isinstance(r, SummaryOffset)]


def test_every_crc_checks(tmp_path: Path) -> None:
    write_sample(tmp_path / "run", chunk_size=4096)
    with open(tmp_path / "run" / "run_0.mcap", "rb") as stream:
        records = list(StreamReader(stream, validate_crcs=True).records)  # raises on a bad chunk/summary CRC
    footer = records[-1]
    assert isinstance(footer, Footer) and footer.summary_crc != 0
    # the summary CRC covers the summary section and the footer up to the CRC field (MCAP spec)
    data = (tmp_path / "run" / "run_0.mcap").read_bytes()
    footer_start = len(data) - 8 - (1 + 8 + 8 + 8 + 4)
    assert zlib.crc32(data[footer.summary_start : footer_start + 1 + 8 + 8 + 8]) == footer.summary_crc


def test_qos_profiles_round_trip_both_versions() -> None:
    profile = QosProfile(depth=7, durability="transient_local", deadline_ns=1_500_000_000)
    assert parse_qos_profiles([profile.to_dict()]) == (profile,)
    v8 = (
        "- history: 1\n  depth: 7\n  reliability: 1\n  durability: 1\n  deadline: {sec: 1, nsec: 500000000}\n"
    )
    parsed = parse_qos_profiles(v8)[0]
    assert (parsed.history, parsed.reliability, parsed.durability) == (
        "keep_last",
        "reliable",
        "transient_local",
    )
    assert parsed.deadline_ns == 1_500_000_000
    assert parse_qos_profiles("") == ()


def test_a_file_cut_mid_chunk_is_recovered_up_to_its_last_whole_chunk(tmp_path: Path) -> None:
    whole = tmp_path / "whole"
    sent = write_sample(whole, chunk_size=4096)
    with open(whole / "whole_0.mcap", "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    cut_chunk = chunks[len(chunks) // 2]
    kept = sum(1 for c in chunks if c.chunk_start_offset < cut_chunk.chunk_start_offset)
    # messages of the whole chunks before the cut
    with open(whole / "whole_0.mcap", "rb") as stream:
        reader = make_reader(stream)
        expected = sum(
            1
            for _s, _c, m in reader.iter_messages(log_time_order=False)
            if m.log_time < cut_chunk.message_start_time
        )
    assert kept > 0 and expected > 0

    crashed = tmp_path / "crashed"
    crashed.mkdir()
    data = (whole / "whole_0.mcap").read_bytes()
    (crashed / "crashed_0.mcap").write_bytes(
        data[: cut_chunk.chunk_start_offset + cut_chunk.chunk_length // 2]
    )
    with pytest.raises(RecordingError, match=r"truncated.*ellipsoid reindex"):
        BagReader(crashed)
    scan = ScanResult()
    with open(crashed / "crashed_0.mcap", "rb") as stream:
        assert sum(1 for _ in scan_records(stream, scan)) == expected
    assert not scan.complete and scan.error

    result = reindex(crashed)
    assert result.recovered and result.message_count == expected
    with RosbagsReader(crashed) as reader:  # complete again: footer, summary, metadata.yaml
        assert reader.message_count == expected
        assert sum(1 for _ in reader.messages()) == expected
    originals = [t for items in sent.values() for t, _ in items]
    with BagReader(crashed) as bag:
        assert [m.log_time for m in bag.messages()] == sorted(originals)[:expected]
        assert bag.custom_data() == {"scenario": "unit"}
    # a second reindex leaves the (now complete) file alone and writes the same metadata
    before = (crashed / "metadata.yaml").read_text()
    assert not reindex(crashed).recovered
    assert (crashed / "metadata.yaml").read_text() == before


def test_bad_recordings_are_refused_with_one_line(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(RecordingError, match="not a recording"):
        BagReader(empty)
    with pytest.raises(RecordingError, match="no such file"):
        BagReader(tmp_path / "missing")
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "junk_0.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        BagReader(junk)
    with pytest.raises(RecordingError, match="not an MCAP file"):
        reindex(junk)
    folder = tmp_path / "run"
    write_sample(folder)
    with BagReader(folder) as bag, pytest.raises(RecordingError, match="topic /nope is not in"):
        bag.check_topics(["/nope"])
    with pytest.raises(RecordingError, match="holds a recording already"):
        BagWriter(folder)
    cut = tmp_path / "cut"
    shutil.copytree(folder, cut)
    (cut / "run_0.mcap").rename(cut / "cut_0.mcap")
    (cut / "cut_0.mcap").write_bytes((cut / "cut_0.mcap").read_bytes()[:20])
    with pytest.raises(RecordingError, match="truncated"):
        BagReader(cut)


def test_io_never_imports_rclpy() -> None:
    code = (
        "import sys, ellipsoid_ros.io.bag, ellipsoid_ros.io.reindex, ellipsoid_ros.io.msgdefs, "
        "ellipsoid_ros.io.summary, ellipsoid_ros.io.commands; "
        "assert 'rclpy' not in sys.modules, 'rclpy imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
