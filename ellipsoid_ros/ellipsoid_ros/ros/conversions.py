"""The one place where ROS messages meet numpy arrays (ARCHITECTURE "wire conventions").

Everything that reads a message that came from the wire raises only
:class:`~ellipsoid_ros.core.errors.EllipsoidError` (or a subclass defined here)
with a one-line reason, so a node can refuse the message, count it and keep its
last good state. Nothing here needs ``rclpy.init()``.

Conventions
-----------
An ellipsoid in a ``PoseWithCovarianceStamped``: ``pose.position`` is the centre
(z = 0 in 2-D), the top-left ``n × n`` block of the row-major 6 × 6 covariance
is ``Q``, ``pose.orientation`` is the attitude ``W`` of ``X = Q^{1/2} W`` (a
rotation about z in 2-D).

An ellipsoid as a ``Marker`` of type ``SPHERE``: ``pose.position`` is the centre,
``pose.orientation`` rotates the frame axes onto the principal axes, ``scale``
holds the full axis lengths ``2·sqrt(eigenvalue)`` (a thin z scale in 2-D).

Only ``n ∈ {2, 3}`` fits these messages.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, PoseWithCovarianceStamped, Quaternion
from nav_msgs.msg import Path
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from ..core.ellipsoid import configuration_from_axes, polar, semi_axes, spd_sqrt
from ..core.errors import EllipsoidError
from ..core.validation import FloatArray, check_shape_factor, check_spd, check_vector

__all__ = [
    "DELETE",
    "DELETE_ALL",
    "DIAGNOSTIC_LEVELS",
    "MARKER_THICKNESS_2D",
    "PLANAR_TOL",
    "QUATERNION_NORM_TOL",
    "SET",
    "FrameMismatchError",
    "ObstacleUpdate",
    "Refusal",
    "UnknownActionError",
    "apply_obstacle_updates",
    "attitude_from_orientation",
    "check_dimension",
    "check_frame",
    "delete_all_marker",
    "diagnostic_status",
    "ellipsoid_from_marker",
    "ellipsoid_from_pose_covariance",
    "marker_from_ellipsoid",
    "obstacle_updates",
    "orientation_from_attitude",
    "path_from_trajectory",
    "points_from_pose_array",
    "pose_array_from_points",
    "pose_covariance_from_container",
    "pose_covariance_from_ellipsoid",
    "pose_stamped_from_point",
    "quaternion_from_rotation",
    "quaternion_from_yaw",
    "rotation_from_quaternion",
    "seconds_from_stamp",
    "stamp_from_seconds",
    "yaw_from_quaternion",
]

#: A quaternion whose norm is within this of 1 is normalised; anything else is refused.
QUATERNION_NORM_TOL = 1e-3
#: In 2-D the x and y parts of a unit quaternion must be below this (rotation about z only).
PLANAR_TOL = 1e-6
#: The z scale of a 2-D ellipse drawn as a SPHERE marker.
MARKER_THICKNESS_2D = 0.01

SET = "set"
DELETE = "delete"
DELETE_ALL = "delete_all"

#: Name → byte level of ``diagnostic_msgs/DiagnosticStatus``.
DIAGNOSTIC_LEVELS = {
    "OK": DiagnosticStatus.OK,
    "WARN": DiagnosticStatus.WARN,
    "ERROR": DiagnosticStatus.ERROR,
    "STALE": DiagnosticStatus.STALE,
}


class FrameMismatchError(EllipsoidError):
    """A message whose ``header.frame_id`` is not the node's ``frame_id`` (there is no tf here)."""


class UnknownActionError(EllipsoidError):
    """A marker with an action other than ADD/MODIFY, DELETE or DELETEALL."""


# ----------------------------------------------------------------------------- small helpers


def check_dimension(dimension: int) -> int:
    """``dimension`` as an int if it is 2 or 3 (what the messages can carry), else raise."""
    if isinstance(dimension, bool) or not isinstance(dimension, (int, np.integer)) or dimension not in (2, 3):
        raise EllipsoidError(f"dimension: messages carry 2-D or 3-D ellipsoids, got {dimension!r}")
    return int(dimension)


