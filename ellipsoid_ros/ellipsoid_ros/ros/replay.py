"""The ``replay`` executable (node ``ellipsoid_replay``) and ``ellipsoid replay``: a recording, republished.

Messages go out serialized, as recorded, in receive-time (MCAP log time) order,
spaced as they were received, scaled by ``rate``. Each topic gets a publisher with
the QoS its recorded publishers offered: reliable unless one was best effort,
transient local when all were (so a node that starts late still gets the last
obstacles and target). Starting at ``start`` seconds into the recording, the last
earlier message of each transient-local topic is published first, so the state is
what it was at that time.

The playback loop runs in the main thread and sleeps to each message's due time;
publishing needs no executor, and the loop checks the context so SIGINT/SIGTERM end
it at once.
"""

from __future__ import annotations

import importlib
import sys
import time
from collections.abc import Sequence
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.errors import ParameterError, RecordingError
from ..io.bag import BagReader, RecordedMessage, TopicInfo
from .node_support import Parameters, ParameterSpec, at_least, greater_than, non_empty, qos_for

__all__ = ["Replay", "main", "publisher_qos", "run_replay"]

EXIT_OK = 0
EXIT_BAD_INPUT = 2
#: The least history depth of a replayed volatile topic.
REPLAY_MIN_DEPTH = 100


def publisher_qos(topic: TopicInfo) -> QoSProfile:
    """The QoS to offer for a recorded topic (from its recorded publishers' offers)."""
    offered = topic.offered_qos_profiles
    depths = [p.depth for p in offered if p.history == "keep_last" and p.depth > 0]
    if depths:
        depth = max(depths)
    else:
        try:
            depth = qos_for(topic.name).depth
        except KeyError:
            depth = 1 if topic.transient_local else 10
    if not topic.transient_local:
        # a reliable writer drops what a slow reader has not acknowledged once its history is full;
        # replay bursts faster than the original (rate > 1), so keep more (latched topics keep theirs:
        # a late joiner should get what it would have got from the original publisher)
        depth = max(depth, REPLAY_MIN_DEPTH)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if topic.best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if topic.transient_local else DurabilityPolicy.VOLATILE,
    )


def _message_class(type_name: str) -> Any:
    package, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


SPECS = [
    ParameterSpec("recording", "", "rosbag2 folder or .mcap file to replay", check=non_empty, read_only=True),
    ParameterSpec("rate", 1.0, "playback speed factor", check=greater_than(0.0), read_only=True),
    ParameterSpec(
        "topics", [""], "topics to replay (recorded names); empty: all", read_only=True, list_of=str
    ),
    ParameterSpec("loop", False, "start again at the end", read_only=True),
    ParameterSpec(
        "start", 0.0, "seconds into the recording to start at", check=at_least(0.0), read_only=True
    ),
    ParameterSpec(
        "delay", 0.5, "seconds to wait after creating the publishers (discovery)", check=at_least(0.0)
    ),
    ParameterSpec(
        "wait_for_subscribers",
        0,
        "before playing, wait until every volatile topic has this many matched subscriptions",
        check=at_least(0),
        read_only=True,
    ),
    ParameterSpec("wait_timeout", 10.0, "seconds to wait for subscribers at most", check=greater_than(0.0)),
    ParameterSpec(
        "settle",
        1.0,
        "seconds to wait once the subscribers are matched (their side of the match can lag behind)",
        check=at_least(0.0),
    ),
]


