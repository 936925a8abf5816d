"""Nodes as real processes, and an in-test rclpy probe, for the system tests.

``NodeProcess``
    ``.venv/bin/ellipsoid run <exe> --ros-args --params-file F -p k:=v`` started
    from the repository root, output to a log file; ``wait_for_log``,
    ``terminate`` (SIGINT, then SIGTERM, then SIGKILL, each with a deadline),
    ``kill``, ``returncode``.
``start_node`` (fixture)
    A factory of started ``NodeProcess`` objects that are always stopped at
    teardown, even when the test fails; their log tails are printed then (pytest
    shows them for failing tests).
``Probe`` / ``probe`` (fixture)
    An rclpy node in its own context inside the test: subscribe and collect
    messages with receive times, publish (once or on a timer), call
    ``set_parameters`` on a node, and ``wait_for(condition, timeout)`` spinning
    with a deadline.

The ROS domain comes from ``tests/conftest.py`` (``ROS_DOMAIN_ID`` in the environment).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
VENV_BIN = REPO_ROOT / ".venv" / "bin"
CONFIG = REPO_ROOT / "config"


def ellipsoid_command() -> list[str]:
    """The ``ellipsoid`` command as an argv prefix.

    ``.venv/bin/ellipsoid`` if it exists, else where the package's setup.cfg puts
    scripts (``.venv/lib/ellipsoid_ros/ellipsoid``, as ``ros2 run`` expects), else
    ``python -m ellipsoid_ros.cli`` (the same ``main``).
    """
    for candidate in (VENV_BIN / "ellipsoid", REPO_ROOT / ".venv" / "lib" / "ellipsoid_ros" / "ellipsoid"):
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return [str(candidate)]
    return [str(VENV_BIN / "python"), "-m", "ellipsoid_ros.cli"]


def format_parameter(value: Any) -> str:
    """A ``-p name:=value`` value in ROS argument syntax (YAML: bools lower case, strings quoted)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(format_parameter(v) for v in value) + "]"
    if isinstance(value, str):  # rcl reads the value as YAML: quote so '' or 'true' stay strings
        return "'" + value.replace("'", "''") + "'"
    return str(value)