def check_frame(header: Header, frame_id: str | None, what: str = "message") -> None:
    """Raise :class:`FrameMismatchError` if ``frame_id`` is given and the header's differs."""
    if frame_id is not None and header.frame_id != frame_id:
        raise FrameMismatchError(f"{what}: frame_id '{header.frame_id}' is not '{frame_id}'")


def stamp_from_seconds(seconds: float) -> Time:
    """A ``builtin_interfaces/Time`` from seconds (floor to whole seconds, nanoseconds the rest)."""
    sec = math.floor(seconds)
    nanosec = round((seconds - sec) * 1e9)
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return Time(sec=int(sec), nanosec=nanosec)


def seconds_from_stamp(stamp: Time) -> float:
    """Seconds of a ``builtin_interfaces/Time``."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def _stamp(stamp: Time | float | None) -> Time:
    if stamp is None:
        return Time()
    if isinstance(stamp, Time):
        return stamp
    if hasattr(stamp, "to_msg"):  # rclpy.time.Time
        msg = stamp.to_msg()
        return msg if isinstance(msg, Time) else Time(sec=msg.sec, nanosec=msg.nanosec)
    return stamp_from_seconds(float(stamp))


def _header(frame_id: str, stamp: Time | float | None) -> Header:
    return Header(frame_id=str(frame_id), stamp=_stamp(stamp))


def _finite(values: Sequence[float], what: str) -> FloatArray:
    array = np.array(values, dtype=np.float64)
    if not np.all(np.isfinite(array)):
        raise EllipsoidError(f"{what}: contains a non-finite number (NaN or inf)")
    return array


# ----------------------------------------------------------------------------- rotations


def rotation_from_quaternion(quaternion: Sequence[float]) -> FloatArray:
    """The 3 × 3 rotation matrix of a quaternion ``(x, y, z, w)``.

    The quaternion must have norm ``1 ± QUATERNION_NORM_TOL``; it is normalised.

    Raises
    ------
    EllipsoidError
        NaN, or a norm that is not 1 (a zero quaternion included).
    """
    q = _finite(quaternion, "orientation")
    if q.shape != (4,):
        raise EllipsoidError(f"orientation: expected 4 quaternion components (x, y, z, w), got {q.shape}")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        raise EllipsoidError(f"orientation: not a unit quaternion (norm {norm:.6g})")
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ],
        dtype=np.float64,
    )


def quaternion_from_rotation(R: FloatArray) -> FloatArray:
    """The unit quaternion ``(x, y, z, w)`` with ``w ≥ 0`` of a 3 × 3 rotation matrix (Shepperd's method).

    Raises
    ------
    EllipsoidError
        If ``R`` is not a rotation (orthogonal with determinant +1, to 1e-6).
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise EllipsoidError(f"rotation: expected a finite 3 × 3 matrix, got shape {R.shape}")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise EllipsoidError("rotation: not a rotation matrix (orthogonal, det +1)")
    trace = float(np.trace(R))
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] >= R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    quat = np.array(q, dtype=np.float64)
    quat /= np.linalg.norm(quat)
    return -quat if quat[3] < 0 else quat


def quaternion_from_yaw(yaw: float) -> FloatArray:
    """``(x, y, z, w)`` of a rotation by ``yaw`` radians about z."""
    return np.array([0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)], dtype=np.float64)


def yaw_from_quaternion(quaternion: Sequence[float]) -> float:
    """The angle of a rotation about z; refuses a quaternion with x or y parts (not planar)."""
    q = _finite(quaternion, "orientation")
    norm = float(np.linalg.norm(q)) if q.shape == (4,) else 0.0
    if q.shape != (4,) or abs(norm - 1.0) > QUATERNION_NORM_TOL:
        raise EllipsoidError(f"orientation: not a unit quaternion (norm {norm:.6g})")
    x, y, z, w = q / norm
    if abs(x) > PLANAR_TOL or abs(y) > PLANAR_TOL:
        raise EllipsoidError(
            f"orientation: a 2-D ellipsoid needs a rotation about z only (x={x:.3g}, y={y:.3g})"
        )
    return 2.0 * math.atan2(z, w)


def _quaternion_array(orientation: Quaternion) -> list[float]:
    return [orientation.x, orientation.y, orientation.z, orientation.w]


def _quaternion_msg(q: FloatArray) -> Quaternion:
    return Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


