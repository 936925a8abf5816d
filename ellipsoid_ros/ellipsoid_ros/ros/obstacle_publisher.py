"""The obstacle publisher (node ``obstacle_publisher``): a scenario's obstacles on ``obstacles``.

Publishes at ``publish_rate`` a ``MarkerArray`` holding the full set: a
``DELETEALL`` marker first, then one ``SPHERE`` per obstacle (ns ``namespace``,
id its index in the scenario), reliable and transient local, so a subscriber that
joins late gets the whole set. A moving obstacle is drawn where it is now,
``q_b(t) = q_b + (t − t0)·v`` with ``t − t0`` the time since the node started.

    ros2 run ellipsoid_ros obstacle_publisher --ros-args --params-file config/obstacles.yaml
"""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.time import Time
from visualization_msgs.msg import MarkerArray

from ..core.errors import ScenarioError
from ..core.scenario import load_scenario
from . import conversions as conv
from .node_support import Parameters, ParameterSpec, greater_than, non_empty, qos_for, resolve_path, run_node

NODE_NAME = "obstacle_publisher"


def _color_check(value: list[float]) -> str | None:
    if len(value) != 4 or not all(0.0 <= c <= 1.0 for c in value):
        return f"expected 4 numbers (r, g, b, a) in [0, 1], got {value!r}"
    return None


PARAMETERS = [
    ParameterSpec("scenario", "", "scenario file whose obstacles are published", non_empty, read_only=True),
    ParameterSpec("frame_id", "", "frame of the markers (empty: the scenario's frame_id)", read_only=True),
    ParameterSpec("publish_rate", 2.0, "full sets per second", greater_than(0.0)),
    ParameterSpec("namespace", "obstacles", "marker namespace (ns) of the obstacles", non_empty),
    ParameterSpec("color", [0.8, 0.3, 0.2, 0.6], "marker colour r, g, b, a", _color_check),
    ParameterSpec("diagnostics_rate", 1.0, "diagnostics per second", greater_than(0.0)),
]


class ObstaclePublisher(Node):
    """Publishes the obstacles of a scenario file as full marker sets."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.params = Parameters(self, PARAMETERS, on_change=self._on_parameters_changed)
        path = resolve_path(self.params["scenario"])
        try:
            self.scenario = load_scenario(path)
        except ScenarioError as exc:  # names the file and the field; run_node exits 2
            raise ScenarioError(f"parameter 'scenario': {exc}") from None
        conv.check_dimension(self.scenario.dimension)  # markers carry 2-D or 3-D ellipsoids
        self.frame_id: str = self.params["frame_id"] or self.scenario.frame_id
        self.sets_published = 0
        self.publisher = self.create_publisher(MarkerArray, "obstacles", qos_for("obstacles"))
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "diagnostics", qos_for("diagnostics"))
        self.timer = self.create_timer(1.0 / self.params["publish_rate"], lambda: self.publish_set())
        self.diagnostics_timer = self.create_timer(
            1.0 / self.params["diagnostics_rate"], self._publish_diagnostics
        )
        moving = sum(o.moving for o in self.scenario.obstacles)
        self.get_logger().info(
            f"obstacle_publisher ready: {len(self.scenario.obstacles)} obstacles ({moving} moving) "
            f"from {path}, frame '{self.frame_id}'"
        )
        # t = t0 at the first set, which is stamped with this same instant
        self.start = self.get_clock().now()
        self.publish_set(self.start)

    def elapsed(self) -> float:
        """Seconds since the first set (the node clock, so ``use_sim_time`` works)."""
        return float((self.get_clock().now() - self.start).nanoseconds) * 1e-9

    def markers(self, now: Time | None = None) -> MarkerArray:
        """The full set at ``now`` (default: the node clock's now): DELETEALL, then one SPHERE per obstacle.

        Every marker is stamped ``now`` and a moving obstacle is at ``q_b + (now − start)·v``.
        """
        p = self.params
        now = self.get_clock().now() if now is None else now
        t = self.scenario.t0 + float((now - self.start).nanoseconds) * 1e-9
        stamp = now.to_msg()
        r, g, b, a = p["color"]
        # DELETEALL with an empty ns clears everything, in RViz as in the planner (ARCHITECTURE)
        markers = [conv.delete_all_marker(self.frame_id, stamp)]
        for i, obstacle in enumerate(self.scenario.obstacles):
            markers.append(
                conv.marker_from_ellipsoid(
                    obstacle.center_at(t, self.scenario.t0),
                    obstacle.configuration,
                    ns=p["namespace"],
                    id=i,
                    frame_id=self.frame_id,
                    stamp=stamp,
                    color=(r, g, b),
                    alpha=a,
                )
            )
        return MarkerArray(markers=markers)

    def publish_set(self, now: Time | None = None) -> None:
        self.publisher.publish(self.markers(now))
        self.sets_published += 1

    def _publish_diagnostics(self) -> None:
        values: dict[str, Any] = {
            "obstacles": len(self.scenario.obstacles),
            "moving": sum(o.moving for o in self.scenario.obstacles),
            "sets_published": self.sets_published,
            "elapsed": self.elapsed(),
            "scenario": self.scenario.name,
        }
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.header.frame_id = self.frame_id
        array.status = [conv.diagnostic_status(f"{self.get_name()}: obstacles", "OK", "publishing", values)]
        self.diagnostics_pub.publish(array)

    def _on_parameters_changed(self, names: set[str]) -> None:
        if "publish_rate" in names:
            self.timer.cancel()
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / self.params["publish_rate"], lambda: self.publish_set())
        if "diagnostics_rate" in names:
            self.diagnostics_timer.cancel()
            self.destroy_timer(self.diagnostics_timer)
            self.diagnostics_timer = self.create_timer(
                1.0 / self.params["diagnostics_rate"], self._publish_diagnostics
            )
        if names & {"namespace", "color"}:
            self.publish_set()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run ellipsoid_ros obstacle_publisher``; returns the exit code."""
    return run_node(ObstaclePublisher, args, NODE_NAME)


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv))
