"""Virtual-ellipsoid formation control with collision avoidance for ROS 2.

Layers, inside out: :mod:`ellipsoid_ros.core` (numpy/scipy only),
:mod:`ellipsoid_ros.io` (recordings, plots; no rclpy), :mod:`ellipsoid_ros.ros`
(conversions and nodes), :mod:`ellipsoid_ros.cli` (the ``ellipsoid`` command).
"""

__version__ = "0.1.0"
