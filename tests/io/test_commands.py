"""``ellipsoid info / plot / reindex`` as functions: output, run summary against closed forms, bad input.

The recording is made with :class:`BagWriter` from rclpy-serialized messages: a
container that moves from (0, 0) to the target (4, 4) past a round obstacle, and
four members on a square. With balls the clearance has a closed form,
``|c1 − c2| − r1 − r2``, and the members' separation is the square's side.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Pose, PoseArray, PoseWithCovarianceStamped
from rclpy.serialization import serialize_message
from visualization_msgs.msg import Marker, MarkerArray

from ellipsoid_ros.io.bag import BagReader, BagWriter, QosProfile, TopicInfo
from ellipsoid_ros.io.commands import run_info, run_plot, run_reindex
from ellipsoid_ros.io.summary import extract_run, summarize_run

R_CONTAINER = 0.5
R_OBSTACLE = 0.4
OBSTACLE = np.array([2.0, 2.9])
SIDE = 0.3
T0 = 1_760_000_000_000_000_000
SETPOINT_TYPE = "geometry_msgs/msg/PoseWithCovarianceStamped"


def ball_pose(center: np.ndarray, radius: float) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = "map"
    msg.pose.pose.position.x, msg.pose.pose.position.y = float(center[0]), float(center[1])
    msg.pose.pose.orientation.w = 1.0
    cov = [0.0] * 36
    cov[0] = cov[7] = radius**2
    msg.pose.covariance = cov
    return msg


def obstacle_markers(center: np.ndarray) -> MarkerArray:
    clear = Marker(action=Marker.DELETEALL)
    rock = Marker(ns="obstacles", id=1, type=Marker.SPHERE, action=Marker.ADD, text="rock")
    rock.pose.position.x, rock.pose.position.y = float(center[0]), float(center[1])
    rock.pose.orientation.w = 1.0
    rock.scale.x = rock.scale.y = 2 * R_OBSTACLE
    rock.scale.z = 0.01
    for m in (clear, rock):
        m.header.frame_id = "map"
    return MarkerArray(markers=[clear, rock])


def square(center: np.ndarray) -> PoseArray:
    msg = PoseArray()
    msg.header.frame_id = "map"
    for dx, dy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        p = Pose()
        p.position.x, p.position.y = float(center[0] + dx * SIDE / 2), float(center[1] + dy * SIDE / 2)
        p.orientation.w = 1.0
        msg.poses.append(p)
    return msg


def path(k: int, steps: int) -> np.ndarray:
    s = k / (steps - 1)
    return np.array([4.0 * s, 4.0 * s])


def make_recording(folder: Path, steps: int = 101) -> float:
    """Write the run; return the expected smallest clearance."""
    latched = QosProfile(depth=1, durability="transient_local")
    with BagWriter(folder, chunk_size=4096) as bag:
        bag.add_topic(TopicInfo("/obstacles", "visualization_msgs/msg/MarkerArray", (latched,)))
        bag.add_topic(TopicInfo("/target", "geometry_msgs/msg/PoseWithCovarianceStamped", (latched,)))
        bag.add_topic(
            TopicInfo("/container/setpoint", "geometry_msgs/msg/PoseWithCovarianceStamped", (QosProfile(),))
        )
        bag.add_topic(
            TopicInfo(
                "/formation/poses", "geometry_msgs/msg/PoseArray", (QosProfile(reliability="best_effort"),)
            )
        )
        bag.add_topic(TopicInfo("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", (QosProfile(),)))
        bag.write("/obstacles", serialize_message(obstacle_markers(OBSTACLE)), T0)
        bag.write("/target", serialize_message(ball_pose(np.array([4.0, 4.0]), R_CONTAINER)), T0 + 1000)
        for k in range(steps):
            t = T0 + 10_000_000 + k * 20_000_000
            q = path(k, steps)
            bag.write("/container/setpoint", serialize_message(ball_pose(q, R_CONTAINER)), t)
            bag.write("/formation/poses", serialize_message(square(q)), t + 5000)
        bag.write("/diagnostics", serialize_message(DiagnosticArray()), T0 + 2_500_000_000)
    return min(
        float(np.linalg.norm(path(k, steps) - OBSTACLE)) - R_CONTAINER - R_OBSTACLE for k in range(steps)
    )


def test_summary_matches_closed_forms(tmp_path: Path) -> None:
    expected = make_recording(tmp_path / "run")
    with BagReader(tmp_path / "run") as bag:
        run = extract_run(bag)
    summary = summarize_run(run)
    assert summary.setpoints == 101
    assert summary.reached_target is True and summary.center_error < 1e-12
    assert summary.min_clearance == pytest.approx(expected, abs=1e-6)
    assert summary.min_clearance_obstacle == "obstacles/1"
    assert summary.members == 4
    assert summary.min_separation == pytest.approx(SIDE, abs=1e-12)
    assert [o.name for o in run.obstacles] == ["rock"]
    np.testing.assert_allclose(run.obstacles[0].configuration, np.eye(2) * R_OBSTACLE**2, atol=1e-12)


def test_info_prints_topics_counts_rates_and_the_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    expected = make_recording(tmp_path / "run")
    assert run_info(str(tmp_path / "run")) == 0
    out = capsys.readouterr().out
    lines = {line.split()[0]: line for line in out.splitlines() if line.startswith("/")}
    assert set(lines) == {"/obstacles", "/target", "/container/setpoint", "/formation/poses", "/diagnostics"}
    setpoint = lines["/container/setpoint"].split()
    assert setpoint[1] == "geometry_msgs/msg/PoseWithCovarianceStamped" and setpoint[2] == "101"
    assert float(setpoint[3]) == pytest.approx(50.0, rel=1e-6)  # 20 ms apart
    assert "transient_local" in lines["/obstacles"] and "best_effort" in lines["/formation/poses"]
    assert "messages: 205" in out and "duration: 2.500 s" in out
    assert "reached target: yes" in out
    assert f"smallest clearance to the recorded obstacles: {expected:.4f}" in out
    assert "smallest separation 0.3000" in out
    # a bare .mcap file reads the same
    assert run_info(str(tmp_path / "run" / "run_0.mcap")) == 0
    assert "reached target: yes" in capsys.readouterr().out


def test_plot_writes_the_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    make_recording(tmp_path / "run")
    assert run_plot(str(tmp_path / "run"), out=str(tmp_path / "figs")) == 0
    written = [Path(line) for line in capsys.readouterr().out.split()]
    assert written and all(p.is_file() and p.stat().st_size > 1000 for p in written)
    assert {p.name for p in written} >= {"tube.png", "members.png"}
    assert run_plot(str(tmp_path / "run")) == 0  # default: figures/ beside the recording
    assert (tmp_path / "run" / "figures" / "tube.png").is_file()


def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    make_recording(tmp_path / "run")
    empty = tmp_path / "empty"
    empty.mkdir()
    cut = tmp_path / "cut"
    shutil.copytree(tmp_path / "run", cut)
    (cut / "run_0.mcap").rename(cut / "cut_0.mcap")
    data = (cut / "cut_0.mcap").read_bytes()
    (cut / "cut_0.mcap").write_bytes(data[: len(data) // 2])
    junk = tmp_path / "junk.mcap"
    junk.write_text("hello")
    cases = [
        (run_info, empty, "not a recording"),
        (run_info, tmp_path / "nope", "no such file or folder"),
        (run_info, cut, "truncated"),
        (run_info, junk, "not an MCAP file"),
        (run_plot, empty, "not a recording"),
        (run_plot, cut, "truncated"),
        (run_reindex, empty, "not a recording"),
        (run_reindex, junk, "takes the recording folder"),
    ]
    for command, target, message in cases:
        assert command(str(target)) == 2, (command.__name__, target)
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err and "Traceback" not in err, err
    # the cut file is recovered by reindex, then reads
    assert run_reindex(str(cut)) == 0
    assert "recovered" in capsys.readouterr().out
    assert run_info(str(cut)) == 0
    assert math.isfinite(float(capsys.readouterr().out.split("messages: ")[1].split()[0]))