def attitude_from_orientation(orientation: Quaternion, dimension: int) -> FloatArray:
    """The ``n × n`` rotation of a message orientation: about z in 2-D, full in 3-D."""
    n = check_dimension(dimension)
    if n == 2:
        yaw = yaw_from_quaternion(_quaternion_array(orientation))
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([[c, -s], [s, c]], dtype=np.float64)
    return rotation_from_quaternion(_quaternion_array(orientation))


def orientation_from_attitude(W: FloatArray) -> Quaternion:
    """The message orientation of an ``n × n`` rotation (n = 2: about z; n = 3: full)."""
    W = np.asarray(W, dtype=np.float64)
    if W.shape == (2, 2):
        if not np.allclose(W.T @ W, np.eye(2), atol=1e-6) or np.linalg.det(W) < 0:
            raise EllipsoidError("rotation: not a rotation matrix (orthogonal, det +1)")
        return _quaternion_msg(quaternion_from_yaw(math.atan2(W[1, 0], W[0, 0])))
    if W.shape == (3, 3):
        return _quaternion_msg(quaternion_from_rotation(W))
    raise EllipsoidError(f"rotation: messages carry 2 × 2 or 3 × 3 rotations, got shape {W.shape}")


# ----------------------------------------------------------------------------- PoseWithCovarianceStamped


def _center_from_position(position: Any, n: int, what: str) -> FloatArray:
    xyz = _finite([position.x, position.y, position.z], f"{what}.position")
    return xyz[:n].copy()


def _configuration_from_covariance(covariance: Any, n: int, what: str) -> FloatArray:
    flat = np.asarray(covariance, dtype=np.float64)
    if flat.shape != (36,):
        raise EllipsoidError(f"{what}.covariance: expected 36 entries, got {flat.shape}")
    block = flat.reshape(6, 6)[:n, :n]
    if not np.all(np.isfinite(block)):
        raise EllipsoidError(f"{what}.covariance: contains a non-finite number (NaN or inf)")
    if not np.any(block):
        raise EllipsoidError(f"{what}.covariance: zero-size ellipsoid (the {n} × {n} block is zero)")
    return check_spd(block, f"{what}.covariance")


def ellipsoid_from_pose_covariance(
    msg: PoseWithCovarianceStamped, dimension: int, frame_id: str | None = None, what: str = "pose"
) -> tuple[FloatArray, FloatArray]:
    """Centre and shape factor ``(q, X)`` of an ellipsoid carried in a ``PoseWithCovarianceStamped``.

    ``Q`` is the top-left ``n × n`` block of the row-major covariance, ``W`` the
    orientation, ``X = Q^{1/2} W`` (MATH §1).

    Parameters
    ----------
    msg : geometry_msgs.msg.PoseWithCovarianceStamped
    dimension : int
        2 or 3.
    frame_id : str, optional
        If given, a message in another frame is refused (:class:`FrameMismatchError`).
    what : str
        Name put at the front of the error message (the topic, say).

    Returns
    -------
    center : ndarray, shape (n,)
    X : ndarray, shape (n, n)

    Raises
    ------
    EllipsoidError
        NaN, a block that is not SPD or is zero, an orientation that is not a unit
        quaternion, a 2-D orientation that is not about z, a wrong frame.
    """
    n = check_dimension(dimension)
    check_frame(msg.header, frame_id, what)
    center = _center_from_position(msg.pose.pose.position, n, what)
    Q = _configuration_from_covariance(msg.pose.covariance, n, what)
    try:
        W = attitude_from_orientation(msg.pose.pose.orientation, n)
    except EllipsoidError as exc:
        raise EllipsoidError(f"{what}.{exc}") from None
    return center, spd_sqrt(Q) @ W


def pose_covariance_from_ellipsoid(
    center: FloatArray,
    Q: FloatArray,
    frame_id: str,
    stamp: Time | float | None = None,
    W: FloatArray | None = None,
) -> PoseWithCovarianceStamped:
    """A ``PoseWithCovarianceStamped`` carrying ``E(center, Q)`` with attitude ``W`` (identity by default)."""
    center = check_vector(center, "center")
    n = check_dimension(center.shape[0])
    Q = check_spd(Q, "configuration", n)
    W = np.eye(n) if W is None else np.asarray(W, dtype=np.float64)
    msg = PoseWithCovarianceStamped()
    msg.header = _header(frame_id, stamp)
    msg.pose.pose.position.x = float(center[0])
    msg.pose.pose.position.y = float(center[1])
    msg.pose.pose.position.z = float(center[2]) if n == 3 else 0.0
    msg.pose.pose.orientation = orientation_from_attitude(W)
    covariance = np.zeros((6, 6))
    covariance[:n, :n] = Q
    msg.pose.covariance = covariance.reshape(36)
    return msg


