"""What a recording says about its run, computed from the recorded messages (no rclpy).

Messages are decoded with the schemas stored in the file (mcap_ros2's dynamic
decoder) and read with the wire conventions of ARCHITECTURE: an ellipsoid in a
``PoseWithCovarianceStamped`` is its position (centre) and the top-left ``n × n``
block of the row-major 6 × 6 covariance (``Q``); an obstacle ``Marker`` (SPHERE)
has its centre in ``pose.position``, its principal axes in ``pose.orientation``
and full axis lengths in ``scale``, keyed by ``(ns, id)`` with ADD/MODIFY, DELETE
and DELETEALL.

Topics are found by their last components (``container/setpoint``, ``target``,
``obstacles``, ``formation/poses``, ``formation/goals``), so a namespaced run reads
the same.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.ellipsoid import signed_distances
from ..core.formation import min_separation
from ..core.validation import FloatArray
from .bag import BagReader
from .figures import ObstacleTrack

__all__ = [
    "DEFAULT_TOLERANCE_CENTER",
    "DEFAULT_TOLERANCE_CONFIGURATION",
    "RunData",
    "RunSummary",
    "TopicStats",
    "extract_run",
    "summarize_run",
    "topic_stats",
]

#: ``ε_q`` and ``ε_Q`` of the target set M (MATH §3) when the recording does not say otherwise.
DEFAULT_TOLERANCE_CENTER = 0.05
DEFAULT_TOLERANCE_CONFIGURATION = 0.05

# visualization_msgs/Marker actions
_ADD, _MODIFY, _DELETE, _DELETEALL = 0, 1, 2, 3


def _match(name: str, suffix: str) -> bool:
    return name == "/" + suffix or name.endswith("/" + suffix)


def _find(reader: BagReader, suffix: str) -> str | None:
    names = [n for n in reader.topics if _match(n, suffix)]
    return sorted(names, key=len)[0] if names else None


def _rotation(orientation: Any) -> FloatArray:
    x, y, z, w = (float(orientation.x), float(orientation.y), float(orientation.z), float(orientation.w))
    norm = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _position(point: Any, n: int) -> FloatArray:
    return np.array([float(point.x), float(point.y), float(point.z)])[:n]


def _ellipsoid_of_pose(msg: Any, n: int) -> tuple[FloatArray, FloatArray]:
    cov = np.asarray(list(msg.pose.covariance), dtype=np.float64).reshape(6, 6)
    Q = cov[:n, :n]
    return _position(msg.pose.pose.position, n), 0.5 * (Q + Q.T)


def _dimension_of_pose(msg: Any) -> int:
    cov = list(msg.pose.covariance)
    return 3 if len(cov) == 36 and float(cov[14]) > 0.0 else 2


def _configuration_of_marker(marker: Any, n: int) -> FloatArray:
    R = _rotation(marker.pose.orientation)
    radii = 0.5 * np.array([float(marker.scale.x), float(marker.scale.y), float(marker.scale.z)])
    Q3 = (R * radii**2) @ R.T
    Q = Q3[:n, :n]
    return 0.5 * (Q + Q.T)


@dataclass
class _ObstacleHistory:
    name: str
    t: list[float] = field(default_factory=list)
    centers: list[FloatArray] = field(default_factory=list)
    configuration: FloatArray | None = None


@dataclass(frozen=True)
class TopicStats:
    """Count, first/last receive time (s since the recording's start) and mean rate of one topic."""

    name: str
    type: str
    count: int
    first: float
    last: float
    qos: str

    @property
    def rate(self) -> float:
        span = self.last - self.first
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


@dataclass(frozen=True)
class RunData:
    """The run as arrays, times in seconds since the recording's first message.

    Attributes
    ----------
    t, q, Q : container setpoints, shapes (T,), (T, n), (T, n, n)
    target : (center, configuration) of the last target, or None
    obstacles : tracks of every obstacle seen
    obstacle_states : (t_k, {key: (center, Q)}) after each obstacles message
    members : (t (K,), positions (K, N, n)) from formation/poses (else goals), or None
    members_topic : the topic the members came from
    """

    dimension: int
    t: FloatArray
    q: FloatArray
    Q: FloatArray
    target: tuple[FloatArray, FloatArray] | None
    obstacles: list[ObstacleTrack]
    obstacle_states: list[tuple[float, dict[str, tuple[FloatArray, FloatArray]]]]
    members: tuple[FloatArray, FloatArray] | None
    members_topic: str | None
    planner_report: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class RunSummary:
    """The run in numbers (``nan`` or ``None`` where the recording has nothing to say)."""

    setpoints: int
    final_center: FloatArray | None
    reached_target: bool | None
    center_error: float
    configuration_error: float
    min_clearance: float
    min_clearance_time: float
    min_clearance_obstacle: str
    obstacles: int
    members: int
    min_separation: float
    min_separation_time: float
    target_source: str = ""


def topic_stats(reader: BagReader) -> list[TopicStats]:
    """Per-topic counts and receive-time span, from one pass over the log times."""
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    for message in reader.messages():
        first.setdefault(message.topic, message.log_time)
        last[message.topic] = message.log_time
    start = reader.start_ns
    result = []
    for name, info in reader.topics.items():
        profiles = info.offered_qos_profiles
        qos = (
            f"{'best_effort' if info.best_effort else 'reliable'}, "
            f"{'transient_local' if info.transient_local else 'volatile'}"
            if profiles
            else "unknown"
        )
        result.append(
            TopicStats(
                name,
                info.type,
                info.message_count,
                (first.get(name, start) - start) * 1e-9,
                (last.get(name, start) - start) * 1e-9,
                qos,
            )
        )
    return result


def _members(reader: BagReader, topic: str, start: int, n: int) -> tuple[FloatArray, FloatArray] | None:
    times: list[float] = []
    frames: list[FloatArray] = []
    for message, msg in reader.decoded([topic]):
        points = np.array([_position(p.position, n) for p in msg.poses]).reshape(-1, n)
        times.append((message.log_time - start) * 1e-9)
        frames.append(points)
    if not frames:
        return None
    sizes = [f.shape[0] for f in frames]
    size = max(set(sizes), key=sizes.count)  # the usual member count; odd frames are skipped
    keep = [i for i, s in enumerate(sizes) if s == size and s > 0]
    if not keep:
        return None
    return np.array([times[i] for i in keep]), np.stack([frames[i] for i in keep])


def extract_run(reader: BagReader) -> RunData:
    """Arrays of the container, target, obstacles and members from a recording."""
    start = reader.start_ns
    setpoint_topic = _find(reader, "container/setpoint")
    target_topic = _find(reader, "target")
    obstacles_topic = _find(reader, "obstacles")

    setpoints = list(reader.decoded([setpoint_topic])) if setpoint_topic else []
    targets = list(reader.decoded([target_topic])) if target_topic else []
    probe = setpoints[0][1] if setpoints else targets[0][1] if targets else None
    n = _dimension_of_pose(probe) if probe is not None else 2

    t = np.array([(m.log_time - start) * 1e-9 for m, _ in setpoints], dtype=np.float64)
    q = np.zeros((len(setpoints), n))
    Q = np.zeros((len(setpoints), n, n))
    for k, (_, msg) in enumerate(setpoints):
        q[k], Q[k] = _ellipsoid_of_pose(msg, n)
    target = _ellipsoid_of_pose(targets[-1][1], n) if targets else None

    histories: dict[str, _ObstacleHistory] = {}
    current: dict[str, tuple[FloatArray, FloatArray]] = {}
    states: list[tuple[float, dict[str, tuple[FloatArray, FloatArray]]]] = []
    if obstacles_topic:
        for message, msg in reader.decoded([obstacles_topic]):
            when = (message.log_time - start) * 1e-9
            for marker in msg.markers:
                action = int(marker.action)
                key = f"{marker.ns}/{marker.id}"
                if action == _DELETEALL:
                    current.clear()
                elif action == _DELETE:
                    current.pop(key, None)
                elif action in (_ADD, _MODIFY):
                    center = _position(marker.pose.position, n)
                    configuration = _configuration_of_marker(marker, n)
                    current[key] = (center, configuration)
                    history = histories.setdefault(key, _ObstacleHistory(str(marker.text) or key))
                    history.t.append(when)
                    history.centers.append(center)
                    history.configuration = configuration
            states.append((when, dict(current)))
    tracks = [
        ObstacleTrack(h.name, np.array(h.t), np.array(h.centers), h.configuration)
        for h in histories.values()
        if h.configuration is not None
    ]

    members = None
    members_topic = None
    for suffix in ("formation/poses", "formation/goals"):
        topic = _find(reader, suffix)
        if topic:
            members = _members(reader, topic, start, n)
            if members is not None:
                members_topic = topic
                break
    report: dict[str, str] = {}
    diagnostics_topic = _find(reader, "diagnostics")
    if diagnostics_topic:
        for _, msg in reader.decoded([diagnostics_topic]):
            for status in msg.status:
                if "planner" in str(status.name):
                    report = {str(kv.key): str(kv.value) for kv in status.values}
    return RunData(n, t, q, Q, target, tracks, states, members, members_topic, report)


def _number(text: str | None) -> float:
    try:
        return float(text) if text is not None else math.nan
    except ValueError:
        return math.nan


def _state_at(states: list[tuple[float, dict[str, Any]]], times: FloatArray) -> list[int]:
    """Index of the obstacle state in force at each time (−1 before the first)."""
    marks = np.array([s[0] for s in states])
    return [int(i) - 1 for i in np.searchsorted(marks, times, side="right")]


def summarize_run(
    run: RunData,
    tolerance_center: float = DEFAULT_TOLERANCE_CENTER,
    tolerance_configuration: float = DEFAULT_TOLERANCE_CONFIGURATION,
) -> RunSummary:
    """Did the container reach the target, its smallest clearance, the members' smallest separation.

    The clearance at each setpoint is the exact signed distance (MATH §3) between the
    container ``E(q, Q)`` and every obstacle in force when the setpoint was received
    (the last obstacles message before it).
    """
    T = run.t.shape[0]
    final = run.q[-1] if T else None
    reached: bool | None = None
    center_error = configuration_error = math.nan
    source = ""
    if T and run.target is not None:
        center_error = float(np.linalg.norm(run.q[-1] - run.target[0]))
        configuration_error = float(np.linalg.norm(run.Q[-1] - run.target[1]))
        reached = center_error <= tolerance_center and configuration_error <= tolerance_configuration
        source = "target topic"
    elif "reached_target" in run.planner_report:
        # no target on the wire (the planner took it from its scenario): its own last word
        report = run.planner_report
        reached = report["reached_target"] == "true"
        center_error = _number(report.get("terminal_center_error"))
        configuration_error = _number(report.get("terminal_configuration_error"))
        source = "planner diagnostics"

    best, best_t, best_name = math.inf, math.nan, ""
    if T and run.obstacle_states:
        indices = _state_at(run.obstacle_states, run.t)
        pairs: list[tuple[int, str, FloatArray, FloatArray]] = []
        for k, index in enumerate(indices):
            if index < 0:
                continue
            for key, (center, configuration) in run.obstacle_states[index][1].items():
                pairs.append((k, key, center, configuration))
        if pairs:
            ks = np.array([p[0] for p in pairs])
            values = signed_distances(
                run.q[ks], run.Q[ks], np.array([p[2] for p in pairs]), np.array([p[3] for p in pairs])
            ).values
            i = int(np.argmin(values))
            best, best_t, best_name = float(values[i]), float(run.t[ks[i]]), pairs[i][1]

    separation, separation_t, count = math.inf, math.nan, 0
    if run.members is not None:
        times, positions = run.members
        count = positions.shape[1]
        for when, points in zip(times, positions, strict=True):
            d = min_separation(points)
            if d < separation:
                separation, separation_t = d, float(when)
    return RunSummary(
        setpoints=T,
        final_center=final,
        reached_target=reached,
        center_error=center_error,
        configuration_error=configuration_error,
        min_clearance=best,
        min_clearance_time=best_t,
        min_clearance_obstacle=best_name,
        obstacles=len(run.obstacles),
        members=count,
        min_separation=separation,
        min_separation_time=separation_t,
        target_source=source,
    )


def format_vector(values: Iterable[float]) -> str:
    return "[" + ", ".join(f"{v:.3f}" for v in values) + "]"
