"""The ``recorder`` executable (node ``ellipsoid_recorder``): topics to a rosbag2-compatible MCAP folder.

Messages are taken serialized (``raw=True``) and written as they came, with the
receive time as MCAP log time and the source time as publish time, as rosbag2's
recorder does. rclpy's executor hands over one message per wake-up, which costs far
more than writing it, so each callback also takes what has queued up behind its
message (at most ``DRAIN_LIMIT``): a burst, or a rate above what one wake-up per
message sustains, is written in batches instead of overflowing the queue.

A topic is subscribed when it shows up with at least one publisher and a type
(polled with ``get_topic_names_and_types``), with a QoS that every publisher can
match: reliable unless a publisher is best effort, transient local only when every
publisher offers it. The publishers' offered QoS goes into the
channel metadata and ``metadata.yaml`` so that replay and ``ros2 bag play`` can
offer the same.

The file is written by :class:`~ellipsoid_ros.io.bag.BagWriter`; it is closed (and
``metadata.yaml`` written) when the node is destroyed, which
:func:`~ellipsoid_ros.ros.node_support.run_node` does after SIGINT or SIGTERM.
"""

from __future__ import annotations

import importlib
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.errors import ParameterError, RecordingError
from ..io.bag import INFINITE_DURATION_NS, BagWriter, QosProfile, TopicInfo
from .conversions import diagnostic_status
from .node_support import TOPIC_QOS, Parameters, ParameterSpec, at_least, greater_than, qos_for, run_node

__all__ = [
    "DEFAULT_TOPICS",
    "DRAIN_LIMIT",
    "Recorder",
    "default_output",
    "main",
    "offered_profile",
    "subscription_qos",
]

#: At most this many queued messages of a topic are written per executor callback, so that
#: a flood on one topic leaves the timers and the other topics their turn.
DRAIN_LIMIT = 64

#: Every topic of ARCHITECTURE's table, relative to the node's namespace.
DEFAULT_TOPICS = [name for name in TOPIC_QOS if name != "member_goal"]


def default_output() -> str:
    """``runs/<UTC timestamp>``, the folder a recording goes to unless ``output`` says otherwise."""
    return str(Path("runs") / datetime.now(UTC).strftime("%Y%m%d-%H%M%S"))


def _duration_ns(duration: Any) -> int:
    ns = int(duration.nanoseconds)
    return INFINITE_DURATION_NS if ns >= INFINITE_DURATION_NS else ns


def offered_profile(qos: QoSProfile) -> QosProfile:
    """A publisher's rclpy QoS in rosbag2's serialized vocabulary."""
    return QosProfile(
        history=qos.history.short_key,
        depth=int(qos.depth),
        reliability=qos.reliability.short_key,
        durability=qos.durability.short_key,
        deadline_ns=_duration_ns(qos.deadline),
        lifespan_ns=_duration_ns(qos.lifespan),
        liveliness=qos.liveliness.short_key,
        liveliness_lease_duration_ns=_duration_ns(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions),
    )


