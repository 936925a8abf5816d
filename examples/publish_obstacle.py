"""Feed one obstacle to the planner from your own node (the README's example).

    .venv/bin/python examples/publish_obstacle.py [x y semi_x semi_y]

An ellipsoid as a ``visualization_msgs/Marker`` of type SPHERE (ARCHITECTURE):
``pose.position`` is the centre, ``pose.orientation`` rotates the frame axes onto
the principal axes, ``scale`` holds the full axis lengths (2 × semi-axis). The
array starts with DELETEALL, so it is the full set, and the publisher is
reliable and transient local, so a planner that starts later still gets it.
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import Marker, MarkerArray


def obstacle_set(x: float, y: float, semi_x: float, semi_y: float, frame_id: str = "map") -> MarkerArray:
    clear = Marker(action=Marker.DELETEALL)
    clear.header.frame_id = frame_id
    rock = Marker(ns="perception", id=7, type=Marker.SPHERE, action=Marker.ADD)
    rock.header.frame_id = frame_id
    rock.pose.position.x, rock.pose.position.y = x, y
    rock.pose.orientation.w = 1.0  # principal axes along x and y
    rock.scale.x, rock.scale.y, rock.scale.z = 2 * semi_x, 2 * semi_y, 0.01  # z is ignored in 2-D
    rock.color.r, rock.color.a = 1.0, 0.6
    return MarkerArray(markers=[clear, rock])


def main(argv: list[str]) -> None:
    x, y, semi_x, semi_y = (float(v) for v in (argv or ["2.0", "1.2", "0.3", "0.3"]))
    rclpy.init()
    node = rclpy.create_node("my_perception")
    try:
        qos = QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        publisher = node.create_publisher(MarkerArray, "obstacles", qos)
        publisher.publish(obstacle_set(x, y, semi_x, semi_y))
        node.get_logger().info(f"obstacle at ({x}, {y}) published; Ctrl-C to stop")
        rclpy.spin(node)  # stay up: transient local serves planners that join later
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main(sys.argv[1:])
