"""The ``planner`` executable: node ``ellipsoid_planner`` (ARCHITECTURE "Nodes").

An adapter around :class:`~ellipsoid_ros.core.manoeuvre.Manoeuvre`: it keeps the
obstacle set (``obstacles``) and the target (``target``), solves Problem 1 in a
worker thread when they change, and publishes ``container/setpoint`` at
``publish_rate`` from the feedback law at the current time and state, with
``container/plan``, ``container/markers`` and ``diagnostics``.

Topics (relative names)
    in: ``obstacles`` (MarkerArray, reliable, transient local; keyed by (ns, id),
    ADD/MODIFY/DELETE/DELETEALL; an array with one bad marker is refused whole),
    ``target`` (PoseWithCovarianceStamped, reliable, transient local),
    ``formation/poses`` (PoseArray, best effort; used with ``use_feedback``).
    out: ``container/setpoint`` (PoseWithCovarianceStamped), ``container/plan``
    (nav_msgs/Path of the plan in force), ``container/markers`` (MarkerArray:
    DELETEALL, then ns ``container``, ``target``, ``obstacles``, ``plan`` (tube
    ellipses), ``plan_center`` (LINE_STRIP)), ``diagnostics`` (one status named
    ``ellipsoid_planner: planner``; keys in :meth:`PlannerNode.diagnostics_values`).

Parameters: see ``config/planner.yaml`` and :func:`default_values`; the
scenario file gives the defaults, other parameters override single fields.

A constrained replan that does not certify keeps the plan in force while the rest of
that plan still meets (3)–(6) for the replan's obstacles and bounds; otherwise the one
of the two plans that breaks them less is flown and the planner says so at level ERROR
(:func:`~ellipsoid_ros.core.manoeuvre.judge_uncertified`, key ``uncertified_replan``).

Threads: the executor runs the timers and subscriptions; one plain worker thread
runs the solver (and, for the paper method, the certificate after the new plan
is in force), so a replan never holds up the setpoint timer for longer than a
lock around small state updates. The plan in force is swapped under that lock.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from visualization_msgs.msg import Marker, MarkerArray

from ..core.certificate import certify
from ..core.ellipsoid import configuration_from_shape
from ..core.errors import EllipsoidError, NoSolutionError, ParameterError, ScenarioError
from ..core.heap import keep_freed_memory
from ..core.manoeuvre import (
    Command,
    Manoeuvre,
    ManoeuvreOptions,
    Phase,
    PlanRequest,
    Verdict,
    judge_uncertified,
    meets_constraints,
    remaining_trajectory,
    same_obstacles,
)
from ..core.scenario import METHODS, Constraints, Obstacle, Scenario, Target, Weights, load_scenario
from ..core.solve import solve
from . import conversions as conv
from .node_support import RefusalLog, latched_qos, qos_for, resolve_path, run_node

NODE_NAME = "ellipsoid_planner"

#: Parameters that only take effect at start-up.
READ_ONLY = ("scenario", "frame_id", "use_feedback", "solver_process")

_WEIGHT_KEYS = ("alpha", "beta", "gamma_obstacle", "gamma_shape", "lambda_center", "lambda_shape")
_CONSTRAINT_KEYS = ("mu", "nu", "r_min", "r_max", "delta")


@dataclass(frozen=True)
class PlannerConfig:
    """The planner's parameters, validated (see ``config/planner.yaml``)."""

    scenario_path: str
    base: Scenario
    frame_id: str
    method: str
    integrator: str
    horizon: float
    step: float
    publish_rate: float
    markers_rate: float
    diagnostics_rate: float
    replan_period: float
    solve_time_limit: float
    geometry_tolerance: float
    use_feedback: bool
    feedback_timeout: float
    setpoint_lookahead: float
    layout: tuple[float, ...]
    tube_markers: int
    start_wait: float
    estimate_obstacle_velocity: bool
    solver_process: bool
    start_subscribers: int
    start_settle: float
    target_tolerance_center: float
    target_tolerance_configuration: float


def _number(
    values: Mapping[str, Any],
    name: str,
    *,
    minimum: float | None = None,
    strict: bool = False,
    allow_inf: bool = False,
) -> float:
    value = values[name]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"parameter '{name}': expected a number, got {value!r}")
    number = float(value)
    if math.isnan(number) or (math.isinf(number) and not (allow_inf and number > 0)):
        raise ParameterError(f"parameter '{name}': expected a finite number, got {number}")
    if minimum is not None and (number <= minimum if strict else number < minimum):
        raise ParameterError(
            f"parameter '{name}': expected a number {'>' if strict else '>='} {minimum:g}, got {number:g}"
        )
    return number


def _flag(values: Mapping[str, Any], name: str) -> bool:
    value = values[name]
    if not isinstance(value, bool):
        raise ParameterError(f"parameter '{name}': expected true or false, got {value!r}")
    return value


