"""``ellipsoid demo``: the main job, as processes.

Starts the planner, the formation agent (simulated members) and the obstacle
publisher on one scenario, each as its own process with its parameter file
(``config/<executable>.yaml``) and the scenario as the ``scenario`` parameter,
in a ROS domain of its own (``ROS_DOMAIN_ID`` as set, else a free one). An
in-process probe node watches ``container/setpoint``, ``formation/poses``,
``obstacles`` and ``diagnostics`` until the planner announces ``phase: holding``
(the end of the manoeuvre); then the nodes are stopped, a short summary is
printed (reached the target, smallest exact clearance of the container,
members' smallest separation) and the figures are written into the run folder.

The analysis (:func:`summarize`) takes plain arrays, so the system tests use it
on what they receive too.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import numpy as np

from .core.ellipsoid import configuration_from_shape, signed_distance
from .core.errors import ScenarioError
from .core.scenario import Scenario, load_scenario
from .ros.domain import DOMAIN_IDS, lock_free_domain

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2

#: Seconds the probe keeps listening after the planner holds, so the last member poses come in.
SETTLE_S = 0.5
#: Seconds after which the probe subscribes to the setpoints even without obstacles or members seen.
WATCH_READY_S = 10.0


# ----------------------------------------------------------------------------- nodes


@dataclass(frozen=True)
class NodeSpec:
    """One executable of the demo: ``ellipsoid run <executable> --ros-args --params-file F -p k:=v``."""

    executable: str
    params_file: Path | None
    parameters: Mapping[str, Any] = field(default_factory=dict)

    def command(self) -> list[str]:
        args = [sys.executable, "-m", "ellipsoid_ros.cli", "run", self.executable, "--ros-args"]
        if self.params_file is not None:
            args += ["--params-file", str(self.params_file)]
        for name, value in self.parameters.items():
            text = ("true" if value else "false") if isinstance(value, bool) else str(value)
            args += ["-p", f"{name}:={text}"]
        return args


#: Executables that subscribe to ``container/setpoint``.
SETPOINT_SUBSCRIBERS = ("formation_agent", "recorder")

#: The parameter file of each executable, in ``config/``.
PARAMS_FILES = {
    "planner": "planner.yaml",
    "formation_agent": "formation_agent.yaml",
    "obstacle_publisher": "obstacles.yaml",
    "recorder": "recorder.yaml",
}


def _params_file(executable: str) -> Path | None:
    from .ros.node_support import resolve_path

    path = resolve_path(f"config/{PARAMS_FILES[executable]}")
    return path.resolve() if path.exists() else None


def planner_method(scenario: Scenario, method: str | None) -> str:
    """The method the demo's planner plans with: ``method``, else ``planner.yaml``'s, else the scenario's."""
    if method is not None:
        return method
    path = _params_file("planner")
    if path is not None:
        import yaml

        try:
            data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
            value = data["ellipsoid_planner"]["ros__parameters"].get("method")
        except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError):
            value = None  # the planner itself reports a broken parameter file
        if isinstance(value, str):
            return value
    return scenario.method


def demo_nodes(scenario_path: Path, method: str | None, run_dir: Path, record: str | None) -> list[NodeSpec]:
    """The processes of the demo, in start order (subscribers before publishers)."""
    scenario = str(scenario_path.resolve())
    planner_parameters: dict[str, Any] = {"scenario": scenario}
    if method is not None:
        planner_parameters["method"] = method
    nodes = [
        NodeSpec("planner", _params_file("planner"), planner_parameters),
        NodeSpec("formation_agent", _params_file("formation_agent"), {"scenario": scenario}),
        NodeSpec("obstacle_publisher", _params_file("obstacle_publisher"), {"scenario": scenario}),
    ]
    # Recording: the run folder is the rosbag2 folder (metadata.yaml + <folder>_0.mcap beside
    # logs/ and figures/). The recorder starts first and stops last, so it sees the whole run.
    nodes.insert(0, NodeSpec("recorder", _params_file("recorder"), {"output": str(run_dir.resolve())}))
    # The manoeuvre starts when everyone who follows it listens: the demo's probe, the agent, the recorder.
    planner_parameters["start_subscribers"] = 1 + sum(
        spec.executable in SETPOINT_SUBSCRIBERS for spec in nodes
    )
    planner_parameters["start_wait"] = 15.0
    return nodes