def pose_covariance_from_container(
    q: FloatArray, X: FloatArray, frame_id: str, stamp: Time | float | None = None
) -> PoseWithCovarianceStamped:
    """A ``PoseWithCovarianceStamped`` carrying the container ``(q, X)``; ``W`` from the polar decomposition.

    Raises
    ------
    EllipsoidError
        Non-finite values, wrong shapes, ``det X ≤ 0``, or n not in {2, 3}.
    """
    q = check_vector(q, "center")
    n = check_dimension(q.shape[0])
    X = check_shape_factor(X, "shape", n)
    Q, W = polar(X)
    return pose_covariance_from_ellipsoid(q, Q, frame_id, stamp, W)


# ----------------------------------------------------------------------------- Markers


def marker_from_ellipsoid(
    center: FloatArray,
    Q: FloatArray,
    *,
    ns: str,
    id: int,
    frame_id: str,
    stamp: Time | float | None = None,
    color: Sequence[float] = (0.8, 0.2, 0.2),
    alpha: float = 0.6,
    dimension: int | None = None,
    thickness: float = MARKER_THICKNESS_2D,
) -> Marker:
    """A ``SPHERE`` marker (action ADD) that RViz draws as ``E(center, Q)``.

    The orientation rotates the frame axes onto the principal axes (ascending
    semi-axes, right-handed), the scale is the full axis lengths
    ``2·sqrt(eig(Q))``; in 2-D the z scale is ``thickness``.
    """
    center = check_vector(center, "center", dimension)
    n = check_dimension(center.shape[0])
    Q = check_spd(Q, "configuration", n)
    radii, axes = semi_axes(Q)
    marker = Marker()
    marker.header = _header(frame_id, stamp)
    marker.ns = str(ns)
    marker.id = int(id)
    marker.type = Marker.SPHERE
    marker.action = Marker.ADD
    marker.pose.position.x = float(center[0])
    marker.pose.position.y = float(center[1])
    marker.pose.position.z = float(center[2]) if n == 3 else 0.0
    marker.pose.orientation = orientation_from_attitude(axes)
    marker.scale.x = float(2.0 * radii[0])
    marker.scale.y = float(2.0 * radii[1])
    marker.scale.z = float(2.0 * radii[2]) if n == 3 else float(thickness)
    r, g, b = (float(c) for c in color)
    marker.color = ColorRGBA(r=r, g=g, b=b, a=float(alpha))
    marker.frame_locked = False
    return marker


def delete_all_marker(frame_id: str, stamp: Time | float | None = None, ns: str = "") -> Marker:
    """A ``DELETEALL`` marker, the first entry of an array that carries a full set."""
    marker = Marker()
    marker.header = _header(frame_id, stamp)
    marker.ns = ns
    marker.action = Marker.DELETEALL
    return marker


def ellipsoid_from_marker(
    marker: Marker, dimension: int, frame_id: str | None = None, what: str = "marker"
) -> tuple[FloatArray, FloatArray]:
    """Centre and configuration ``(center, Q)`` of a ``SPHERE`` marker (inverse of ``marker_from_ellipsoid``).

    In 2-D the z scale and z position are ignored, and the orientation must be
    about z.

    Raises
    ------
    EllipsoidError
        Wrong type, NaN, a zero or negative axis length, a non-unit quaternion, a
        non-planar 2-D orientation, or (with ``frame_id``) a wrong frame.
    """
    n = check_dimension(dimension)
    check_frame(marker.header, frame_id, what)
    if marker.type != Marker.SPHERE:
        raise EllipsoidError(f"{what}: type {marker.type} is not SPHERE ({Marker.SPHERE})")
    center = _center_from_position(marker.pose.position, n, what)
    scale = _finite([marker.scale.x, marker.scale.y, marker.scale.z][:n], f"{what}.scale")
    if not np.all(scale > 0.0):
        raise EllipsoidError(f"{what}.scale: axis lengths must be positive, got {scale.tolist()}")
    try:
        axes = attitude_from_orientation(marker.pose.orientation, n)
    except EllipsoidError as exc:
        raise EllipsoidError(f"{what}.{exc}") from None
    return center, configuration_from_axes(0.5 * scale, axes)


