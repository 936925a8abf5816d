"""The recorder node in-process: messages that queued up while it was busy are taken in one callback."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import rclpy
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader

from ellipsoid_ros.ros.recorder import DRAIN_LIMIT, Recorder

TOPIC = "/burst/setpoint"


def numbered(i: int) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped()
    msg.header.frame_id = "map"
    msg.pose.pose.position.x = float(i)
    msg.pose.pose.orientation.w = 1.0
    return msg


def spin_until(
    executor: SingleThreadedExecutor, condition: Callable[[], bool], what: str, timeout: float = 20.0
) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        executor.spin_once(timeout_sec=0.05)


def test_a_backlog_is_written_in_one_callback_in_order_and_complete(tmp_path: Path) -> None:
    context = rclpy.context.Context()
    rclpy.init(context=context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    folder = tmp_path / "burst"
    talker = rclpy.create_node("burst_talker", context=context)
    recorder = None
    try:
        publisher = talker.create_publisher(
            PoseWithCovarianceStamped, TOPIC, QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE)
        )
        recorder = Recorder(
            context=context,
            parameter_overrides=[Parameter("output", value=str(folder)), Parameter("topics", value=[TOPIC])],
        )
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(recorder)
        spin_until(
            executor,
            lambda: TOPIC in recorder._recorded and publisher.get_subscription_count() >= 1,
            "the recorder to subscribe",
        )
        sent = 3 * DRAIN_LIMIT
        for i in range(sent):
            publisher.publish(numbered(i))
        time.sleep(1.0)  # the recorder does not spin: the messages wait in its reader's queue
        spin_until(executor, lambda: recorder.received > 0, "the first callback")
        # one executor callback: its own message and DRAIN_LIMIT more from the queue
        assert recorder.received == 1 + DRAIN_LIMIT
        spin_until(executor, lambda: recorder.received >= sent, "the rest of the backlog")
        assert recorder.received == sent
    finally:
        if recorder is not None:
            recorder.destroy_node()
        talker.destroy_node()
        rclpy.try_shutdown(context=context)
    with AnyReader([folder]) as reader:
        xs = [reader.deserialize(raw, c.msgtype).pose.pose.position.x for c, _, raw in reader.messages()]
    assert xs == [float(i) for i in range(sent)]
