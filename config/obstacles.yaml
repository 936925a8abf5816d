# Parameters of the obstacle publisher (node obstacle_publisher):
#   ros2 run ellipsoid_ros obstacle_publisher --ros-args --params-file config/obstacles.yaml
# Publishes the scenario's obstacles on `obstacles` as full sets (DELETEALL first),
# reliable and transient local; moving ones where they are now, q_b + (t - t0) v.
obstacle_publisher:
  ros__parameters:
    # Scenario file: absolute, relative to the current directory, or to the package share folder.
    scenario: config/scenarios/paper_obstacle.yaml
    frame_id: ""                   # empty: the scenario's frame_id (default map)
    publish_rate: 2.0              # full sets per second
    namespace: obstacles           # marker ns
    color: [0.8, 0.3, 0.2, 0.6]    # r, g, b, a
    diagnostics_rate: 1.0          # diagnostics, Hz