@dataclass(frozen=True)
class ObstacleUpdate:
    """One change to a set of obstacles keyed by ``(ns, id)``.

    ``action`` is :data:`SET` (ADD/MODIFY, with ``center`` and ``configuration``),
    :data:`DELETE` (``key`` only) or :data:`DELETE_ALL`.
    """

    action: str
    key: tuple[str, int] | None = None
    center: FloatArray | None = None
    configuration: FloatArray | None = None


@dataclass(frozen=True)
class Refusal:
    """A refused marker: ``kind`` is ``"frame"``, ``"action"`` or ``"geometry"``; ``reason`` one line."""

    kind: str
    reason: str

    def __str__(self) -> str:
        return self.reason


def obstacle_updates(
    marker_array: MarkerArray, dimension: int, frame_id: str, topic: str = "obstacles"
) -> tuple[list[ObstacleUpdate], list[Refusal]]:
    """The good updates of a ``MarkerArray`` in order, and one :class:`Refusal` per bad marker.

    A marker is refused when its frame is not ``frame_id`` (a DELETE or DELETEALL
    with an empty frame is accepted, as RViz tools send them), its action is
    unknown, or (for ADD/MODIFY) its geometry is bad. Apply the updates in order
    (:func:`apply_obstacle_updates`); a DELETEALL clears what came before it.
    """
    n = check_dimension(dimension)
    updates: list[ObstacleUpdate] = []
    refusals: list[Refusal] = []
    for i, marker in enumerate(marker_array.markers):
        key = (str(marker.ns), int(marker.id))
        label = f"{topic}[{i}] (ns '{key[0]}', id {key[1]})"
        deleting = marker.action in (Marker.DELETE, Marker.DELETEALL)
        if marker.header.frame_id != frame_id and not (deleting and marker.header.frame_id == ""):
            refusals.append(
                Refusal("frame", f"{label}: frame_id '{marker.header.frame_id}' is not '{frame_id}'")
            )
            continue
        if marker.action == Marker.DELETEALL:
            updates.append(ObstacleUpdate(DELETE_ALL))
        elif marker.action == Marker.DELETE:
            updates.append(ObstacleUpdate(DELETE, key))
        elif marker.action == Marker.ADD:  # MODIFY has the same value
            try:
                center, Q = ellipsoid_from_marker(marker, n, what=label)
            except EllipsoidError as exc:
                refusals.append(Refusal("geometry", str(exc)))
                continue
            updates.append(ObstacleUpdate(SET, key, center, Q))
        else:
            refusals.append(Refusal("action", f"{label}: unknown action {marker.action}"))
    return updates, refusals


def apply_obstacle_updates(
    obstacles: Mapping[tuple[str, int], tuple[FloatArray, FloatArray]], updates: Iterable[ObstacleUpdate]
) -> dict[tuple[str, int], tuple[FloatArray, FloatArray]]:
    """A new ``{(ns, id): (center, Q)}`` after applying ``updates`` in order (the input is not changed)."""
    result = dict(obstacles)
    for update in updates:
        if update.action == DELETE_ALL:
            result.clear()
        elif update.action == DELETE:
            assert update.key is not None
            result.pop(update.key, None)
        elif update.action == SET:
            assert update.key is not None and update.center is not None and update.configuration is not None
            result[update.key] = (update.center, update.configuration)
    return result


# ----------------------------------------------------------------------------- points, paths


def _point_pose(point: FloatArray, orientation: Quaternion | None = None) -> Pose:
    pose = Pose()
    pose.position.x = float(point[0])
    pose.position.y = float(point[1])
    pose.position.z = float(point[2]) if point.shape[0] >= 3 else 0.0
    if orientation is not None:
        pose.orientation = orientation
    return pose


