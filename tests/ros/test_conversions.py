"""Conversions between messages and arrays: round trips in 2-D and 3-D, and every bad case refused."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from visualization_msgs.msg import Marker, MarkerArray

from ellipsoid_ros.core.ellipsoid import configuration_from_shape
from ellipsoid_ros.core.errors import EllipsoidError
from ellipsoid_ros.ros import conversions as cv


def random_rotation(rng: np.random.Generator, n: int) -> np.ndarray:
    M, _ = np.linalg.qr(rng.normal(size=(n, n)))
    if np.linalg.det(M) < 0:
        M[:, 0] = -M[:, 0]
    return M


def random_shape(rng: np.random.Generator, n: int) -> np.ndarray:
    """A shape factor X = Q^{1/2} W with random axes, lengths and attitude."""
    V = random_rotation(rng, n)
    radii = rng.uniform(0.2, 3.0, size=n)
    root = (V * radii) @ V.T
    return root @ random_rotation(rng, n)


# ----------------------------------------------------------------------------- rotations


@pytest.mark.parametrize("seed", range(20))
def test_quaternion_round_trip_random_rotations(seed: int) -> None:
    rng = np.random.default_rng(seed)
    R = random_rotation(rng, 3)
    quat = cv.quaternion_from_rotation(R)
    assert np.linalg.norm(quat) == pytest.approx(1.0)
    assert quat[3] >= 0
    np.testing.assert_allclose(cv.rotation_from_quaternion(quat), R, atol=1e-12)


def test_quaternion_branches_near_half_turns() -> None:
    # trace ≤ 0 rotations exercise the other three branches of Shepperd's method
    for axis in np.eye(3):
        angle = math.pi - 1e-3
        quat = np.concatenate([math.sin(angle / 2) * axis, [math.cos(angle / 2)]])
        R = cv.rotation_from_quaternion(quat)
        np.testing.assert_allclose(cv.rotation_from_quaternion(cv.quaternion_from_rotation(R)), R, atol=1e-12)


def test_yaw_round_trip() -> None:
    for yaw in np.linspace(-3.1, 3.1, 13):
        assert cv.yaw_from_quaternion(cv.quaternion_from_yaw(yaw)) == pytest.approx(yaw)


def test_quaternion_refusals() -> None:
    with pytest.raises(EllipsoidError, match="not a unit quaternion"):
        cv.rotation_from_quaternion([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(EllipsoidError, match="not a unit quaternion"):
        cv.rotation_from_quaternion([0.0, 0.0, 0.0, 2.0])
    with pytest.raises(EllipsoidError, match="non-finite"):
        cv.rotation_from_quaternion([math.nan, 0.0, 0.0, 1.0])
    with pytest.raises(EllipsoidError, match="rotation about z"):
        cv.yaw_from_quaternion([1.0, 0.0, 0.0, 0.0])
    with pytest.raises(EllipsoidError, match="not a rotation"):
        cv.quaternion_from_rotation(np.diag([1.0, 1.0, -1.0]))


# ----------------------------------------------------------------------------- containers


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("seed", range(10))
def test_container_round_trip(n: int, seed: int) -> None:
    rng = np.random.default_rng(100 * n + seed)
    q = rng.normal(size=n) * 5
    if n == 2:
        yaw = rng.uniform(-math.pi, math.pi)
        W = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        V = random_rotation(rng, 2)
        X = ((V * rng.uniform(0.2, 3.0, size=2)) @ V.T) @ W
    else:
        X = random_shape(rng, 3)
    msg = cv.pose_covariance_from_container(q, X, "map", 12.5)
    assert msg.header.frame_id == "map"
    assert cv.seconds_from_stamp(msg.header.stamp) == pytest.approx(12.5)
    # the wire convention: the n × n block of the row-major covariance is Q = X Xᵀ
    np.testing.assert_allclose(np.reshape(msg.pose.covariance, (6, 6))[:n, :n], X @ X.T, atol=1e-12)
    if n == 2:
        assert msg.pose.pose.position.z == 0.0
    q_back, X_back = cv.ellipsoid_from_pose_covariance(msg, n, frame_id="map")
    np.testing.assert_allclose(q_back, q, atol=1e-12)
    np.testing.assert_allclose(X_back, X, atol=1e-9)


def test_container_2d_carries_rotation_about_z() -> None:
    X = np.array([[0.0, -0.5], [1.0, 0.0]])  # Q^{1/2} = diag(1, .5)·… rotated by 90°
    msg = cv.pose_covariance_from_container([1.0, 2.0], X, "map")
    o = msg.pose.pose.orientation
    assert (o.x, o.y) == (0.0, 0.0)
    _, X_back = cv.ellipsoid_from_pose_covariance(msg, 2)
    np.testing.assert_allclose(X_back, X, atol=1e-12)


def _good_pose(n: int = 2) -> PoseWithCovarianceStamped:
    return cv.pose_covariance_from_container(np.ones(n), 0.5 * np.eye(n), "map")


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda m: setattr(m.pose.pose.position, "x", math.nan), "position: contains a non-finite"),
        (lambda m: m.pose.covariance.__setitem__(7, math.nan), "covariance: contains a non-finite"),
        (lambda m: m.pose.covariance.__setitem__(slice(None), 0.0), "zero-size"),
        (lambda m: m.pose.covariance.__setitem__(0, -1.0), "not positive definite"),
        (lambda m: m.pose.covariance.__setitem__(1, 0.3), "not symmetric"),
        (lambda m: setattr(m.pose.pose.orientation, "w", 0.0), "not a unit quaternion"),
        (lambda m: setattr(m.pose.pose.orientation, "w", 3.0), "not a unit quaternion"),
        (lambda m: setattr(m.pose.pose.orientation, "z", math.inf), "orientation: contains a non-finite"),
        (
            lambda m: (
                setattr(m.pose.pose.orientation, "x", 1.0),
                setattr(m.pose.pose.orientation, "w", 0.0),
            ),
            "rotation about z",
        ),
    ],
)
def test_pose_covariance_refusals(mutate, reason: str) -> None:
    msg = _good_pose()
    mutate(msg)
    with pytest.raises(EllipsoidError, match=reason):
        cv.ellipsoid_from_pose_covariance(msg, 2, what="target")


def test_pose_covariance_message_names_topic_and_frame() -> None:
    msg = _good_pose()
    with pytest.raises(cv.FrameMismatchError, match="target: frame_id 'map' is not 'odom'"):
        cv.ellipsoid_from_pose_covariance(msg, 2, frame_id="odom", what="target")
    msg.pose.covariance[0] = -1.0
    with pytest.raises(EllipsoidError, match=r"^target\.covariance: not positive definite"):
        cv.ellipsoid_from_pose_covariance(msg, 2, what="target")


def test_dimension_refused() -> None:
    with pytest.raises(EllipsoidError, match="2-D or 3-D"):
        cv.ellipsoid_from_pose_covariance(_good_pose(), 4)
    with pytest.raises(EllipsoidError, match="2-D or 3-D"):
        cv.pose_covariance_from_container(np.zeros(4), np.eye(4), "map")
    with pytest.raises(EllipsoidError, match="positive determinant"):
        cv.pose_covariance_from_container(np.zeros(2), np.diag([1.0, -1.0]), "map")


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-1e3, 1e3), min_size=36, max_size=36),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=7, max_size=7),
)
def test_any_pose_message_is_accepted_or_refused_with_ellipsoid_error(cov, pose) -> None:
    msg = PoseWithCovarianceStamped()
    msg.pose.covariance = np.array(cov)
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    p.x, p.y, p.z, o.x, o.y, o.z, o.w = pose
    for n in (2, 3):
        try:
            center, X = cv.ellipsoid_from_pose_covariance(msg, n)
        except EllipsoidError as exc:
            assert "\n" not in str(exc)
        else:
            assert np.all(np.isfinite(center)) and np.linalg.det(X) > 0


# ----------------------------------------------------------------------------- markers


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("seed", range(10))
def test_marker_round_trip(n: int, seed: int) -> None:
    rng = np.random.default_rng(1000 + 10 * n + seed)
    center = rng.normal(size=n)
    Q = configuration_from_shape(random_shape(rng, n))
    marker = cv.marker_from_ellipsoid(center, Q, ns="obstacles", id=seed, frame_id="map", stamp=3.0)
    assert marker.type == Marker.SPHERE and marker.action == Marker.ADD
    assert (marker.ns, marker.id) == ("obstacles", seed)
    # scale holds the full axis lengths
    eig = np.linalg.eigvalsh(Q)
    scale = np.array([marker.scale.x, marker.scale.y, marker.scale.z])
    np.testing.assert_allclose(np.sort(scale[:n]), 2 * np.sqrt(eig), rtol=1e-12)
    if n == 2:
        assert marker.scale.z == cv.MARKER_THICKNESS_2D
        assert (marker.pose.orientation.x, marker.pose.orientation.y) == (0.0, 0.0)
    # the orientation rotates frame axis k onto a principal axis of length scale[k]
    R = cv.attitude_from_orientation(marker.pose.orientation, n)
    for k in range(n):
        np.testing.assert_allclose(Q @ R[:, k], (scale[k] / 2) ** 2 * R[:, k], atol=1e-10)
    center_back, Q_back = cv.ellipsoid_from_marker(marker, n, frame_id="map")
    np.testing.assert_allclose(center_back, center, atol=1e-12)
    np.testing.assert_allclose(Q_back, Q, atol=1e-10)


@pytest.mark.parametrize(
    ("mutate", "reason"),
    [
        (lambda m: setattr(m.pose.position, "y", math.nan), "non-finite"),
        (lambda m: setattr(m.scale, "x", math.nan), "scale: contains a non-finite"),
        (lambda m: setattr(m.scale, "x", 0.0), "axis lengths must be positive"),
        (lambda m: setattr(m.scale, "y", -1.0), "axis lengths must be positive"),
        (lambda m: setattr(m.pose.orientation, "w", 0.5), "not a unit quaternion"),
        (lambda m: setattr(m, "type", Marker.CUBE), "is not SPHERE"),
        (lambda m: (setattr(m.pose.orientation, "y", 1.0), setattr(m.pose.orientation, "w", 0.0)), "about z"),
    ],
)
def test_marker_refusals(mutate, reason: str) -> None:
    marker = cv.marker_from_ellipsoid([0.0, 0.0], np.eye(2), ns="a", id=1, frame_id="map")
    mutate(marker)
    with pytest.raises(EllipsoidError, match=reason):
        cv.ellipsoid_from_marker(marker, 2)


def test_marker_2d_ignores_zero_z_scale() -> None:
    marker = cv.marker_from_ellipsoid([0.0, 0.0], np.diag([1.0, 4.0]), ns="a", id=1, frame_id="map")
    marker.scale.z = 0.0
    _, Q = cv.ellipsoid_from_marker(marker, 2)
    np.testing.assert_allclose(Q, np.diag([1.0, 4.0]), atol=1e-12)
    with pytest.raises(EllipsoidError, match="axis lengths must be positive"):
        cv.ellipsoid_from_marker(marker, 3)


def _array(*markers: Marker) -> MarkerArray:
    return MarkerArray(markers=list(markers))


def test_obstacle_updates_apply_good_refuse_bad() -> None:
    good_a = cv.marker_from_ellipsoid([1.0, 0.0], np.eye(2), ns="obs", id=0, frame_id="map")
    good_b = cv.marker_from_ellipsoid([2.0, 0.0], 0.25 * np.eye(2), ns="obs", id=1, frame_id="map")
    wrong_frame = cv.marker_from_ellipsoid([3.0, 0.0], np.eye(2), ns="obs", id=2, frame_id="odom")
    nan_marker = cv.marker_from_ellipsoid([3.0, 0.0], np.eye(2), ns="obs", id=3, frame_id="map")
    nan_marker.scale.y = math.nan
    unknown = cv.marker_from_ellipsoid([3.0, 0.0], np.eye(2), ns="obs", id=4, frame_id="map")
    unknown.action = 7
    delete_b = Marker(ns="obs", id=1, action=Marker.DELETE)  # empty frame: accepted for deletes
    msg = _array(cv.delete_all_marker("map"), good_a, good_b, wrong_frame, nan_marker, unknown, delete_b)

    updates, refusals = cv.obstacle_updates(msg, 2, "map")
    assert [u.action for u in updates] == [cv.DELETE_ALL, cv.SET, cv.SET, cv.DELETE]
    assert [r.kind for r in refusals] == ["frame", "geometry", "action"]
    assert "obstacles[3] (ns 'obs', id 2): frame_id 'odom' is not 'map'" == refusals[0].reason
    assert "obstacles[4]" in refusals[1].reason and "scale" in refusals[1].reason
    assert "unknown action 7" in str(refusals[2])

    state = cv.apply_obstacle_updates({("old", 9): (np.zeros(2), np.eye(2))}, updates)
    assert list(state) == [("obs", 0)]
    np.testing.assert_allclose(state[("obs", 0)][0], [1.0, 0.0])


def test_obstacle_updates_wrong_frame_delete_all_refused() -> None:
    updates, refusals = cv.obstacle_updates(_array(cv.delete_all_marker("odom")), 2, "map")
    assert updates == [] and refusals[0].kind == "frame"


# ----------------------------------------------------------------------------- points, paths, diagnostics


@pytest.mark.parametrize("n", [2, 3])
def test_points_round_trip(n: int) -> None:
    points = np.random.default_rng(n).normal(size=(5, n))
    msg = cv.pose_array_from_points(points, "map", 1.0)
    assert len(msg.poses) == 5
    np.testing.assert_array_equal(cv.points_from_pose_array(msg, n, frame_id="map"), points)
    assert cv.points_from_pose_array(PoseArray(), n).shape == (0, n)
    msg.poses[2].position.x = math.nan
    with pytest.raises(EllipsoidError, match="non-finite"):
        cv.points_from_pose_array(msg, n)
    with pytest.raises(cv.FrameMismatchError):
        cv.points_from_pose_array(msg, n, frame_id="odom")


def test_pose_stamped_from_point() -> None:
    msg = cv.pose_stamped_from_point([1.0, 2.0], "map", 0.5)
    assert (msg.pose.position.x, msg.pose.position.y, msg.pose.position.z) == (1.0, 2.0, 0.0)
    assert msg.pose.orientation.w == 1.0


def test_path_from_trajectory_stamps_and_attitudes() -> None:
    t = np.linspace(0.0, 1.0, 5)
    q = np.column_stack([t, 2 * t])
    yaw = 0.3
    W = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    X = np.array([np.diag([1.0, 0.5]) @ W for _ in t])
    path = cv.path_from_trajectory(t, q, "map", 100.0, X=X)
    assert len(path.poses) == 5 and path.header.frame_id == "map"
    stamps = [cv.seconds_from_stamp(p.header.stamp) for p in path.poses]
    np.testing.assert_allclose(stamps, 100.0 + t, atol=1e-9)
    np.testing.assert_allclose([p.pose.position.y for p in path.poses], 2 * t)
    assert cv.yaw_from_quaternion(
        [
            path.poses[0].pose.orientation.x,
            0.0,
            path.poses[0].pose.orientation.z,
            path.poses[0].pose.orientation.w,
        ]
    ) == pytest.approx(yaw)
    with pytest.raises(EllipsoidError, match="trajectory"):
        cv.path_from_trajectory(t, q[:3], "map")


def test_stamp_conversion() -> None:
    for seconds in (0.0, 1.5, 1234.999999999, 7.0000000004):
        assert cv.seconds_from_stamp(cv.stamp_from_seconds(seconds)) == pytest.approx(seconds, abs=1e-9)
        assert 0 <= cv.stamp_from_seconds(seconds).nanosec < 1_000_000_000


def test_diagnostic_status() -> None:
    status = cv.diagnostic_status(
        "formation_agent: setpoint", "WARN", "stale", {"stale": True, "age": 1.23456789, "n": 3}
    )
    assert status.level == cv.DIAGNOSTIC_LEVELS["WARN"]
    assert status.name == "formation_agent: setpoint" and status.message == "stale"
    assert {kv.key: kv.value for kv in status.values} == {"stale": "true", "age": "1.23457", "n": "3"}
    assert cv.diagnostic_status("x", 2, "").level == b"\x02"
    with pytest.raises(ValueError, match="level"):
        cv.diagnostic_status("x", "BAD", "")


def test_conversions_need_no_rclpy_init() -> None:
    import rclpy

    assert not rclpy.ok()