class Replay(Node):
    """Republishes a recording; :meth:`play` runs the playback and returns when it is done."""

    def __init__(self, overrides: dict[str, Any] | None = None) -> None:
        from rclpy.parameter import Parameter

        super().__init__(
            "ellipsoid_replay",
            parameter_overrides=[Parameter(k, value=v) for k, v in (overrides or {}).items()],
        )
        self.params = Parameters(self, SPECS)
        values = self.params.values
        self.rate = float(values["rate"])
        self.loop = bool(values["loop"])
        self.start_s = float(values["start"])
        self.delay = float(values["delay"])
        self.wait_for_subscribers = int(values["wait_for_subscribers"])
        self.wait_timeout = float(values["wait_timeout"])
        self.settle = float(values["settle"])
        try:
            self.reader = BagReader(values["recording"])
            wanted = [t for t in values["topics"] if t]
            self.topics = self.reader.check_topics(wanted) if wanted else list(self.reader.topics)
        except RecordingError as exc:
            raise ParameterError(f"parameter 'recording': {exc}") from None
        self.published = 0
        self._replayed: dict[str, Any] = {}
        infos = self.reader.topics
        for name in self.topics:
            info = infos[name]
            try:
                msg_class = _message_class(info.type)
            except (ImportError, AttributeError, ValueError):
                self.get_logger().warning(f"not replaying {name}: message type {info.type} is not installed")
                continue
            self._replayed[name] = self.create_publisher(msg_class, name, publisher_qos(info))
        self.get_logger().info(
            f"replaying {self.reader.mcap_path} ({len(self._replayed)} topics, rate {self.rate:g})"
        )

    def _ok(self) -> bool:
        return self.context.ok()

    def _sleep_until(self, due: float) -> bool:
        while self._ok():
            remaining = due - time.monotonic()
            if remaining <= 0:
                return True
            time.sleep(min(remaining, 0.05))
        return False

    def _wait_for_matches(self) -> None:
        """Until every volatile topic has its subscribers, then ``settle`` seconds more.

        The publisher's match count says the publisher knows the subscription; the subscription
        can take longer to know the publisher (under load, up to seconds), and what is published
        before that is lost to it. ``settle`` covers that lag.
        """
        if self.wait_for_subscribers <= 0:
            return
        deadline = time.monotonic() + self.wait_timeout
        while self._ok() and time.monotonic() < deadline:
            if not self._unmatched():
                self._sleep_until(time.monotonic() + self.settle)
                return
            time.sleep(0.02)
        missing = self._unmatched()
        if missing:
            self.get_logger().warning(f"playing without enough subscribers on {', '.join(missing)}")

    def _unmatched(self) -> list[str]:
        """Volatile topics with fewer matched subscriptions than wanted (latched ones reach late joiners)."""
        wanted = self.wait_for_subscribers
        topics = self.reader.topics
        return [
            n
            for n, p in self._replayed.items()
            if not topics[n].transient_local and p.get_subscription_count() < wanted
        ]

    def _publish(self, message: RecordedMessage) -> None:
        publisher = self._replayed.get(message.topic)
        if publisher is not None:
            publisher.publish(message.data)
            self.published += 1

    def play(self) -> int:
        """Play the recording (repeatedly with ``loop``); return the number of messages published."""
        if not self._sleep_until(time.monotonic() + self.delay):
            return self.published
        self._wait_for_matches()
        names = list(self._replayed)
        latched = {n for n in names if self.reader.topics[n].transient_local}
        begin_ns = self.reader.start_ns + round(self.start_s * 1e9)
        while self._ok():
            # The state at the start point: the last message of every transient-local topic before it.
            before: dict[str, RecordedMessage] = {}
            clock_start: float | None = None
            first_ns = begin_ns
            for message in self.reader.messages(names):
                if message.log_time < begin_ns:
                    if message.topic in latched:
                        before[message.topic] = message
                    continue
                if clock_start is None:
                    for held in sorted(before.values(), key=lambda m: m.log_time):
                        self._publish(held)
                    clock_start = time.monotonic()
                    first_ns = message.log_time if not before else begin_ns
                due = clock_start + (message.log_time - first_ns) * 1e-9 / self.rate
                if not self._sleep_until(due):
                    return self.published
                self._publish(message)
            if clock_start is None:  # nothing at or after the start point
                for held in sorted(before.values(), key=lambda m: m.log_time):
                    self._publish(held)
            if not self.loop:
                break
        return self.published

    def destroy_node(self) -> None:
        try:
            self.reader.close()
        finally:
            super().destroy_node()


def _run(args: Sequence[str] | None, overrides: dict[str, Any] | None) -> int:
    from rclpy.executors import ExternalShutdownException

    try:
        rclpy.init(args=list(args) if args is not None else None)
    except Exception as exc:  # an unreadable params file: rclpy raises RCLError
        print(
            f"ellipsoid replay: cannot start: {str(exc).splitlines()[0] if str(exc) else exc}",
            file=sys.stderr,
        )
        return EXIT_BAD_INPUT
    node: Replay | None = None
    try:
        node = Replay(overrides)
        count = node.play()
        if node.context.ok():
            node.get_logger().info(f"replayed {count} messages")
        else:  # stopped by SIGINT/SIGTERM: rosout is gone with the context
            print(f"[ellipsoid_replay] replayed {count} messages", file=sys.stderr, flush=True)
        # Let reliable readers acknowledge the last messages before the publishers go.
        for publisher in node._replayed.values():
            if node.context.ok():
                publisher.wait_for_all_acked(Duration(seconds=1.0))
        return EXIT_OK
    except ParameterError as exc:
        print(f"ellipsoid replay: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (KeyboardInterrupt, ExternalShutdownException):
        return EXIT_OK
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except Exception:  # after a shutdown by signal there is nothing left to release
                pass
        rclpy.try_shutdown()


def run_replay(
    path: str,
    rate: float = 1.0,
    topics: Sequence[str] | None = None,
    loop: bool = False,
    start: float = 0.0,
) -> int:
    """``ellipsoid replay``: check the arguments and the recording, then play it; return the exit code."""
    if not rate > 0:
        print(f"ellipsoid replay: --rate: expected a number > 0, got {rate}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not start >= 0:
        print(f"ellipsoid replay: --start: expected a number >= 0, got {start}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        with BagReader(path) as reader:
            checked = reader.check_topics(topics) if topics else []
            duration = reader.duration_ns * 1e-9
    except RecordingError as exc:
        print(f"ellipsoid replay: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if start > duration:
        print(f"ellipsoid replay: --start {start:g} s is past the end ({duration:.3f} s)", file=sys.stderr)
        return EXIT_BAD_INPUT
    overrides = {
        "recording": str(path),
        "rate": float(rate),
        "topics": checked or [""],
        "loop": bool(loop),
        "start": float(start),
    }
    return _run(None, overrides)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run ellipsoid_ros replay --ros-args -p recording:=DIR``."""
    return _run(args, None)


if __name__ == "__main__":
    sys.exit(main())