class NodeProcess:
    """One executable of the package in its own process.

    Parameters
    ----------
    executable : str
        A key of ``ellipsoid_ros.cli.EXECUTABLES`` (``"formation_agent"``).
    log_path : Path
        Where stdout and stderr go.
    params_file : Path or str, optional
        Relative paths are relative to the repository root (the process's cwd).
    parameters : mapping, optional
        ``-p name:=value`` overrides.
    extra_args : sequence of str
        More ``--ros-args`` arguments (``["-r", "__ns:=/robot1"]``).
    env : mapping, optional
        Extra environment variables.
    """

    def __init__(
        self,
        executable: str,
        log_path: Path,
        params_file: Path | str | None = None,
        parameters: Mapping[str, Any] | None = None,
        extra_args: Sequence[str] = (),
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.executable = executable
        self.log_path = Path(log_path)
        args = [*ellipsoid_command(), "run", executable, "--ros-args"]
        if params_file is not None:
            args += ["--params-file", str(params_file)]
        for name, value in (parameters or {}).items():
            args += ["-p", f"{name}:={format_parameter(value)}"]
        args += list(extra_args)
        self.args = args
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", "RCUTILS_COLORIZED_OUTPUT": "0", **(env or {})}
        self._process: subprocess.Popen[bytes] | None = None
        self._log_handle: Any = None

    def start(self) -> NodeProcess:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log_handle = open(self.log_path, "wb")
        self._process = subprocess.Popen(
            self.args,
            cwd=REPO_ROOT,
            env=self.env,
            stdout=self._log_handle,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        return self

    @property
    def pid(self) -> int:
        assert self._process is not None, "not started"
        return self._process.pid

    @property
    def returncode(self) -> int | None:
        """The exit code, or None while it runs."""
        return None if self._process is None else self._process.poll()

    @property
    def running(self) -> bool:
        return self._process is not None and self._process.poll() is None

    def log(self) -> str:
        try:
            return self.log_path.read_text(encoding="utf-8", errors="replace")
        except FileNotFoundError:
            return ""

    def log_tail(self, lines: int = 40) -> str:
        return "\n".join(self.log().splitlines()[-lines:])

    def wait_for_log(self, pattern: str, timeout: float = 15.0) -> re.Match[str]:
        """Wait until the log matches ``pattern`` (a regular expression); fail with the log tail."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            match = regex.search(self.log())
            if match:
                return match
            if not self.running:
                match = regex.search(self.log())  # it may have written the line as it exited
                if match:
                    return match
                raise AssertionError(
                    f"{self.executable} exited ({self.returncode}) before /{pattern}/:\n{self.log_tail()}"
                )
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"{self.executable}: no /{pattern}/ within {timeout} s:\n{self.log_tail()}"
                )
            time.sleep(0.05)  # polling a file; the deadline above is the synchronisation

    def wait_exit(self, timeout: float = 15.0) -> int:
        """Wait for the process to end by itself; return its exit code (fail on timeout)."""
        assert self._process is not None, "not started"
        try:
            return self._process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"{self.executable} still running after {timeout} s:\n{self.log_tail()}"
            ) from None

    def send_signal(self, sig: int) -> None:
        if self.running:
            assert self._process is not None
            self._process.send_signal(sig)

    def terminate(self, timeout: float = 5.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL (each after ``timeout`` s); return the exit code."""
        process = self._process
        if process is None:
            return None
        for sig in (signal.SIGINT, signal.SIGTERM):
            if process.poll() is not None:
                break
            process.send_signal(sig)
            try:
                process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                continue
        if process.poll() is None:
            self.kill()
        self._close_log()
        return process.returncode

    def kill(self) -> None:
        """SIGKILL the process group at once (a crash, as far as its peers can tell)."""
        process = self._process
        if process is None or process.poll() is not None:
            return
        try:
            os.killpg(process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        process.wait(timeout=10)

    def _close_log(self) -> None:
        if self._log_handle is not None:
            self._log_handle.close()
            self._log_handle = None

    def __repr__(self) -> str:
        return f"NodeProcess({self.executable!r}, pid={self._process.pid if self._process else None})"


@pytest.fixture
def start_node(tmp_path: Path) -> Iterator[Callable[..., NodeProcess]]:
    """A factory ``start_node(executable, params_file=None, parameters=None, extra_args=(), env=None)``.

    Every process it starts is stopped at teardown (``terminate``), whatever the
    outcome of the test; its log tail is printed so a failing test shows it.
    """
    processes: list[NodeProcess] = []

    def start(
        executable: str,
        params_file: Path | str | None = None,
        parameters: Mapping[str, Any] | None = None,
        extra_args: Sequence[str] = (),
        env: Mapping[str, str] | None = None,
        label: str | None = None,
    ) -> NodeProcess:
        name = label or f"{executable}_{len(processes)}"
        process = NodeProcess(executable, tmp_path / f"{name}.log", params_file, parameters, extra_args, env)
        processes.append(process)
        return process.start()

    try:
        yield start
    finally:
        for process in reversed(processes):
            code = process.terminate()
            print(f"--- {process.executable} (exit {code}) log tail:\n{process.log_tail()}")


# ----------------------------------------------------------------------------- probe


@dataclass(frozen=True)
class Received:
    """A message and the monotonic time it was received at."""

    msg: Any
    t: float


class Probe:
    """An rclpy node in a context of its own, spun only inside :meth:`wait_for` and :meth:`spin_for`.

    Parameters
    ----------
    name : str
        Node name (unique in the domain during a test).
    """

    def __init__(self, name: str = "test_probe") -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received: dict[str, list[Received]] = {}
        self._publishers: dict[str, Any] = {}

    # --- topics

    def subscribe(self, topic: str, msg_type: type, qos: Any = None) -> list[Received]:
        """Collect every message on ``topic``; returns the (live) list of :class:`Received`."""
        from ellipsoid_ros.ros.node_support import qos_for

        box = self.received.setdefault(topic, [])
        self.node.create_subscription(
            msg_type, topic, lambda msg: box.append(Received(msg, time.monotonic())), qos or qos_for(topic)
        )
        return box

    def messages(self, topic: str) -> list[Any]:
        return [r.msg for r in self.received.get(topic, [])]

    def publisher(self, topic: str, msg_type: type, qos: Any = None) -> Any:
        from ellipsoid_ros.ros.node_support import qos_for

        if topic not in self._publishers:
            self._publishers[topic] = self.node.create_publisher(msg_type, topic, qos or qos_for(topic))
        return self._publishers[topic]

    def publish(self, topic: str, msg: Any, qos: Any = None) -> None:
        self.publisher(topic, type(msg), qos).publish(msg)

    def publish_periodically(
        self, topic: str, make_msg: Callable[[], Any], period: float, qos: Any = None
    ) -> Any:
        """Publish ``make_msg()`` every ``period`` s while the probe spins; returns the timer."""
        msg = make_msg()
        publisher = self.publisher(topic, type(msg), qos)
        return self.node.create_timer(period, lambda: publisher.publish(make_msg()))

    def wait_for_subscribers(self, topic: str, count: int = 1, timeout: float = 10.0) -> None:
        self.wait_for(
            lambda: self.node.count_subscribers(topic) >= count, timeout, f"{count} subscriber(s) on {topic}"
        )

    def wait_for_publishers(self, topic: str, count: int = 1, timeout: float = 10.0) -> None:
        self.wait_for(
            lambda: self.node.count_publishers(topic) >= count, timeout, f"{count} publisher(s) on {topic}"
        )

    # --- spinning

    def wait_for(self, condition: Callable[[], Any], timeout: float = 10.0, what: str = "condition") -> Any:
        """Spin until ``condition()`` is truthy; return its value, or fail after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            value = condition()
            if value:
                return value
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}")
            self.executor.spin_once(timeout_sec=min(0.05, remaining))

    def spin_for(self, duration: float) -> None:
        """Spin (handling messages) for ``duration`` s: for observing that something does *not* happen."""
        end = time.monotonic() + duration
        while (remaining := end - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(0.05, remaining))

    # --- parameters

    def set_parameters(self, node_name: str, values: Mapping[str, Any], timeout: float = 10.0) -> list[Any]:
        """Call ``/<node_name>/set_parameters``; return the list of ``SetParametersResult``."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        client = self.node.create_client(SetParameters, f"/{node_name.lstrip('/')}/set_parameters")
        try:
            self.wait_for(client.service_is_ready, timeout, f"service /{node_name}/set_parameters")
            request = SetParameters.Request(
                parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
            )
            future = client.call_async(request)
            self.wait_for(future.done, timeout, f"reply of /{node_name}/set_parameters")
            return list(future.result().results)
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


@pytest.fixture
def probe() -> Iterator[Probe]:
    """A :class:`Probe`, closed at teardown."""
    p = Probe()
    try:
        yield p
    finally:
        p.close()


def planner_status(probe: Probe) -> dict[str, str]:
    """The key/values of the planner's latest diagnostics status, ``{}`` before the first.

    The probe must have subscribed to ``diagnostics``.
    """
    for received in reversed(probe.received.get("diagnostics", [])):
        for status in received.msg.status:
            if status.name.endswith(": planner"):
                return {kv.key: kv.value for kv in status.values}
    return {}