class _Process:
    """A started node: its log in ``run_dir/logs``, stopped by SIGINT, then SIGTERM, then SIGKILL."""

    def __init__(self, spec: NodeSpec, log_dir: Path, env: Mapping[str, str]) -> None:
        self.spec = spec
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f"{spec.executable}.log"
        self._log = open(self.log_path, "wb")
        self.popen = subprocess.Popen(
            spec.command(),
            env=dict(env),
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,  # Ctrl-C reaches the demo, which stops the nodes in order
        )

    @property
    def running(self) -> bool:
        return self.popen.poll() is None

    def stop(self, timeout: float = 5.0) -> int | None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            if self.popen.poll() is not None:
                break
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                continue
        if self.popen.poll() is None:
            try:
                os.killpg(self.popen.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.popen.wait(timeout=10.0)
        self._log.close()
        return self.popen.returncode

    def log_tail(self, lines: int = 15) -> str:
        text = self.log_path.read_text(encoding="utf-8", errors="replace")
        return "\n".join(text.splitlines()[-lines:])


def _free_domain() -> tuple[int, IO[str]]:
    """A ROS domain id no other demo or test session holds, taken from the top of the shared pool."""
    return lock_free_domain(reversed(DOMAIN_IDS))


# ----------------------------------------------------------------------------- what was seen


@dataclass
class Observation:
    """What the probe saw, as arrays; times are header stamps, in seconds from the first message.

    ``obstacle_sets[k]`` is the obstacle set in force at setpoint ``k``:
    ``{(ns, id): (center, Q)}``.
    """

    t: list[float] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    X: list[np.ndarray] = field(default_factory=list)
    obstacle_sets: list[dict[tuple[str, int], tuple[np.ndarray, np.ndarray]]] = field(default_factory=list)
    member_t: list[float] = field(default_factory=list)
    members: list[np.ndarray] = field(default_factory=list)
    diagnostics: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Summary:
    """The demo's findings."""

    ended: bool
    reached_target: bool
    terminal_center_error: float
    terminal_configuration_error: float
    min_clearance: float
    min_member_separation: float
    setpoints: int
    replans: int
    solve_time_s: float
    certified: bool

    def lines(self) -> list[str]:
        def num(value: float) -> str:
            return "n/a" if not math.isfinite(value) else f"{value:.4g}"

        reached = "yes" if self.reached_target else "no"
        return [
            f"  manoeuvre ended:       {'yes' if self.ended else 'no (timed out)'}",
            f"  reached the target:    {reached} (centre error {num(self.terminal_center_error)}, "
            f"configuration error {num(self.terminal_configuration_error)})",
            f"  smallest clearance:    {num(self.min_clearance)} (exact, container vs obstacles, "
            f"{self.setpoints} setpoints)",
            f"  members' separation:   {num(self.min_member_separation)} (smallest, over all poses)",
            f"  plan: {self.replans} plan(s), last solve {num(self.solve_time_s * 1e3)} ms, "
            f"certified: {'yes' if self.certified else 'no'}",
        ]


def clearances(
    q: Sequence[np.ndarray],
    X: Sequence[np.ndarray],
    obstacle_sets: Sequence[Mapping[Any, tuple[np.ndarray, np.ndarray]]],
) -> np.ndarray:
    """Exact signed distance (MATH §3) of each container state to its nearest obstacle (``inf`` if none)."""
    out = np.full(len(q), math.inf)
    for k, (qk, Xk, obstacles) in enumerate(zip(q, X, obstacle_sets, strict=True)):
        Qk = configuration_from_shape(Xk)
        for center, Qb in obstacles.values():
            out[k] = min(out[k], signed_distance(qk, Qk, center, Qb).value)
    return out


def min_separation(members: Sequence[np.ndarray]) -> float:
    """The smallest distance between two members over all pose sets (``inf`` with fewer than two)."""
    best = math.inf
    for points in members:
        if len(points) < 2:
            continue
        d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
        d[np.diag_indices_from(d)] = math.inf
        best = min(best, float(d.min()))
    return best


def _float(values: Mapping[str, str], key: str) -> float:
    try:
        return float(values.get(key, "nan"))
    except ValueError:
        return math.nan


def summarize(observation: Observation, scenario: Scenario, ended: bool) -> Summary:
    """The findings from what was seen, and the planner's last diagnostics."""
    diag = observation.diagnostics
    return Summary(
        ended=ended,
        reached_target=diag.get("reached_target") == "true",
        terminal_center_error=_float(diag, "terminal_center_error"),
        terminal_configuration_error=_float(diag, "terminal_configuration_error"),
        min_clearance=float(np.min(clearances(observation.q, observation.X, observation.obstacle_sets)))
        if observation.q
        else math.nan,
        min_member_separation=min_separation(observation.members),
        setpoints=len(observation.q),
        replans=int(_float(diag, "replans")) if math.isfinite(_float(diag, "replans")) else 0,
        solve_time_s=_float(diag, "solve_time_s"),
        certified=diag.get("certified") == "true",
    )


class _Watcher:
    """The in-process probe: a node in its own rclpy context, spun by :meth:`spin_until`."""

    def __init__(self, scenario: Scenario) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions
        from visualization_msgs.msg import MarkerArray

        from .ros import conversions as conv
        from .ros.node_support import latched_qos, qos_for

        self._rclpy = rclpy
        self._conv = conv
        self.scenario = scenario
        self.observation = Observation()
        self._obstacles: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]] = {}
        self._t0: float | None = None
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node("ellipsoid_demo_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        # The planner starts the manoeuvre when container/setpoint has all its subscribers (its
        # start_subscribers parameter), so this probe subscribes to it only once it sees the
        # obstacles and the members: then it has the whole run from the first setpoint.
        self._setpoint_args = (PoseWithCovarianceStamped, "container/setpoint", self._on_setpoint,
                               qos_for("container/setpoint"))  # fmt: skip
        self._listening = False
        self._created = time.monotonic()
        self._seen_obstacles = self._seen_poses = False
        self.node.create_subscription(
            PoseArray, "formation/poses", self._on_poses, qos_for("formation/poses")
        )
        self.node.create_subscription(MarkerArray, "obstacles", self._on_obstacles, latched_qos(10))
        self.node.create_subscription(
            DiagnosticArray, "diagnostics", self._on_diagnostics, qos_for("diagnostics")
        )

    def _time(self, msg: Any) -> float:
        """The message's header stamp, in seconds from the first one seen (the senders' clock)."""
        stamp = self._conv.seconds_from_stamp(msg.header.stamp)
        if self._t0 is None:
            self._t0 = stamp
        return stamp - self._t0

    def _on_setpoint(self, msg: Any) -> None:
        try:
            q, X = self._conv.ellipsoid_from_pose_covariance(msg, self.scenario.n)
        except ValueError:
            return
        o = self.observation
        o.t.append(self._time(msg))
        o.q.append(q)
        o.X.append(X)
        o.obstacle_sets.append(dict(self._obstacles))

    def _on_poses(self, msg: Any) -> None:
        try:
            points = self._conv.points_from_pose_array(msg, self.scenario.n)
        except ValueError:
            return
        self.observation.member_t.append(self._time(msg))
        self.observation.members.append(points)
        self._seen_poses = True
        self._listen()

    def _listen(self) -> None:
        """Subscribe to the setpoints once obstacles and members are in (or after WATCH_READY_S)."""
        ready = self._seen_obstacles and self._seen_poses
        if not self._listening and (ready or time.monotonic() - self._created > WATCH_READY_S):
            self._listening = True
            self.node.create_subscription(*self._setpoint_args)

    def _on_obstacles(self, msg: Any) -> None:
        updates, refusals = self._conv.obstacle_updates(msg, self.scenario.n, self.scenario.frame_id)
        if not refusals:
            self._obstacles = self._conv.apply_obstacle_updates(self._obstacles, updates)
            self._seen_obstacles = True
            self._listen()

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            if status.name.endswith(": planner"):
                self.observation.diagnostics = {kv.key: kv.value for kv in status.values}

    @property
    def phase(self) -> str:
        return self.observation.diagnostics.get("phase", "")

    def spin_until(self, done: Any, deadline: float) -> bool:
        while not done():
            self._listen()
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


# ----------------------------------------------------------------------------- figures


def _from_motion(o: Observation) -> Observation:
    """The observation from the last setpoint before the container moved (the start-up wait cut off)."""
    moving = [k for k in range(len(o.q)) if np.any(o.q[k] != o.q[0]) or np.any(o.X[k] != o.X[0])]
    start = max(moving[0] - 1, 0) if moving else 0
    t0 = o.t[start] if o.t else 0.0
    keep = [k for k in range(len(o.member_t)) if o.member_t[k] >= t0]
    return Observation(
        t=[t - t0 for t in o.t[start:]],
        q=o.q[start:],
        X=o.X[start:],
        obstacle_sets=o.obstacle_sets[start:],
        member_t=[o.member_t[k] - t0 for k in keep],
        members=[o.members[k] for k in keep],
        diagnostics=o.diagnostics,
    )


def write_demo_figures(out_dir: Path, observation: Observation, scenario: Scenario) -> list[Path]:
    """The figures of the run (``io.figures.write_figures``) from what the probe saw."""
    from .io.figures import ObstacleTrack, write_figures

    o = _from_motion(observation)
    t = np.asarray(o.t)
    q = np.asarray(o.q)
    Q = np.asarray([configuration_from_shape(X) for X in o.X])
    tracks = []
    keys = sorted({key for obstacles in o.obstacle_sets for key in obstacles})
    for key in keys:
        rows = [k for k, obstacles in enumerate(o.obstacle_sets) if key in obstacles]
        centers = np.asarray([o.obstacle_sets[k][key][0] for k in rows])
        configuration = o.obstacle_sets[rows[-1]][key][1]
        tracks.append(ObstacleTrack(f"{key[0]}/{key[1]}", t[rows], centers, configuration))
    target = scenario.target
    members = None
    sizes = {len(points) for points in o.members}
    if o.members and len(sizes) == 1:
        members = (np.asarray(o.member_t), np.asarray(o.members))
    return write_figures(
        out_dir,
        t,
        q,
        Q,
        target=(target.center, target.configuration) if target is not None else None,
        obstacles=tracks,
        members=members,
        title=scenario.name,
    )


# ----------------------------------------------------------------------------- the command


def run_demo(
    scenario_path: str | os.PathLike[str],
    record: str | None = None,
    method: str | None = None,
    timeout: float = 120.0,
) -> int:
    """Run the demo; returns 0 when the manoeuvre ended in the target set, 1 otherwise, 2 on bad input.

    Parameters
    ----------
    scenario_path : path
        The scenario file (``config/scenarios/paper_obstacle.yaml``); it must have a target.
    record : str, optional
        The run folder (default ``runs/<UTC timestamp>``); logs and figures go there,
        and the recording when the recorder is part of the demo.
    method : ``"paper"`` or ``"constrained"``, optional
        The planner's ``method`` parameter; by default ``config/planner.yaml``'s (constrained),
        or the scenario's if that file sets none.
    timeout : float
        Seconds before giving up on the manoeuvre.
    """
    from .ros.node_support import resolve_path

    path = resolve_path(scenario_path)
    try:
        scenario = load_scenario(path)
    except ScenarioError as exc:
        print(f"ellipsoid demo: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if scenario.target is None:
        print(
            f"ellipsoid demo: {path.name}: target: the demo needs a scenario with a target", file=sys.stderr
        )
        return EXIT_BAD_INPUT
    if not timeout > 0:
        print(f"ellipsoid demo: --timeout: expected a number > 0, got {timeout}", file=sys.stderr)
        return EXIT_BAD_INPUT
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    run_dir = Path(record) if record else Path("runs") / stamp
    run_dir.mkdir(parents=True, exist_ok=True)

    lock: IO[str] | None = None
    if not os.environ.get("ROS_DOMAIN_ID"):
        domain_id, lock = _free_domain()
        os.environ["ROS_DOMAIN_ID"] = str(domain_id)  # the probe in this process joins it too
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "RCUTILS_COLORIZED_OUTPUT": "0"}
    specs = demo_nodes(path, method, run_dir, record)
    print(
        f"ellipsoid demo: {scenario.name} ({planner_method(scenario, method)}), "
        f"{len(specs)} nodes in ROS domain {os.environ['ROS_DOMAIN_ID']}, run folder {run_dir}",
        flush=True,
    )
    processes: list[_Process] = []

    def on_sigterm(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt  # stop the nodes on the way out, as for Ctrl-C

    main_thread = threading.current_thread() is threading.main_thread()
    previous_sigterm = signal.signal(signal.SIGTERM, on_sigterm) if main_thread else None
    watcher: _Watcher | None = None
    ended = False
    failure = ""
    try:
        watcher = _Watcher(scenario)
        for spec in specs:
            processes.append(_Process(spec, run_dir / "logs", env))
        deadline = time.monotonic() + timeout
        w = watcher

        def done() -> bool:
            return w.phase == "holding" or any(not p.running for p in processes)

        ended = watcher.spin_until(done, deadline) and watcher.phase == "holding"
        dead = [p for p in processes if not p.running]
        if dead:
            failure = f"{dead[0].spec.executable} exited with code {dead[0].popen.returncode}"
        elif not ended:
            failure = f"the manoeuvre did not end within {timeout:g} s (planner phase '{watcher.phase}')"
        else:
            watcher.spin_until(lambda: False, time.monotonic() + SETTLE_S)
    except KeyboardInterrupt:
        failure = "interrupted"
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous_sigterm)
        for process in reversed(processes):
            process.stop()
        if watcher is not None:
            watcher.close()
        if lock is not None:
            lock.close()
    if failure:
        print(f"ellipsoid demo: {failure}", file=sys.stderr)
        for process in processes:
            if process.popen.returncode not in (0, None) or not ended:
                print(f"--- {process.spec.executable} log ({process.log_path}):", file=sys.stderr)
                print(process.log_tail(), file=sys.stderr)
    assert watcher is not None or failure
    if watcher is None:
        return EXIT_FAILED
    observation = watcher.observation
    summary = summarize(observation, scenario, ended)
    print("summary:")
    for line in summary.lines():
        print(line)
    if observation.q:
        figures = write_demo_figures(run_dir / "figures", observation, scenario)
        print(f"  figures:               {len(figures)} in {run_dir / 'figures'}")
    if (run_dir / "metadata.yaml").is_file():
        print(f"  recording:             {run_dir} (ellipsoid info|plot|replay {run_dir})")
    else:
        print(f"  recording:             none written in {run_dir} (see {run_dir / 'logs' / 'recorder.log'})")
    return EXIT_OK if ended and summary.reached_target else EXIT_FAILED