def subscription_qos(offered: list[QosProfile], depth: int) -> QoSProfile:
    """A subscription QoS every offer matches; transient local only if all publishers offer it."""
    reliable = bool(offered) and all(p.reliability == "reliable" for p in offered)
    latched = bool(offered) and all(p.durability == "transient_local" for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def _message_class(type_name: str) -> Any:
    package, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def _type_hash(info: Any) -> str:
    type_hash = getattr(info, "topic_type_hash", None)
    if type_hash is None or getattr(type_hash, "version", -1) != 1:
        return ""
    return "RIHS01_" + bytes(type_hash.value).hex()


SPECS = [
    ParameterSpec(
        "output",
        "",
        "recording folder (must not hold a recording yet); empty: runs/<UTC timestamp>",
        read_only=True,
    ),
    ParameterSpec(
        "topics",
        list(DEFAULT_TOPICS),
        "topics to record; relative names resolve in the node's namespace",
        read_only=True,
        list_of=str,
    ),
    ParameterSpec(
        "all_topics", False, "record every topic that appears (as ros2 bag record -a)", read_only=True
    ),
    ParameterSpec("chunk_size", 65536, "bytes per MCAP chunk", check=at_least(1024), read_only=True),
    ParameterSpec(
        "flush_period", 0.5, "seconds after which a chunk is written out anyway", check=greater_than(0.0)
    ),
    ParameterSpec(
        "discovery_period", 0.2, "seconds between two polls for new topics", check=greater_than(0.0)
    ),
    ParameterSpec("queue_depth", 1000, "subscription history depth", check=at_least(1), read_only=True),
    ParameterSpec("diagnostics_rate", 1.0, "diagnostics per second", check=greater_than(0.0), read_only=True),
]


class Recorder(Node):
    """Records topics (serialized, as they arrive) into a rosbag2 folder."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("ellipsoid_recorder", **kwargs)
        self.params = Parameters(self, SPECS)
        output = self.params["output"] or default_output()
        self._wanted = {self.resolve_topic_name(name) for name in self.params["topics"]}
        self._all = bool(self.params["all_topics"])
        try:
            self.bag = BagWriter(
                output,
                chunk_size=int(self.params["chunk_size"]),
                flush_period=float(self.params["flush_period"]),
                custom_data={"recorder": "ellipsoid_ros", "namespace": self.get_namespace()},
            )
        except (RecordingError, OSError) as exc:
            raise ParameterError(f"parameter 'output': {exc}") from None
        self._recorded: dict[str, Any] = {}
        self._refused: set[str] = set()
        self.received = 0
        self._discover()
        self.create_timer(float(self.params["discovery_period"]), self._discover)
        self.create_timer(min(float(self.params["flush_period"]), 0.5), self.bag.flush_if_due)
        self._diagnostics = self.create_publisher(DiagnosticArray, "diagnostics", qos_for("diagnostics"))
        self._last_count = 0
        self._last_time = time.monotonic()
        self.create_timer(1.0 / float(self.params["diagnostics_rate"]), self._publish_diagnostics)
        self.get_logger().info(f"recording to {self.bag.folder} ({self.bag.mcap_path.name})")

    def _discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if name in self._recorded or name in self._refused:
                continue
            if not (self._all or name in self._wanted):
                continue
            if len(types) != 1:
                self.get_logger().warning(f"not recording {name}: it has {len(types)} types {types}")
                self._refused.add(name)
                continue
            publishers = self.get_publishers_info_by_topic(name)
            if not publishers:
                continue  # no offer to match yet; the QoS would be a guess
            self._subscribe(name, types[0], publishers)

    def _subscribe(self, name: str, type_name: str, publishers: list[Any]) -> None:
        try:
            msg_class = _message_class(type_name)
        except (ImportError, AttributeError, ValueError):
            self.get_logger().warning(f"not recording {name}: message type {type_name} is not installed")
            self._refused.add(name)
            return
        offered = [offered_profile(p.qos_profile) for p in publishers]
        topic = TopicInfo(name, type_name, tuple(offered), _type_hash(publishers[0]))
        try:
            self.bag.add_topic(topic)
        except RecordingError as exc:
            self.get_logger().warning(f"not recording {name}: {exc}")
            self._refused.add(name)
            return
        qos = subscription_qos(offered, int(self.params["queue_depth"]))

        def write(data: bytes, info: Any) -> None:
            received = int(info.get("received_timestamp", 0)) or time.time_ns()
            sent = int(info.get("source_timestamp", 0)) or received
            self.bag.write(name, data, received, sent)
            self.received += 1

        def on_message(data: bytes, info: Any) -> None:
            write(data, info)
            # The executor hands over one message per wake-up, at many times the cost of
            # writing it; what has queued up meanwhile is taken here, as the executor would.
            handle = subscription.handle
            for _ in range(DRAIN_LIMIT):
                with handle:
                    taken = handle.take_message(msg_class, True)
                if taken is None:
                    break
                write(*taken)

        subscription = self.create_subscription(msg_class, name, on_message, qos, raw=True)
        self._recorded[name] = subscription
        self.get_logger().info(
            f"recording {name} [{type_name}] ({qos.reliability.short_key}, {qos.durability.short_key}, "
            f"{len(publishers)} publisher(s))"
        )

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        count = self.bag.message_count
        rate = (count - self._last_count) / max(now - self._last_time, 1e-9)
        self._last_count, self._last_time = count, now
        try:
            size = self.bag.mcap_path.stat().st_size
        except OSError:
            size = 0
        values: dict[str, Any] = {
            "output": str(self.bag.folder),
            "topics_recorded": len(self._recorded),
            "messages": count,
            "messages_per_second": rate,
            "file_bytes_on_disk": size,
            "not_recorded": ", ".join(sorted(self._refused)),
        }
        values.update({f"count {name}": info.message_count for name, info in self.bag.topics.items()})
        level = "WARN" if self._refused else "OK"
        message = f"recording {len(self._recorded)} topics" + (
            f", {len(self._refused)} refused" if self._refused else ""
        )
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [diagnostic_status(f"{self.get_name()}: recording", level, message, values)]
        self._diagnostics.publish(array)

    def destroy_node(self) -> None:
        """Close the recording (summary, footer, ``metadata.yaml``) before the node goes."""
        try:
            self.bag.close()
            # after SIGINT/SIGTERM the context is gone and rosout with it: say it on stderr
            print(
                f"[ellipsoid_recorder] recorded {self.bag.message_count} messages to {self.bag.folder}",
                file=sys.stderr,
                flush=True,
            )
        finally:
            super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run ellipsoid_ros recorder`` and ``ellipsoid run recorder``."""
    return run_node(Recorder, args=args, name="ellipsoid_recorder")


if __name__ == "__main__":
    sys.exit(main())
