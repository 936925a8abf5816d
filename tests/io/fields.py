"""Field-by-field comparison of an rclpy message with a message decoded by another library.

The other side may be a rosbags dataclass or an mcap_ros2 dynamic message: fields
are read by name, arrays compared element-wise, nested messages recursively.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _is_message(value: Any) -> bool:
    return hasattr(type(value), "get_fields_and_field_types")


def assert_fields_equal(expected: Any, actual: Any, path: str = "msg") -> None:
    """Fail with the path of the first field that differs (``msg.pose.covariance[3]``)."""
    if _is_message(expected):
        for name in expected.get_fields_and_field_types():
            assert hasattr(actual, name), f"{path}.{name}: missing on the decoded message"
            assert_fields_equal(getattr(expected, name), getattr(actual, name), f"{path}.{name}")
        return
    if isinstance(expected, bytes) and len(expected) == 1 and isinstance(actual, int):
        expected = expected[0]  # a ROS `byte` field: bytes of length one in rclpy, an int elsewhere
    if isinstance(expected, (str, bytes, bool, int, float)):
        assert actual == expected, f"{path}: expected {expected!r}, got {actual!r}"
        return
    # sequences and arrays: numpy arrays, array.array, lists of messages
    expected_items = list(expected)
    actual_items = list(actual)
    assert len(actual_items) == len(expected_items), (
        f"{path}: expected {len(expected_items)} items, got {len(actual_items)}"
    )
    if expected_items and not _is_message(expected_items[0]):
        np.testing.assert_array_equal(np.asarray(actual_items), np.asarray(expected_items), err_msg=path)
        return
    for i, (e, a) in enumerate(zip(expected_items, actual_items, strict=True)):
        assert_fields_equal(e, a, f"{path}[{i}]")