def points_from_pose_array(
    msg: PoseArray, dimension: int, frame_id: str | None = None, what: str = "poses"
) -> FloatArray:
    """The positions of a ``PoseArray`` as an array of shape ``(len(poses), n)`` (orientations ignored).

    Raises
    ------
    EllipsoidError
        NaN, or (with ``frame_id``) a wrong frame.
    """
    n = check_dimension(dimension)
    check_frame(msg.header, frame_id, what)
    points = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses], dtype=np.float64)
    points = points.reshape(-1, 3)[:, :n]
    if not np.all(np.isfinite(points)):
        raise EllipsoidError(f"{what}: contains a non-finite number (NaN or inf)")
    return np.ascontiguousarray(points)


def pose_array_from_points(points: FloatArray, frame_id: str, stamp: Time | float | None = None) -> PoseArray:
    """A ``PoseArray``, one pose per row of ``points`` (shape ``(N, n)``; z = 0 in 2-D; no rotation)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] not in (2, 3):
        raise EllipsoidError(f"points: expected shape (N, 2) or (N, 3), got {points.shape}")
    msg = PoseArray()
    msg.header = _header(frame_id, stamp)
    msg.poses = [_point_pose(p) for p in points]
    return msg


def pose_stamped_from_point(
    point: FloatArray, frame_id: str, stamp: Time | float | None = None
) -> PoseStamped:
    """A ``PoseStamped`` at ``point`` (shape ``(n,)``), identity orientation."""
    point = check_vector(point, "point")
    check_dimension(point.shape[0])
    msg = PoseStamped()
    msg.header = _header(frame_id, stamp)
    msg.pose = _point_pose(point)
    return msg


def path_from_trajectory(
    t: FloatArray,
    q: FloatArray,
    frame_id: str,
    stamp: Time | float | None = None,
    X: FloatArray | None = None,
) -> Path:
    """A ``nav_msgs/Path`` of the centres ``q[k]`` (shape ``(N + 1, n)``) at times ``t`` (shape ``(N + 1,)``).

    Pose ``k`` is stamped ``stamp + (t[k] − t[0])``; with shape factors ``X``
    (shape ``(N + 1, n, n)``) its orientation is the attitude ``W_k`` of ``X_k``.
    """
    t = np.asarray(t, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if t.ndim != 1 or q.ndim != 2 or q.shape[0] != t.shape[0]:
        raise EllipsoidError(f"trajectory: expected t (N,) and q (N, n), got {t.shape} and {q.shape}")
    check_dimension(q.shape[1])
    if X is not None:
        X = np.asarray(X, dtype=np.float64)
        if X.shape != (q.shape[0], q.shape[1], q.shape[1]):
            raise EllipsoidError(f"trajectory: expected X of shape {(q.shape[0], q.shape[1], q.shape[1])}")
    start = seconds_from_stamp(_stamp(stamp))
    msg = Path()
    msg.header = _header(frame_id, stamp)
    poses = []
    for k in range(t.shape[0]):
        pose = PoseStamped()
        pose.header = Header(frame_id=str(frame_id), stamp=stamp_from_seconds(start + float(t[k] - t[0])))
        orientation = orientation_from_attitude(polar(X[k])[1]) if X is not None else None
        pose.pose = _point_pose(q[k], orientation)
        poses.append(pose)
    msg.poses = poses
    return msg


# ----------------------------------------------------------------------------- diagnostics


def _format_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.6g}"
    return str(value)


def diagnostic_status(
    name: str,
    level: int | bytes | str,
    message: str,
    values: Mapping[str, Any] | None = None,
    hardware_id: str = "",
) -> DiagnosticStatus:
    """A ``DiagnosticStatus``; ``level`` is a name (``OK``, ``WARN``, ``ERROR``, ``STALE``), an int or a byte.

    ``values`` become ``KeyValue`` pairs: floats as ``%.6g``, bools as ``true``/``false``.
    """
    if isinstance(level, str):
        if level.upper() not in DIAGNOSTIC_LEVELS:
            raise ValueError(f"level: expected one of {', '.join(DIAGNOSTIC_LEVELS)}, got {level!r}")
        byte = DIAGNOSTIC_LEVELS[level.upper()]
    elif isinstance(level, bytes):
        byte = level
    else:
        byte = bytes([int(level)])
    return DiagnosticStatus(
        level=byte,
        name=str(name),
        message=str(message),
        hardware_id=str(hardware_id),
        values=[KeyValue(key=str(k), value=_format_value(v)) for k, v in (values or {}).items()],
    )
