from glob import glob

from setuptools import find_packages, setup

package_name = "ellipsoid_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/config/scenarios", glob("config/scenarios/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="ellipsoid_ros maintainers",
    maintainer_email="maintainers@ellipsoid-ros.invalid",
    description="Virtual-ellipsoid formation control with collision avoidance for ROS 2.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "planner = ellipsoid_ros.ros.planner:main",
            "formation_agent = ellipsoid_ros.ros.formation_agent:main",
            "obstacle_publisher = ellipsoid_ros.ros.obstacle_publisher:main",
            "recorder = ellipsoid_ros.ros.recorder:main",
            "replay = ellipsoid_ros.ros.replay:main",
            "ellipsoid = ellipsoid_ros.cli:main",
        ],
    },
)
