"""The formation agent (node ``formation_agent``): container setpoint → member goals (MATH §7).

Subscribes ``container/setpoint`` (``PoseWithCovarianceStamped``, reliable) and
publishes at ``publish_rate``:

- ``formation/goals`` (``PoseArray``): ``x_i = q + X ℓ_i``, one pose per member;
- ``member_<i>/goal`` (``PoseStamped``) per member if ``per_member_topics``;
- ``formation/poses`` (``PoseArray``, best effort) in simulation mode, where
  simulated members move toward their goals no faster than ``max_speed``;
- ``diagnostics``: whether the setpoint is stale, refusals, the members'
  smallest separation and the safety check of MATH §7.

Before the first setpoint it publishes the goals of the ``scenario``'s initial
container (nothing without a scenario). If no setpoint arrives for
``setpoint_timeout`` seconds (wall clock) the agent holds the last goals and says
so (one log line, diagnostics ``holding: true``); it resumes with the next
setpoint. A bad setpoint (NaN, not SPD, zero size, bad quaternion, wrong frame)
is refused with one rate-limited log line and counted; the last good goals stay.

    ros2 run ellipsoid_ros formation_agent --ros-args --params-file config/formation_agent.yaml
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped, PoseWithCovarianceStamped
from rclpy.node import Node

from ..core.errors import EllipsoidError, ParameterError, ScenarioError
from ..core.formation import (
    best_margin,
    check_layout,
    check_layout_array,
    generate_layout,
    member_positions,
    min_separation,
    required_r_min,
)
from ..core.scenario import load_scenario
from . import conversions as conv
from .node_support import (
    Parameters,
    ParameterSpec,
    RefusalLog,
    at_least,
    greater_than,
    non_empty,
    one_of,
    qos_for,
    resolve_path,
    run_node,
)

NODE_NAME = "formation_agent"


def _margin_check(value: float) -> str | None:
    return None if 0.0 <= value < 1.0 else f"expected a number in [0, 1), got {value!r}"


PARAMETERS = [
    ParameterSpec("frame_id", "map", "frame of every message in and out", non_empty, read_only=True),
    ParameterSpec("dimension", 2, "space dimension n (2 or 3)", one_of(2, 3), read_only=True),
    ParameterSpec("member_count", 4, "number of members N", at_least(1), read_only=True),
    ParameterSpec(
        "layout",
        [],
        "members' body coordinates, flat (x1, y1, x2, y2, ...), in the unit ball; empty: generated",
        read_only=True,
    ),
    ParameterSpec(
        "layout_margin",
        0.0,
        "generated layout in the ball of radius 1 - layout_margin; 0: the margin needing the least r_min",
        _margin_check,
        read_only=True,
    ),
    ParameterSpec("member_radius", 0.04, "radius rho of each member's safety sphere", at_least(0.0)),
    ParameterSpec("separation_margin", 0.02, "required gap delta_m between member spheres", at_least(0.0)),
    ParameterSpec("r_min", 0.2, "the planner's lower bound on sigma_min(X), constraint (5)", at_least(0.0)),
    ParameterSpec("setpoint_timeout", 0.5, "seconds without a setpoint before holding", greater_than(0.0)),
    ParameterSpec("publish_rate", 20.0, "goals (and simulated poses) per second", greater_than(0.0)),
    ParameterSpec("diagnostics_rate", 2.0, "diagnostics per second", greater_than(0.0)),
    ParameterSpec("simulate", False, "move simulated members and publish formation/poses", read_only=True),
    ParameterSpec("max_speed", 2.0, "speed limit of simulated members", greater_than(0.0)),
    ParameterSpec("per_member_topics", False, "also publish member_<i>/goal (PoseStamped)", read_only=True),
    ParameterSpec(
        "scenario", "", "scenario file whose initial container places the simulated members", read_only=True
    ),
]


def _cross_check(values: dict[str, Any]) -> str | None:
    layout = values["layout"]
    n = values["dimension"]
    if layout:
        if len(layout) % n:
            return f"parameter 'layout': expected a multiple of dimension ({n}) numbers, got {len(layout)}"
        if len(layout) // n != values["member_count"]:
            return (
                f"parameter 'layout': {len(layout)} numbers make {len(layout) // n} members in {n}-D, "
                f"but member_count is {values['member_count']}"
            )
        norms = np.linalg.norm(np.reshape(layout, (-1, n)), axis=1)
        if np.any(norms > 1.0):
            i = int(np.argmax(norms))
            return f"parameter 'layout': member {i} is outside the unit ball (norm {norms[i]:.3g})"
    return None


class FormationAgent(Node):
    """Maps container setpoints to member goals and optionally simulates the members."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self.params = Parameters(self, PARAMETERS, _cross_check, self._on_parameters_changed)
        p = self.params
        self.frame_id: str = p["frame_id"]
        self.n: int = p["dimension"]
        if p["layout"]:
            self.layout = check_layout_array(np.reshape(p["layout"], (-1, self.n)), self.n)
        else:
            margin = p["layout_margin"]
            if margin == 0.0:
                margin = best_margin(p["member_count"], self.n, p["member_radius"], p["separation_margin"])
            self.layout = generate_layout(p["member_count"], self.n, margin)
        self.refusals = RefusalLog(self.get_logger())
        self.safety_warnings: list[str] = []
        self._check_safety()

        self.goals: np.ndarray | None = None  # held when the setpoint goes stale
        self.shape: np.ndarray | None = None  # X of the last good setpoint
        self.center: np.ndarray | None = None
        self.positions: np.ndarray | None = None  # simulated members
        self.setpoints_received = 0
        self.last_setpoint_time: float | None = None
        self.stale = False
        self.stale_events = 0
        self._last_tick = time.monotonic()

        if p["scenario"]:
            path = resolve_path(p["scenario"])
            try:
                scenario = load_scenario(path)
            except ScenarioError as exc:  # names the file and the field; run_node exits 2
                raise ScenarioError(f"parameter 'scenario': {exc}") from None
            if scenario.dimension != self.n:
                raise ParameterError(
                    f"parameter 'scenario': {path.name} is {scenario.dimension}-D but dimension is {self.n}"
                )
            self.center, self.shape = scenario.q0, scenario.X0
            self.goals = member_positions(scenario.q0, scenario.X0, self.layout)
        if p["simulate"] and self.goals is not None:
            self.positions = self.goals.copy()

        self.goals_pub = self.create_publisher(PoseArray, "formation/goals", qos_for("formation/goals"))
        self.poses_pub = (
            self.create_publisher(PoseArray, "formation/poses", qos_for("formation/poses"))
            if p["simulate"]
            else None
        )
        self.member_pubs = (
            [
                self.create_publisher(PoseStamped, f"member_{i}/goal", qos_for("member_goal"))
                for i in range(self.layout.shape[0])
            ]
            if p["per_member_topics"]
            else []
        )
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "diagnostics", qos_for("diagnostics"))
        self.create_subscription(
            PoseWithCovarianceStamped, "container/setpoint", self._on_setpoint, qos_for("container/setpoint")
        )
        self.publish_timer = self.create_timer(1.0 / p["publish_rate"], self._on_tick)
        self.diagnostics_timer = self.create_timer(1.0 / p["diagnostics_rate"], self._publish_diagnostics)
        self.get_logger().info(
            f"formation_agent ready: {self.layout.shape[0]} members in {self.n}-D, frame '{self.frame_id}', "
            f"required r_min {required_r_min(self.layout, p['member_radius'], p['separation_margin']):.4g}, "
            f"r_min {p['r_min']:g}, simulate {str(p['simulate']).lower()}"
        )

    # ------------------------------------------------------------------ parameters

    def _check_safety(self) -> None:
        p = self.params
        self.safety_warnings = check_layout(
            self.layout, p["member_radius"], p["r_min"], p["separation_margin"]
        )
        for warning in self.safety_warnings:
            self.get_logger().warning(f"safety check: {warning}")

    def _on_parameters_changed(self, names: set[str]) -> None:
        if names & {"member_radius", "separation_margin", "r_min"}:
            self._check_safety()
        if "publish_rate" in names:
            self.publish_timer.cancel()
            self.destroy_timer(self.publish_timer)
            self.publish_timer = self.create_timer(1.0 / self.params["publish_rate"], self._on_tick)
        if "diagnostics_rate" in names:
            self.diagnostics_timer.cancel()
            self.destroy_timer(self.diagnostics_timer)
            self.diagnostics_timer = self.create_timer(
                1.0 / self.params["diagnostics_rate"], self._publish_diagnostics
            )

    # ------------------------------------------------------------------ callbacks

    def _on_setpoint(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            q, X = conv.ellipsoid_from_pose_covariance(msg, self.n, self.frame_id, "container/setpoint")
            if not np.linalg.det(X) > 0.0:
                raise EllipsoidError("container/setpoint: shape factor must have a positive determinant")
        except conv.FrameMismatchError as exc:
            self.refusals.refuse("frame", str(exc))
            return
        except EllipsoidError as exc:
            self.refusals.refuse("geometry", str(exc))
            return
        self.center, self.shape = q, X
        self.goals = member_positions(q, X, self.layout)
        self.setpoints_received += 1
        self.last_setpoint_time = time.monotonic()
        if self.positions is None and self.params["simulate"]:
            self.positions = self.goals.copy()
        if self.stale:
            self.stale = False
            self.get_logger().info("container/setpoint: setpoints are back, following them again")

    def _on_tick(self) -> None:
        now = time.monotonic()
        dt = min(now - self._last_tick, 0.5)  # a long pause (stopped process) does not teleport members
        self._last_tick = now
        if (
            self.last_setpoint_time is not None
            and not self.stale
            and now - self.last_setpoint_time > self.params["setpoint_timeout"]
        ):
            self.stale = True
            self.stale_events += 1
            self.get_logger().warning(
                f"container/setpoint: none for {now - self.last_setpoint_time:.2f} s "
                f"(setpoint_timeout {self.params['setpoint_timeout']:g}); holding the last goals"
            )
        if self.goals is None:
            return
        stamp = self.get_clock().now().to_msg()
        self.goals_pub.publish(conv.pose_array_from_points(self.goals, self.frame_id, stamp))
        for i, publisher in enumerate(self.member_pubs):
            publisher.publish(conv.pose_stamped_from_point(self.goals[i], self.frame_id, stamp))
        if self.poses_pub is not None and self.positions is not None:
            self.positions = self._step_members(self.positions, self.goals, self.params["max_speed"] * dt)
            self.poses_pub.publish(conv.pose_array_from_points(self.positions, self.frame_id, stamp))

    @staticmethod
    def _step_members(positions: np.ndarray, goals: np.ndarray, max_step: float) -> np.ndarray:
        delta = goals - positions
        distance = np.linalg.norm(delta, axis=1, keepdims=True)
        scale = np.minimum(1.0, max_step / np.maximum(distance, 1e-300))
        return positions + scale * delta

    def _publish_diagnostics(self) -> None:
        p = self.params
        now = time.monotonic()
        age = math.inf if self.last_setpoint_time is None else now - self.last_setpoint_time
        if self.last_setpoint_time is None:
            level, message = (
                "STALE",
                "no setpoint yet" + (" (holding the initial container)" if self.goals is not None else ""),
            )
        elif self.stale:
            level, message = "WARN", f"setpoint stale for {age:.2f} s: holding the last goals"
        else:
            level, message = "OK", "following container/setpoint"
        setpoint_values: dict[str, Any] = {
            "stale": self.stale or self.last_setpoint_time is None,
            "holding": self.stale,
            "setpoint_age": age,
            "setpoint_timeout": p["setpoint_timeout"],
            "setpoints_received": self.setpoints_received,
            "stale_events": self.stale_events,
            "members": int(self.layout.shape[0]),
            "min_goal_separation": min_separation(self.goals) if self.goals is not None else math.inf,
        }
        if self.positions is not None:
            setpoint_values["min_member_separation"] = min_separation(self.positions)
            setpoint_values["max_goal_error"] = float(
                np.max(np.linalg.norm(self.positions - self.goals, axis=1))
            )
        setpoint_values.update(self.refusals.diagnostic_values())

        required = required_r_min(self.layout, p["member_radius"], p["separation_margin"])
        sigma_min = (
            float(np.linalg.svd(self.shape, compute_uv=False)[-1]) if self.shape is not None else math.nan
        )
        live_ok = self.shape is None or sigma_min >= required
        safety_ok = not self.safety_warnings and live_ok
        problems = list(self.safety_warnings)
        if not live_ok:
            problems.append(f"container sigma_min {sigma_min:.4g} is below the required {required:.4g}")
        safety_values = {
            "safety_ok": safety_ok,
            "required_r_min": required,
            "r_min": p["r_min"],
            "sigma_min": sigma_min,
            "member_radius": p["member_radius"],
            "separation_margin": p["separation_margin"],
        }
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.header.frame_id = self.frame_id
        array.status = [
            conv.diagnostic_status(f"{self.get_name()}: setpoint", level, message, setpoint_values),
            conv.diagnostic_status(
                f"{self.get_name()}: safety",
                "OK" if safety_ok else "WARN",
                "members inside the container and apart" if safety_ok else "; ".join(problems),
                safety_values,
            ),
        ]
        self.diagnostics_pub.publish(array)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run ellipsoid_ros formation_agent``; returns the exit code."""
    return run_node(FormationAgent, args, NODE_NAME)


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv))
