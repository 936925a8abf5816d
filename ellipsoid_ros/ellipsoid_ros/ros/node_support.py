"""Helpers shared by the nodes: parameters with validation, refusal counting, QoS, paths, ``main``.

Parameters
    :class:`ParameterSpec` describes one parameter (default, description, check);
    :class:`Parameters` declares a list of them on a node, validates the values at
    start-up (a bad one raises :class:`~ellipsoid_ros.core.errors.ParameterError`
    naming it, which :func:`run_node` turns into one log line and exit code 2) and
    on ``set_parameters`` (refused with a reason that names it).
Refusals
    :class:`RefusalLog` logs a refused message at most once per period per kind
    and counts every refusal for the diagnostics.
QoS
    :data:`TOPIC_QOS` holds the profiles of the ARCHITECTURE topic table.
Start-up
    :func:`run_node` is the body of every ``main(args=None)``.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.errors import EllipsoidError, ParameterError, ScenarioError

__all__ = [
    "EXIT_BAD_PARAMETER",
    "PACKAGE_NAME",
    "TOPIC_QOS",
    "ParameterSpec",
    "Parameters",
    "RefusalLog",
    "at_least",
    "greater_than",
    "in_range",
    "latched_qos",
    "non_empty",
    "one_of",
    "qos_for",
    "resolve_path",
    "run_node",
]

PACKAGE_NAME = "ellipsoid_ros"
EXIT_BAD_PARAMETER = 2

# ----------------------------------------------------------------------------- QoS


def latched_qos(depth: int = 1) -> QoSProfile:
    """Reliable, transient local: a subscriber that joins late gets the last ``depth`` messages."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


def _reliable(depth: int) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def _best_effort(depth: int) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


#: The QoS of each topic of the ARCHITECTURE table (relative names). Publishers of
#: full sets on ``obstacles`` and of ``target`` keep depth 1 (the newest set is the
#: whole truth); a subscriber may use the same profile (compatible with deeper ones).
TOPIC_QOS: dict[str, QoSProfile] = {
    "obstacles": latched_qos(1),
    "target": latched_qos(1),
    "container/setpoint": _reliable(10),
    "container/plan": _reliable(1),
    "container/markers": _reliable(5),
    "formation/goals": _reliable(10),
    "formation/poses": _best_effort(10),
    "diagnostics": _reliable(10),
    "member_goal": _reliable(10),
}


def qos_for(topic: str) -> QoSProfile:
    """The profile of ``topic`` (its last path components are matched, so namespaces work)."""
    name = topic.strip("/")
    for key in sorted(TOPIC_QOS, key=len, reverse=True):
        if name == key or name.endswith("/" + key):
            return TOPIC_QOS[key]
    if name.endswith("/goal"):
        return TOPIC_QOS["member_goal"]
    raise KeyError(f"no QoS profile for topic '{topic}'")


# ----------------------------------------------------------------------------- parameters

Check = Callable[[Any], "str | None"]


def greater_than(bound: float) -> Check:
    """A check: a number ``> bound``."""
    return lambda v: None if v > bound else f"expected a number > {bound:g}, got {v!r}"


def at_least(bound: float) -> Check:
    """A check: a number ``≥ bound``."""
    return lambda v: None if v >= bound else f"expected a number >= {bound:g}, got {v!r}"


def in_range(low: float, high: float) -> Check:
    """A check: ``low ≤ value ≤ high``."""
    return lambda v: None if low <= v <= high else f"expected a number in [{low:g}, {high:g}], got {v!r}"


def one_of(*choices: Any) -> Check:
    """A check: one of ``choices``."""
    listed = ", ".join(map(repr, choices))
    return lambda v: None if v in choices else f"expected one of {listed}, got {v!r}"


def non_empty(v: Any) -> str | None:
    """A check: a non-empty string or list."""
    return None if len(v) > 0 else "must not be empty"


_KINDS = {bool: "a boolean", int: "an integer", float: "a number", str: "a string"}
_KINDS_PLURAL = {bool: "booleans", int: "integers", float: "numbers", str: "strings"}


