"""The numerical core: ellipsoids, scenarios, solvers, certificate, formation geometry.

Nothing in this package imports rclpy (``tests/core/test_no_ros.py`` proves it).
"""
