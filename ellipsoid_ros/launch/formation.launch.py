"""Planner, formation agent and obstacle publisher with the package's parameter files.

    ros2 launch ellipsoid_ros formation.launch.py [scenario:=/path/to/scenario.yaml]

Needs a ROS 2 install (launch, launch_ros); the pip-wheel setup of this repository
has neither, so there ``ellipsoid demo`` starts the same three nodes.
"""

from __future__ import annotations

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    config = os.path.join(get_package_share_directory("ellipsoid_ros"), "config")
    scenario = LaunchConfiguration("scenario")
    overrides = {"scenario": scenario}

    def node(executable: str, params_file: str) -> Node:
        return Node(
            package="ellipsoid_ros",
            executable=executable,
            output="screen",
            parameters=[os.path.join(config, params_file), overrides],
        )

    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "scenario",
                default_value=os.path.join(config, "scenarios", "paper_obstacle.yaml"),
                description="scenario file shared by the three nodes",
            ),
            node("planner", "planner.yaml"),
            node("formation_agent", "formation_agent.yaml"),
            node("obstacle_publisher", "obstacles.yaml"),
        ]
    )
