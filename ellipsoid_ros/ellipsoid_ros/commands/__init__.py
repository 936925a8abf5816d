"""Offline subcommands of the ``ellipsoid`` command that need no ROS."""