def build_config(values: Mapping[str, Any], scenario: Scenario | None = None) -> PlannerConfig:
    """Validate the parameter values; ``scenario`` is the loaded file (else it is loaded).

    Raises
    ------
    ParameterError
        Naming the parameter.
    """
    path = values["scenario"]
    if not isinstance(path, str) or not path:
        raise ParameterError("parameter 'scenario': expected the path of a scenario file, got an empty value")
    if scenario is None:
        try:
            scenario = load_scenario(resolve_path(path))
        except ScenarioError as exc:
            raise ParameterError(f"parameter 'scenario': {exc}") from None
    method = values["method"]
    if method not in METHODS:
        raise ParameterError(f"parameter 'method': expected one of {', '.join(METHODS)}, got {method!r}")
    integrator = values["integrator"]
    if integrator not in ("euler", "zoh", "rk4"):
        raise ParameterError(f"parameter 'integrator': expected one of euler, zoh, rk4, got {integrator!r}")
    frame_id = values["frame_id"]
    if not isinstance(frame_id, str) or not frame_id:
        raise ParameterError(f"parameter 'frame_id': expected a non-empty string, got {frame_id!r}")
    weights = Weights(
        alpha=_number(values, "weights.alpha", minimum=0.0, strict=True),
        beta=_number(values, "weights.beta", minimum=0.0, strict=True),
        gamma_obstacle=_number(values, "weights.gamma_obstacle", minimum=0.0),
        gamma_shape=_number(values, "weights.gamma_shape", minimum=0.0),
        lambda_center=_number(values, "weights.lambda_center", minimum=0.0, strict=True),
        lambda_shape=_number(values, "weights.lambda_shape", minimum=0.0, strict=True),
    )
    constraints = Constraints(
        mu=_number(values, "constraints.mu", minimum=0.0, strict=True, allow_inf=True),
        nu=_number(values, "constraints.nu", minimum=0.0, strict=True, allow_inf=True),
        r_min=_number(values, "constraints.r_min", minimum=0.0),
        r_max=_number(values, "constraints.r_max", minimum=0.0, strict=True, allow_inf=True),
        delta=_number(values, "constraints.delta", minimum=0.0),
    )
    if constraints.r_min > constraints.r_max:
        raise ParameterError(
            "parameter 'constraints.r_min': greater than constraints.r_max "
            f"({constraints.r_min:g} > {constraints.r_max:g})"
        )
    use_feedback = values["use_feedback"]
    if not isinstance(use_feedback, bool):
        raise ParameterError(f"parameter 'use_feedback': expected true or false, got {use_feedback!r}")
    layout_value = values["layout"]
    if layout_value is None:  # `layout: []` has no ROS type and arrives unset
        layout_value = []
    try:
        layout = tuple(float(v) for v in layout_value)
    except (TypeError, ValueError):
        raise ParameterError(
            f"parameter 'layout': expected a list of numbers, got {layout_value!r}"
        ) from None
    n = scenario.n
    if not all(math.isfinite(v) for v in layout) or len(layout) % n:
        raise ParameterError(
            f"parameter 'layout': expected finite numbers, {n} per member (body coordinates)"
        )
    if use_feedback and len(layout) < n * (n + 1):
        raise ParameterError(
            f"parameter 'layout': use_feedback needs the members' body coordinates, at least {n + 1} members "
            f"({n} numbers each), got {len(layout)} numbers"
        )
    start_subscribers = values["start_subscribers"]
    if isinstance(start_subscribers, bool) or not isinstance(start_subscribers, int) or start_subscribers < 0:
        raise ParameterError(
            f"parameter 'start_subscribers': expected an integer >= 0, got {start_subscribers!r}"
        )
    tube = values["tube_markers"]
    if isinstance(tube, bool) or not isinstance(tube, int) or tube < 0:
        raise ParameterError(f"parameter 'tube_markers': expected an integer >= 0, got {tube!r}")
    try:
        base = scenario.replace(
            weights=weights, constraints=constraints, method=method, integrator=integrator, frame_id=frame_id
        )
    except ScenarioError as exc:
        raise ParameterError(str(exc)) from None
    return PlannerConfig(
        scenario_path=path,
        base=base,
        frame_id=frame_id,
        method=method,
        integrator=integrator,
        horizon=_number(values, "horizon", minimum=0.0, strict=True),
        step=_number(values, "step", minimum=0.0, strict=True),
        publish_rate=_number(values, "publish_rate", minimum=0.0, strict=True),
        markers_rate=_number(values, "markers_rate", minimum=0.0, strict=True),
        diagnostics_rate=_number(values, "diagnostics_rate", minimum=0.0, strict=True),
        replan_period=_number(values, "replan_period", minimum=0.0),
        solve_time_limit=_number(values, "solve_time_limit", minimum=0.0),
        geometry_tolerance=_number(values, "geometry_tolerance", minimum=0.0),
        use_feedback=use_feedback,
        feedback_timeout=_number(values, "feedback_timeout", minimum=0.0, strict=True),
        setpoint_lookahead=_number(values, "setpoint_lookahead", minimum=0.0),
        layout=layout,
        tube_markers=tube,
        start_wait=_number(values, "start_wait", minimum=0.0),
        estimate_obstacle_velocity=_flag(values, "estimate_obstacle_velocity"),
        solver_process=_flag(values, "solver_process"),
        start_subscribers=start_subscribers,
        start_settle=_number(values, "start_settle", minimum=0.0),
        target_tolerance_center=_number(values, "target_tolerance.center", minimum=0.0, strict=True),
        target_tolerance_configuration=_number(
            values, "target_tolerance.configuration", minimum=0.0, strict=True
        ),
    )


def default_values(scenario: Scenario) -> dict[str, Any]:
    """Parameter defaults: the scenario file's fields, and the node's own settings."""
    target = scenario.target
    values: dict[str, Any] = {
        "frame_id": scenario.frame_id,
        "method": scenario.method,
        "integrator": scenario.integrator,
        "horizon": scenario.t1 - scenario.t0,
        "step": scenario.h,
        "publish_rate": 50.0,
        "markers_rate": 10.0,
        "diagnostics_rate": 2.0,
        "replan_period": 0.5,
        "solve_time_limit": 0.0,
        "geometry_tolerance": 1e-4,
        "use_feedback": False,
        "feedback_timeout": 0.5,
        "setpoint_lookahead": 0.0,
        "layout": [],
        "tube_markers": 12,
        "start_wait": 2.0,
        "estimate_obstacle_velocity": True,
        "solver_process": True,
        "start_subscribers": 1,
        "start_settle": 1.0,
        "target_tolerance.center": target.tolerance_center if target else 0.05,
        "target_tolerance.configuration": target.tolerance_configuration if target else 0.05,
    }
    for key in _WEIGHT_KEYS:
        values[f"weights.{key}"] = float(getattr(scenario.weights, key))
    for key in _CONSTRAINT_KEYS:
        values[f"constraints.{key}"] = float(getattr(scenario.constraints, key))
    return values