@dataclass(frozen=True)
class ParameterSpec:
    """One node parameter.

    Parameters
    ----------
    name : str
    default : bool, int, float, str or list
        Its type is the parameter's type. A list default is a list of floats
        (``list_of=float``) or of strings (``list_of=str``). ints are accepted
        for floats (YAML writes ``10`` for ``10.0``).
    description : str
    check : callable, optional
        ``check(value) -> None`` if good, else a reason (``"expected a number > 0, got -1"``).
    read_only : bool
        Set only at start-up (``set_parameters`` refuses it).
    list_of : type, optional
        Element type of a list parameter.
    """

    name: str
    default: Any
    description: str
    check: Check | None = None
    read_only: bool = False
    list_of: type | None = None

    @property
    def kind(self) -> type:
        return list if isinstance(self.default, (list, tuple)) else type(self.default)

    def coerce(self, value: Any) -> Any:
        """The value in the spec's type, or raise :class:`ParameterError` naming the parameter."""

        def bad(reason: str) -> ParameterError:
            return ParameterError(f"parameter '{self.name}': {reason}")

        kind = self.kind
        if kind is list:
            element = self.list_of or float
            if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
                raise bad(f"expected a list of {_KINDS_PLURAL[element]}, got {value!r}")
            items = list(value)
            out = []
            for item in items:
                out.append(self._coerce_scalar(element, item, bad, in_list=True))
            return out
        return self._coerce_scalar(kind, value, bad)

    def _coerce_scalar(
        self, kind: type, value: Any, bad: Callable[[str], ParameterError], in_list: bool = False
    ) -> Any:
        what = f"a list of {_KINDS_PLURAL[kind]}" if in_list else _KINDS[kind]
        if kind is bool:
            if isinstance(value, bool):
                return value
        elif kind is int:
            if isinstance(value, int) and not isinstance(value, bool):
                return int(value)
        elif kind is float:
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                number = float(value)
                if not math.isfinite(number):
                    raise bad(f"expected a finite number, got {number}")
                return number
        elif kind is str:
            if isinstance(value, str):
                return value
        raise bad(f"expected {what}, got {value!r}")

    def validate(self, value: Any) -> Any:
        """Coerced and checked value, or raise :class:`ParameterError` naming the parameter."""
        coerced = self.coerce(value)
        if self.check is not None:
            reason = self.check(coerced)
            if reason is not None:
                raise ParameterError(f"parameter '{self.name}': {reason}")
        return coerced