def solve_job(
    scenario: Scenario, method: str, integrator: str, warm_start: Any, options: Mapping[str, Any]
) -> tuple[str, Any]:
    """One solve, as a picklable outcome: ``("ok", SolveResult)`` or ``("error", reason)``.

    Runs in the solver process; exceptions do not cross (some do not unpickle).
    """
    try:
        return "ok", solve(scenario, method=method, integrator=integrator, warm_start=warm_start, **options)
    except NoSolutionError as exc:
        return "error", f"no solution: {exc}"
    except ModuleNotFoundError as exc:  # e.g. core/ilqr.py not in this build: say so, keep the last plan
        return "error", f"method '{method}' is not available in this build ({exc})"
    except Exception as exc:  # a solver bug must not kill the node; it is reported instead
        return "error", f"solver error: {type(exc).__name__}: {exc}"


def certify_job(scenario: Scenario, trajectory: Any) -> tuple[str, Any]:
    """The certificate (MATH §6) as a picklable outcome, like :func:`solve_job`."""
    try:
        return "ok", certify(scenario, trajectory)
    except Exception as exc:  # a certificate bug must not kill the node
        return "error", f"{type(exc).__name__}: {exc}"


def solver_process_init() -> None:
    """The solver process leaves Ctrl-C to the node, which stops it, and ends if the node dies (SIGKILL).

    It also keeps the memory a solve frees (``core.heap.keep_freed_memory``), so that replans do
    not fault their work arrays in again.
    """
    keep_freed_memory()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()

    def watch_parent() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=watch_parent, name="parent-watch", daemon=True).start()


def warm_up() -> str:
    """Import the solvers in the solver process before the first request; its heap setting."""
    import importlib

    for module in ("riccati", "ilqr", "certificate"):
        try:
            importlib.import_module(f"ellipsoid_ros.core.{module}")
        except ImportError:
            pass
    return str(keep_freed_memory())


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """End the solver process now (a solve in progress included) and the pool's threads with it."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    for process in processes:
        if process.is_alive():
            process.terminate()
    pool.shutdown(wait=True, cancel_futures=True)
    for process in processes:
        process.join(timeout=2.0)


class PlannerNode(Node):
    """Node ``ellipsoid_planner``: see the module docstring and ``config/planner.yaml``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        dynamic = ParameterDescriptor(dynamic_typing=True)
        scenario_value = self.declare_parameter("scenario", "config/scenarios/paper_obstacle.yaml", dynamic)
        path = scenario_value.value
        if not isinstance(path, str) or not path:
            raise ParameterError(f"parameter 'scenario': expected the path of a scenario file, got {path!r}")
        try:
            scenario = load_scenario(resolve_path(path))
        except ScenarioError as exc:
            raise ParameterError(f"parameter 'scenario': {exc}") from None
        self._scenario_file = scenario
        for name, default in default_values(scenario).items():
            self.declare_parameter(name, default, dynamic)
        self.config = build_config(self._values(), scenario)
        n = scenario.n
        conv.check_dimension(n)

        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._stop = False
        self._refusals = RefusalLog(self.get_logger())
        self._raw_obstacles: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]] = {}
        self._velocities: dict[tuple[str, int], np.ndarray] = {}
        self._obstacle_stamps: dict[tuple[str, int], float] = {}
        self._obstacles_time = scenario.t0
        self._obstacle_change_at: float | None = None  # monotonic time of the message that changed the set
        self._request_started: dict[int, float] = {}
        self._solve_times: dict[int, float] = {}  # the solver's own time
        self._replan_times: dict[int, float] = {}  # wall time of the solve
        self._certify_times: dict[int, float] = {}
        self._certificates: dict[int, Any] = {}  # plan id -> Certificate (when computed)
        self._diagnostics_due = False
        self._last_solve: dict[str, Any] = {}
        # The verdict on the last replan that did not certify, until a certified plan is swapped in.
        self._verdict: Verdict | None = None
        self._verdict_reasons: tuple[str, ...] = ()  # of the request it judged
        self._verdict_logged: tuple[bool, str, int] | None = None
        self._measured: tuple[np.ndarray, np.ndarray] | None = None
        self._measured_at = -math.inf
        self._last_command: Command | None = None
        self._published_plan_id = -1
        self._plan_started_stamp = float("nan")
        self._last_latency = float("nan")
        self._last_phase: Phase | None = None
        self._mono_start = self._created = time.monotonic()
        self._clock_started = scenario.target is None
        self._obstacles_seen = False
        self._matched_since: float | None = None  # since when start_subscribers are matched
        self.manoeuvre = Manoeuvre(self.config.base, self._options(self.config))

        self._pub_setpoint = self.create_publisher(
            PoseWithCovarianceStamped, "container/setpoint", qos_for("container/setpoint")
        )
        self._pub_plan = self.create_publisher(PathMsg, "container/plan", qos_for("container/plan"))
        self._pub_markers = self.create_publisher(
            MarkerArray, "container/markers", qos_for("container/markers")
        )
        self._pub_diag = self.create_publisher(DiagnosticArray, "diagnostics", qos_for("diagnostics"))
        # Depth 10 on the latched inputs: incremental updates (ADD, DELETE) sent in a burst all count.
        self.create_subscription(MarkerArray, "obstacles", self._on_obstacles, latched_qos(10))
        self.create_subscription(PoseWithCovarianceStamped, "target", self._on_target, latched_qos(10))
        self.create_subscription(PoseArray, "formation/poses", self._on_poses, qos_for("formation/poses"))
        self._timer = self.create_timer(1.0 / self.config.publish_rate, self._on_tick)
        self._markers_timer = self.create_timer(1.0 / self.config.markers_rate, self._publish_markers)
        self._diag_timer = self.create_timer(1.0 / self.config.diagnostics_rate, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._pool: ProcessPoolExecutor | None = None
        if self.config.solver_process:
            # A process of its own (spawned: no fork of DDS threads), so the solver does not share
            # the interpreter lock with the setpoint timer; warmed up now, imports and all.
            self._pool = ProcessPoolExecutor(
                max_workers=1,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=solver_process_init,
            )
            self._pool.submit(warm_up).add_done_callback(self._on_warm_up)
        else:
            self.get_logger().info(str(keep_freed_memory()))  # the solves run in this process
        self._worker = threading.Thread(target=self._work, name="planner-solver", daemon=True)
        self._worker.start()
        target = (
            "none (waiting on 'target')" if scenario.target is None else str(scenario.target.center.tolist())
        )
        self.get_logger().info(
            f"planning with method '{self.config.method}' from {path}: target {target}, "
            f"horizon {self.config.horizon:g} s, setpoints at {self.config.publish_rate:g} Hz"
        )

    # ------------------------------------------------------------------ parameters

    def _values(self, overrides: Sequence[Parameter] = ()) -> dict[str, Any]:
        names = ["scenario", *default_values(self._scenario_file)]
        values = {name: self.get_parameter(name).value for name in names}
        for parameter in overrides:
            values[parameter.name] = parameter.value
        return values

    @staticmethod
    def _options(config: PlannerConfig) -> ManoeuvreOptions:
        return ManoeuvreOptions(
            horizon=config.horizon,
            step=config.step,
            replan_period=config.replan_period,
            geometry_tolerance=config.geometry_tolerance,
        )

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name in READ_ONLY and parameter.value != self.get_parameter(parameter.name).value:
                return SetParametersResult(
                    successful=False,
                    reason=f"parameter '{parameter.name}': read-only while running (restart the node)",
                )
        try:
            config = build_config(self._values(parameters), self._scenario_file)
        except ParameterError as exc:
            self.get_logger().warning(f"refused parameter change: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        old = self.config
        with self._lock:
            self.config = config
            self.manoeuvre.options = self._options(config)
            problem_changed = config.base != old.base
            if problem_changed:
                self.manoeuvre.set_problem(config.base)
                self._rebuild_obstacles()
            self._wake.notify()
        if config.publish_rate != old.publish_rate:
            self._timer.timer_period_ns = int(1e9 / config.publish_rate)
            self._timer.reset()
        if config.markers_rate != old.markers_rate:
            self._markers_timer.timer_period_ns = int(1e9 / config.markers_rate)
            self._markers_timer.reset()
        if config.diagnostics_rate != old.diagnostics_rate:
            self._diag_timer.timer_period_ns = int(1e9 / config.diagnostics_rate)
            self._diag_timer.reset()
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ inputs

    def _now(self) -> float:
        """Manoeuvre time: the scenario's ``t0``, then wall-clock seconds (monotonic).

        With a target in the scenario the clock starts when the first solve ends, so
        the manoeuvre follows its plan from ``t0`` as the offline solution does,
        however long start-up and the first solve took.
        """
        if not self._clock_started:
            return self._scenario_file.t0
        return self._scenario_file.t0 + (time.monotonic() - self._mono_start)

    def _start_clock(self) -> None:
        if not self._clock_started:
            self._mono_start = time.monotonic()
            self._clock_started = True

    def _rebuild_obstacles(self) -> None:
        """Obstacles for the core from the raw geometry and velocities (called under the lock)."""
        gamma = self.config.base.weights.gamma_obstacle
        obstacles = {
            key: Obstacle(
                center=center,
                configuration=Q,
                velocity=self._velocities.get(key, np.zeros_like(center)),
                gamma=gamma,
                name=f"{key[0]}/{key[1]}",
            )
            for key, (center, Q) in self._raw_obstacles.items()
        }
        if self.manoeuvre.set_obstacles(obstacles, self._obstacles_time):
            self._obstacle_change_at = time.monotonic()
        self._obstacles_back()

    def _obstacles_back(self) -> None:
        """If the obstacles are the plan in force's again (call under the lock): a verdict that kept
        that plan against other obstacles no longer applies, and the plan's own certificate does again.
        """
        plan, verdict = self.manoeuvre.plan, self._verdict
        if plan is None or verdict is None or verdict.fly_new or self._verdict_reasons != ("obstacles",):
            return
        if not same_obstacles(
            plan.request.obstacles, self.manoeuvre.obstacles, self.config.geometry_tolerance
        ):
            return
        self._verdict = None
        self._certificates[plan.request.id] = plan.result.certificate

    def _on_obstacles(self, msg: MarkerArray) -> None:
        try:
            updates, refusals = conv.obstacle_updates(msg, self._scenario_file.n, self.config.frame_id)
        except EllipsoidError as exc:
            self._refusals.refuse("obstacles", str(exc))
            return
        if refusals:
            # All or nothing: a set with one bad marker keeps the last good set.
            self._refusals.refuse(
                refusals[0].kind, f"{refusals[0].reason} (array of {len(msg.markers)} refused)"
            )
            return
        # When the centres held: the markers' stamp (the sender's clock), if it is a plausible one.
        wall = self.get_clock().now().nanoseconds * 1e-9
        stamps = [conv.seconds_from_stamp(m.header.stamp) for m in msg.markers]
        stamp = max(stamps, default=0.0)
        if not 0.0 <= wall - stamp <= 5.0:
            stamp = wall
        with self._lock:
            self._obstacles_seen = True
            old = self._raw_obstacles
            self._raw_obstacles = conv.apply_obstacle_updates(old, updates)
            self._estimate_velocities(old, stamp)
            self._obstacles_time = self._now() - (wall - stamp)
            self._rebuild_obstacles()
            self._wake.notify()

    def _estimate_velocities(
        self, old: Mapping[tuple[str, int], tuple[np.ndarray, np.ndarray]], stamp: float
    ) -> None:
        """Velocity of each obstacle from its last two sightings (a publisher resends moving ones)."""
        tol = self.config.geometry_tolerance
        for key, (center, Q) in self._raw_obstacles.items():
            before, seen = old.get(key), self._obstacle_stamps.get(key)
            if not self.config.estimate_obstacle_velocity or before is None or seen is None:
                self._velocities[key] = np.zeros_like(center)
            elif stamp - seen > 1e-3 and np.linalg.norm(before[1] - Q) <= tol:
                moved = center - before[0]
                still = np.linalg.norm(moved) <= tol
                self._velocities[key] = np.zeros_like(center) if still else moved / (stamp - seen)
            elif np.linalg.norm(before[1] - Q) > tol:
                self._velocities[key] = np.zeros_like(center)  # another shape: a new obstacle
            if seen is None or stamp - seen > 1e-3:
                self._obstacle_stamps[key] = stamp
        for key in set(self._velocities) - set(self._raw_obstacles):
            self._velocities.pop(key, None)
            self._obstacle_stamps.pop(key, None)

    def _on_target(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            center, X = conv.ellipsoid_from_pose_covariance(
                msg, self._scenario_file.n, self.config.frame_id, what="target"
            )
        except EllipsoidError as exc:
            self._refusals.refuse("target", str(exc))
            return
        target = Target(
            center=center,
            configuration=configuration_from_shape(X),
            shape=X,
            tolerance_center=self.config.target_tolerance_center,
            tolerance_configuration=self.config.target_tolerance_configuration,
        )
        with self._lock:
            if self.manoeuvre.set_target(target, self._now()):
                self.get_logger().info(
                    f"new target {center.tolist()}: planning over {self.config.horizon:g} s"
                )
            self._wake.notify()

    def _on_poses(self, msg: PoseArray) -> None:
        if not self.config.use_feedback:
            return
        try:
            points = conv.points_from_pose_array(
                msg, self._scenario_file.n, self.config.frame_id, "formation/poses"
            )
            estimate = self._estimate(points)
        except (EllipsoidError, ValueError) as exc:
            self._refusals.refuse("poses", str(exc))
            return
        with self._lock:
            self._measured = estimate
            self._measured_at = time.monotonic()

    def _estimate(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(q, X)`` by least squares from member positions (MATH §7)."""
        n = self._scenario_file.n
        layout = np.asarray(self.config.layout, dtype=np.float64).reshape(-1, n)
        if points.shape[0] != layout.shape[0]:
            raise EllipsoidError(
                f"formation/poses: {points.shape[0]} poses for a layout of {layout.shape[0]} members"
            )
        from ..core.formation import estimate_container

        q, X = estimate_container(points, layout)
        if not np.linalg.det(X) > 0:
            raise EllipsoidError("formation/poses: the estimated shape factor is singular or reflected")
        return np.asarray(q, dtype=np.float64), np.asarray(X, dtype=np.float64)

    # ------------------------------------------------------------------ the solver thread

    def _on_warm_up(self, future: Future[str]) -> None:
        """Log the solver process's heap setting once it has started (a pool thread calls this)."""
        if future.cancelled() or future.exception() is not None:
            return  # the first solve reports a broken pool
        self.get_logger().info(f"solver process {future.result()}")

    def _work(self) -> None:
        while True:
            with self._wake:
                request: PlanRequest | None = None
                while not self._stop:
                    waiting = self._startup_wait()
                    if waiting > 0.0:
                        self._wake.wait(timeout=min(waiting, 0.5))
                        continue
                    t = self._now()
                    request = self.manoeuvre.next_request(t)
                    if request is not None:
                        break
                    wait = self.manoeuvre.seconds_until_request(t)
                    self._wake.wait(timeout=0.5 if wait is None else min(max(wait, 1e-3), 0.5))
                if self._stop or request is None:
                    return
                method, integrator = self.config.method, self.config.integrator
                warm = self.manoeuvre.plan.result if self.manoeuvre.plan is not None else None
                change_at = self._obstacle_change_at if "obstacles" in request.reasons else None
            started = time.perf_counter()
            # The paper method's certificate is computed after the swap (below), so it does not
            # delay the new plan; the constrained method certifies as part of its solve.
            deferred = method == "paper"
            options: dict[str, Any] = {"certify_result": False} if deferred else {}
            if method == "constrained":
                options["time_limit"] = self._time_limit(request)
            outcome, value = self._run(solve_job, request.scenario, method, integrator, warm, options)
            result, error = (value, None) if outcome == "ok" else (None, str(value))
            verdict, remainder = None, None
            if result is not None and not deferred and not result.certificate.certified:
                verdict, remainder = self._judge(request, result)
            elapsed = time.perf_counter() - started
            with self._lock:
                self._last_solve = {
                    "id": request.id,
                    "reasons": "+".join(request.reasons),
                    "solve_time_s": elapsed,
                    "ok": result is not None,
                }
                self._start_clock()
                if result is None:
                    repeated = error == self.manoeuvre.stats.last_failure
                    self.manoeuvre.fail(request, error or "unknown")
                    if not repeated:  # retries of the same failure are counted, not logged again
                        self.get_logger().warning(
                            f"replan {request.id} failed, keeping the last good plan: {error}"
                        )
                elif verdict is not None and not verdict.fly_new:
                    self.manoeuvre.fail(request, verdict.message)
                    self._report(verdict, request.reasons)
                    kept = self.manoeuvre.plan
                    if kept is not None and remainder is not None:
                        # The plan in force, as checked now: its rest against the current obstacles.
                        self._certificates[kept.request.id] = remainder
                    self._obstacles_back()  # they may have gone back to the plan's while this solve ran
                else:
                    accepted = self.manoeuvre.accept(request, result)
                    if accepted:
                        if verdict is not None:
                            self._report(verdict, request.reasons)
                        else:
                            self._verdict = None  # certified, or the paper method's (certified after)
                        late = self._now() - request.t_final
                        if late >= 0.0:
                            # The horizon ran out while the plan was solved: nothing of it is left to fly.
                            self.get_logger().warning(
                                f"plan {request.id} took {elapsed:.2f} s, longer than the "
                                f"{request.t_final - request.t_start:.2f} s its horizon had left: it "
                                f"ended {late:.2f} s ago and the container holds where it is; give a "
                                "longer 'horizon' or use method 'paper'"
                            )
                        self._request_started[request.id] = change_at if change_at is not None else math.nan
                        self._solve_times[request.id] = result.solve_time_s
                        self._replan_times[request.id] = elapsed
                        if not deferred:
                            self._certificates[request.id] = result.certificate
            if result is not None and deferred:
                self._certify(request, result)

    def _time_limit(self, request: PlanRequest) -> float:
        """Seconds a constrained solve of ``request`` may take: ``solve_time_limit``, at most the time left.

        A plan solved after its final time has nothing left to fly; one cut off by the limit is
        returned as far as it got, and judged like any plan that does not certify.
        """
        left = max(request.t_final - request.t_start, 1e-3)
        limit = self.config.solve_time_limit
        return left if limit <= 0.0 else min(limit, left)

    def _judge(self, request: PlanRequest, result: Any) -> tuple[Verdict | None, Any]:
        """Keep the plan in force or fly ``result``, whose plan is not certified.

        The rest of the plan in force, from the current time, is certified against the
        request's problem (its obstacles and bounds) in the solver process, and
        :func:`~ellipsoid_ros.core.manoeuvre.judge_uncertified` decides (against the new plan's
        rest from the same time). Returns the verdict and that certificate (``None`` without a
        plan in force for the same target); no verdict when the target changed during the
        solve (:meth:`Manoeuvre.accept` then discards the result).
        """
        with self._lock:
            plan = self.manoeuvre.plan
            now = self.manoeuvre.t
            if request.target_version != self.manoeuvre.target_version:
                return None, None  # a new target came in meanwhile: the result is discarded anyway
        remainder = candidate = None
        if plan is not None and plan.request.target_version == request.target_version:
            remainder = self._certify_rest(plan.result.trajectory, now, request, f"plan {plan.request.id}")
            if remainder is not None and not meets_constraints(remainder):
                # Only then are the two compared: the new plan's rest from the same time.
                candidate = self._certify_rest(result.trajectory, now, request, f"plan {request.id}")
        return judge_uncertified(request, result, plan, remainder, candidate), remainder

    def _certify_rest(self, trajectory: Any, t: float, request: PlanRequest, what: str) -> Any:
        """Certificate of ``trajectory`` from the step that holds at ``t``, against ``request``'s problem."""
        outcome, value = self._run(certify_job, request.scenario, remaining_trajectory(trajectory, t))
        if outcome == "ok":
            return value
        if not self._stop:
            self.get_logger().warning(
                f"check of the rest of {what} against replan {request.id} failed: {value}"
            )
        return None

    def _report(self, verdict: Verdict, reasons: tuple[str, ...]) -> None:
        """Hold ``verdict`` for the diagnostics and log it once per kind and plan (call under the lock)."""
        self._verdict, self._verdict_reasons = verdict, reasons
        plan = self.manoeuvre.plan
        key = (verdict.fly_new, verdict.level, plan.request.id if plan is not None else -1)
        if key == self._verdict_logged:
            return
        self._verdict_logged = key
        if verdict.level == "ERROR":
            self.get_logger().error(verdict.message)
        else:
            self.get_logger().warning(verdict.message)

    def _certify(self, request: PlanRequest, result: Any) -> None:
        """The exact certificate of a plan already in force (MATH §6), for the diagnostics."""
        started = time.perf_counter()
        outcome, certificate = self._run(certify_job, request.scenario, result.trajectory)
        if outcome != "ok":
            if not self._stop:
                self.get_logger().warning(f"certificate of plan {request.id} failed: {certificate}")
            return
        with self._lock:
            self._certificates[request.id] = certificate
            self._certify_times[request.id] = time.perf_counter() - started
            if len(self._certificates) > 16:
                del self._certificates[min(self._certificates)]
        self._diagnostics_due = True

    def _run(self, job: Any, *args: Any) -> tuple[str, Any]:
        """``job(*args)`` in the solver process (``solver_process``), else in this thread."""
        pool = self._pool
        if pool is not None:
            try:
                outcome: tuple[str, Any] = pool.submit(job, *args).result()
                return outcome
            except Exception as exc:  # a broken or unpicklable pool: carry on without it
                if self._stop:
                    return "error", "stopped"
                self.get_logger().warning(
                    f"solver process failed ({type(exc).__name__}: {exc}); solving in the node's process"
                )
                self._pool = None
                _stop_pool(pool)
        return job(*args)  # type: ignore[no-any-return]

    def _startup_wait(self) -> float:
        """Seconds the first plan still waits (``start_wait`` at most).

        With a target in the scenario the manoeuvre starts when the first ``obstacles``
        message is in and ``container/setpoint`` has had ``start_subscribers`` subscribers
        (the formation agent, a recorder) for ``start_settle`` seconds, so nobody misses its
        beginning: the publisher's match count says the publisher knows a subscription, and
        the subscription can take longer (under load, up to seconds) to know the publisher;
        what is published before that is lost to it.
        """
        if self._clock_started:
            return 0.0
        now = time.monotonic()
        remaining = self._created + self.config.start_wait - now
        if remaining <= 0.0:
            return 0.0
        # Matched subscriptions of the publisher itself, not the graph's count, which can run ahead
        # of the endpoint match (a setpoint sent in between would be lost to that subscriber).
        wanted = self.config.start_subscribers
        matched = self._pub_setpoint.get_subscription_count()
        if not (self._obstacles_seen and matched >= wanted):
            self._matched_since = None
            return min(remaining, 0.05)
        if wanted <= 0:
            return 0.0
        if self._matched_since is None:
            self._matched_since = now
            self.get_logger().info(
                f"container/setpoint: {matched} subscriber(s) matched; "
                f"the manoeuvre starts in {self.config.start_settle:g} s"
            )
        settle = self._matched_since + self.config.start_settle - now
        return 0.0 if settle <= 0.0 else min(remaining, settle, 0.05)

    # ------------------------------------------------------------------ outputs

    def _on_tick(self) -> None:
        t = self._now()
        config = self.config
        with self._lock:
            measured, age = None, 0.0
            if config.use_feedback and self._measured is not None:
                age = time.monotonic() - self._measured_at
                if age <= config.feedback_timeout:
                    measured = self._measured
            lookahead = config.setpoint_lookahead
            if measured is not None:
                # The estimate is `age` old and the members need a goal ahead of where they are:
                # predict from it over its age and one period (at least).
                lookahead = max(lookahead, 1.0 / config.publish_rate) + age
            try:
                command = self.manoeuvre.tick(t, measured, lookahead)
            except Exception as exc:  # a policy that cannot evaluate must not stop the setpoints
                self._refusals.refuse("policy", f"feedback law failed: {type(exc).__name__}: {exc}")
                command = self._last_command
                if command is None:
                    return
            self._last_command = command
            self._wake.notify()
        stamp = self.get_clock().now()
        try:
            msg = conv.pose_covariance_from_container(
                command.setpoint_q, command.setpoint_X, config.frame_id, stamp
            )
        except EllipsoidError as exc:
            self._refusals.refuse("setpoint", f"setpoint not publishable: {exc}")
            return
        self._pub_setpoint.publish(msg)
        if command.plan_id != self._published_plan_id:
            self._on_new_plan(command, stamp)
        if self._diagnostics_due:  # a certificate came in
            self._diagnostics_due = False
            self._publish_diagnostics()
        if command.phase != self._last_phase:
            self._last_phase = command.phase
            self.get_logger().info(f"phase: {command.phase.value}")
            self._publish_diagnostics()

    def _on_new_plan(self, command: Command, stamp: Any) -> None:
        """The first setpoint of a new plan went out: record the latency, publish the plan."""
        self._published_plan_id = command.plan_id
        self._plan_started_stamp = conv.seconds_from_stamp(stamp.to_msg())
        change_at = self._request_started.pop(command.plan_id, math.nan)
        self._last_latency = time.monotonic() - change_at if math.isfinite(change_at) else math.nan
        with self._lock:
            plan = self.manoeuvre.plan
        if plan is not None:
            tr = plan.result.trajectory
            self._pub_plan.publish(
                conv.path_from_trajectory(
                    tr.t, tr.q, self.config.frame_id, conv.stamp_from_seconds(self._plan_started_stamp), tr.X
                )
            )
        if math.isfinite(self._last_latency):
            self.get_logger().info(
                f"plan {command.plan_id} in force {self._last_latency * 1e3:.1f} ms after the obstacle change"
            )
        self._publish_markers()
        self._publish_diagnostics()

    def _publish_markers(self) -> None:
        config = self.config
        stamp = self.get_clock().now()
        with self._lock:
            command = self._last_command
            plan = self.manoeuvre.plan
            target = self.manoeuvre.target
            obstacles = dict(self._raw_obstacles)
        markers: list[Marker] = [conv.delete_all_marker(config.frame_id, stamp)]
        try:
            if command is not None:
                markers.append(
                    conv.marker_from_ellipsoid(
                        command.q,
                        configuration_from_shape(command.X),
                        ns="container",
                        id=0,
                        frame_id=config.frame_id,
                        stamp=stamp,
                        color=(0.12, 0.47, 0.71),
                        alpha=0.7,
                    )
                )
            if target is not None:
                markers.append(
                    conv.marker_from_ellipsoid(
                        target.center,
                        target.configuration,
                        ns="target",
                        id=0,
                        frame_id=config.frame_id,
                        stamp=stamp,
                        color=(0.17, 0.63, 0.17),
                        alpha=0.4,
                    )
                )
            for i, (center, Q) in enumerate(obstacles.values()):
                markers.append(
                    conv.marker_from_ellipsoid(
                        center,
                        Q,
                        ns="obstacles",
                        id=i,
                        frame_id=config.frame_id,
                        stamp=stamp,
                        color=(0.84, 0.15, 0.16),
                        alpha=0.6,
                    )
                )
            if plan is not None and config.tube_markers > 0:
                tr = plan.result.trajectory
                rows = np.unique(np.linspace(0, len(tr.t) - 1, config.tube_markers).round().astype(int))
                Q_all = tr.Q
                for i, k in enumerate(rows):
                    markers.append(
                        conv.marker_from_ellipsoid(
                            tr.q[k],
                            Q_all[k],
                            ns="plan",
                            id=i,
                            frame_id=config.frame_id,
                            stamp=stamp,
                            color=(0.12, 0.47, 0.71),
                            alpha=0.15,
                        )
                    )
                line = Marker()
                line.header = markers[0].header
                line.ns, line.id, line.type, line.action = "plan_center", 0, Marker.LINE_STRIP, Marker.ADD
                line.pose.orientation.w = 1.0
                line.scale.x = 0.02
                line.color.r, line.color.g, line.color.b, line.color.a = 0.12, 0.47, 0.71, 1.0
                line.points = [conv.pose_stamped_from_point(p, config.frame_id).pose.position for p in tr.q]
                markers.append(line)
        except EllipsoidError as exc:
            self._refusals.refuse("markers", f"markers not publishable: {exc}")
            return
        self._pub_markers.publish(MarkerArray(markers=markers))

    def diagnostics_values(self) -> dict[str, Any]:
        """The key/values of the planner's diagnostics status (README lists them)."""
        with self._lock:
            m = self.manoeuvre
            plan = m.plan
            certificate = self._certificates.get(plan.request.id) if plan is not None else None
            command = self._last_command
            values: dict[str, Any] = {
                "phase": m.phase.value,
                "method": self.config.method,
                "integrator": self.config.integrator,
                "t": command.t if command is not None else m.t,
                "t_final": m.t_final if m.t_final is not None else float("nan"),
                "plan_id": plan.request.id if plan is not None else -1,
                "plan_reason": "+".join(plan.request.reasons) if plan is not None else "",
                # Seconds since the epoch of the first setpoint of the plan (full precision, as text).
                "plan_started_stamp": f"{self._plan_started_stamp:.6f}",
                "solve_time_s": self._solve_times.get(plan.request.id, math.nan) if plan else math.nan,
                "replan_time_s": self._replan_times.get(plan.request.id, math.nan) if plan else math.nan,
                "replan_latency_s": self._last_latency,
                "certificate": "none" if plan is None else ("done" if certificate is not None else "pending"),
                "min_clearance": certificate.min_clearance if certificate is not None else math.nan,
                "certified": bool(certificate.certified) if certificate is not None else False,
                "plan_reaches_target": bool(plan.result.certificate.reached_target) if plan else False,
                "certify_time_s": self._certify_times.get(plan.request.id, math.nan) if plan else math.nan,
                "reached_target": m.reached_target if m.reached_target is not None else "",
                "holding_target": m.holding_target,
                "obstacles": len(m.obstacles),
                "moving_obstacles": sum(ob.moving for ob in m.obstacles.values()),
                "replans": m.stats.replans_accepted,
                "replans_failed": m.stats.replans_failed,
                "replans_discarded": m.stats.replans_discarded,
                "last_failure": m.stats.last_failure,
                "uncertified_replan": self._verdict.message if self._verdict is not None else "",
                "uncertified_replan_level": self._verdict.level if self._verdict is not None else "",
                "last_solve_ok": self._last_solve.get("ok", ""),
                "last_solve_time_s": self._last_solve.get("solve_time_s", math.nan),
                "use_feedback": self.config.use_feedback,
                "feedback_fresh": self._measured is not None
                and time.monotonic() - self._measured_at <= self.config.feedback_timeout,
                "refused_total": self._refusals.total,
                "last_refusal": self._refusals.last_reason,
            }
            if m.terminal_state is not None and m.target is not None:
                q_end, X_end = m.terminal_state
                values["terminal_center_error"] = float(np.linalg.norm(q_end - m.target.center))
                values["terminal_configuration_error"] = float(
                    np.linalg.norm(configuration_from_shape(X_end) - m.target.configuration)
                )
            if self._measured is not None:
                values["estimated_center"] = " ".join(f"{v:.6g}" for v in self._measured[0])
            if command is not None:
                values["center"] = " ".join(f"{v:.6g}" for v in command.q)
            for kind in ("frame", "geometry", "action", "obstacles", "target", "poses", "policy"):
                values[f"refused_{kind}"] = self._refusals.counts.get(kind, 0)
        return values

    def _publish_diagnostics(self) -> None:
        values = self.diagnostics_values()
        level, message = self.status(values)
        status = conv.diagnostic_status(
            f"{self.get_name()}: planner", level, message, values, hardware_id=self.get_name()
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(msg)

    def status(self, values: Mapping[str, Any]) -> tuple[str, str]:
        """The diagnostics level (``OK``, ``WARN``, ``ERROR``) and message for :meth:`diagnostics_values`."""
        verdict_level, verdict = values["uncertified_replan_level"], values["uncertified_replan"]
        if values["phase"] == Phase.PLANNING.value and values["replans_failed"]:
            level, message = "ERROR", f"no plan: {values['last_failure']}"
        elif verdict_level == "ERROR":
            level, message = "ERROR", verdict
        elif values["last_solve_ok"] is False:
            level, message = (
                "WARN",
                f"last replan failed, keeping the last good plan: {values['last_failure']}",
            )
        elif verdict:
            level, message = verdict_level, verdict
        elif values["certificate"] == "done" and values["certified"] is False:
            level, message = "WARN", f"{values['phase']}: plan not certified"
        else:
            level, message = "OK", str(values["phase"])
        return level, message

    def destroy_node(self) -> None:
        """Stop the solver thread (waits for a solve in progress), then destroy the node."""
        with self._wake:
            self._stop = True
            self._wake.notify_all()
        pool, self._pool = self._pool, None
        if pool is not None:
            _stop_pool(pool)  # a solve in progress there ends now
        self._worker.join(timeout=10.0)
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run ellipsoid_ros planner`` and ``ellipsoid run planner``: the exit code."""
    return run_node(PlannerNode, args, NODE_NAME)


__all__ = ["NODE_NAME", "PlannerConfig", "PlannerNode", "build_config", "default_values", "main"]