class Parameters:
    """Declares validated parameters on ``node`` and keeps their current (coerced) values.

    Parameters
    ----------
    node : rclpy.node.Node
    specs : sequence of ParameterSpec
    cross_check : callable, optional
        ``cross_check(values: dict) -> None`` or a reason, for rules between
        parameters (``r_min <= r_max``); the reason should name a parameter.
    on_change : callable, optional
        Called with the names of changed parameters after a successful ``set_parameters``.

    Raises
    ------
    ParameterError
        At construction, for the first bad value (its message names the parameter).
    """

    def __init__(
        self,
        node: Node,
        specs: Sequence[ParameterSpec],
        cross_check: Callable[[dict[str, Any]], str | None] | None = None,
        on_change: Callable[[set[str]], None] | None = None,
    ) -> None:
        self._node = node
        self._specs = {spec.name: spec for spec in specs}
        self._cross_check = cross_check
        self.on_change = on_change
        values: dict[str, Any] = {}
        for spec in specs:
            descriptor = ParameterDescriptor(
                description=spec.description, read_only=spec.read_only, dynamic_typing=True
            )
            default = list(spec.default) if isinstance(spec.default, (list, tuple)) else spec.default
            param = node.declare_parameter(spec.name, default, descriptor)
            values[spec.name] = spec.validate(self._plain(param.value, spec))
        self._check_all(values)
        self.values = values
        self._warn_unknown()
        node.add_on_set_parameters_callback(self._on_set)

    @staticmethod
    def _plain(value: Any, spec: ParameterSpec) -> Any:
        if value is None and spec.kind is list:
            return []  # `layout: []` in YAML has no ROS type and arrives unset
        if value is None:
            return None
        if hasattr(value, "tolist"):
            return value.tolist()
        if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
            return list(value)
        return value

    def _check_all(self, values: dict[str, Any]) -> None:
        if self._cross_check is not None:
            reason = self._cross_check(values)
            if reason is not None:
                raise ParameterError(reason)

    def _warn_unknown(self) -> None:
        overrides = getattr(self._node, "_parameter_overrides", {}) or {}
        declared = set(self._node._parameters)
        for name in sorted(set(overrides) - declared):
            if not name.startswith("qos_overrides."):
                self._node.get_logger().warning(f"unknown parameter '{name}' ignored")

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def _on_set(self, params: list[Any]) -> SetParametersResult:
        candidate = dict(self.values)
        changed: set[str] = set()
        try:
            for param in params:
                spec = self._specs.get(param.name)
                if spec is None:
                    continue  # use_sim_time and friends are rclpy's business
                candidate[param.name] = spec.validate(self._plain(param.value, spec))
                changed.add(param.name)
            self._check_all(candidate)
        except (ParameterError, EllipsoidError) as exc:
            self._node.get_logger().warning(f"refused set_parameters: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        self.values = candidate
        if changed and self.on_change is not None:
            try:
                self.on_change(changed)
            except (ParameterError, EllipsoidError, ValueError) as exc:  # keep the node alive
                self._node.get_logger().error(f"applying {sorted(changed)} failed: {exc}")
        return SetParametersResult(successful=True)


# ----------------------------------------------------------------------------- refusals


class RefusalLog:
    """Counts refused messages per kind and logs at most one line per kind per ``period`` seconds.

    Parameters
    ----------
    logger : rclpy logger (anything with ``warning(str)``)
    period : float
        Seconds between two log lines of one kind; refusals in between are counted
        and the next line says how many were not logged.
    clock : callable
        Monotonic seconds (for tests).
    """

    def __init__(self, logger: Any, period: float = 5.0, clock: Callable[[], float] = time.monotonic) -> None:
        self._logger = logger
        self._period = period
        self._clock = clock
        self.counts: dict[str, int] = {}
        self.last_reason = ""
        self._last_logged: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def refuse(self, kind: str, reason: str) -> bool:
        """Count one refusal; return whether a line was logged."""
        self.counts[kind] = self.counts.get(kind, 0) + 1
        self.last_reason = str(reason)
        now = self._clock()
        last = self._last_logged.get(kind)
        if last is not None and now - last < self._period:
            self._suppressed[kind] = self._suppressed.get(kind, 0) + 1
            return False
        suppressed = self._suppressed.pop(kind, 0)
        tail = f" ({suppressed} more {kind} refusals not logged)" if suppressed else ""
        self._logger.warning(f"refused: {reason}{tail}")
        self._last_logged[kind] = now
        return True

    def diagnostic_values(self) -> dict[str, Any]:
        """``refused_total``, ``refused_<kind>`` per kind and ``last_refusal``."""
        values: dict[str, Any] = {"refused_total": self.total}
        for kind in sorted(self.counts):
            values[f"refused_{kind}"] = self.counts[kind]
        values["last_refusal"] = self.last_reason
        return values


# ----------------------------------------------------------------------------- paths


def _share_directories() -> list[Path]:
    dirs: list[Path] = []
    try:
        from ament_index_python.packages import get_package_share_directory

        dirs.append(Path(get_package_share_directory(PACKAGE_NAME)))
    except (LookupError, OSError, ValueError, ImportError):
        pass
    # the package source folder (package.xml, config/ link) when run from a checkout
    source = Path(__file__).resolve().parents[2]
    if (source / "package.xml").is_file():
        dirs.append(source)
    return dirs


def resolve_path(path: str | os.PathLike[str]) -> Path:
    """Find a data file: as given (absolute or relative to the cwd), else in the package share directory.

    A relative path is tried against the current directory, then the package
    share directory (``get_package_share_directory('ellipsoid_ros')``), then the
    package source folder. If none exists the path relative to the current
    directory is returned, so the caller's error names it.
    """
    candidate = Path(os.path.expanduser(os.fspath(path)))
    if candidate.is_absolute() or candidate.exists():
        return candidate
    for base in _share_directories():
        if (base / candidate).exists():
            return base / candidate
    return candidate


# ----------------------------------------------------------------------------- main


def _is_context_shutdown_error(exc: BaseException) -> bool:
    """An error that ``spin`` raises because a signal shut the context down under it.

    rclpy's SIGINT/SIGTERM handler shuts the context down and then Python raises
    ``KeyboardInterrupt`` wherever the main thread is; inside a subscription's take that
    surfaces as an ``RCLError`` or as pybind11's ``RuntimeError`` ("Unable to convert call
    argument '0' to Python object": the message conversion was interrupted). Either is a
    stop, not a fault, once the context is down.
    """
    return isinstance(exc, RuntimeError) and not rclpy.ok()


def run_node(node_factory: Callable[[], Node], args: Sequence[str] | None = None, name: str = "") -> int:
    """Initialise rclpy, build the node, spin it; return the exit code.

    0 after Ctrl-C, SIGTERM or an external shutdown; 2 when the node cannot be
    built because of a bad parameter, scenario or geometry (``ParameterError``,
    ``ScenarioError``, ``EllipsoidError``: one error line naming it) or bad
    ``--ros-args``; the node is always destroyed and rclpy shut down. Use as
    ``sys.exit(run_node(MyNode, args))`` or return its value from ``main``.
    """
    logger = rclpy.logging.get_logger(name or "ellipsoid_ros")
    try:
        rclpy.init(args=args)
    except Exception as exc:  # bad --ros-args (an unreadable params file): rclpy raises RCLError
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"[{name or 'ellipsoid_ros'}] cannot start: {message}", file=sys.stderr, flush=True)
        return EXIT_BAD_PARAMETER
    node: Node | None = None
    code = 0
    try:
        try:
            node = node_factory()
        except (ParameterError, ScenarioError, EllipsoidError) as exc:
            logger.error(f"cannot start: {exc}")
            return EXIT_BAD_PARAMETER
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    except Exception as exc:
        if not _is_context_shutdown_error(exc):  # SIGTERM: rclpy shuts the context down under spin
            raise
        code = 0
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except Exception:  # destroying after shutdown may complain; nothing left to save
                pass
        rclpy.try_shutdown()
    return code
