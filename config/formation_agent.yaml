# Parameters of the formation agent (node formation_agent):
#   ros2 run ellipsoid_ros formation_agent --ros-args --params-file config/formation_agent.yaml
# It maps container/setpoint to member goals x_i = q + X l_i (MATH.md section 7).
# Write floats with a decimal point (0.0, not 0): lists must be all floats.
formation_agent:
  ros__parameters:
    frame_id: map                  # frame of every message in and out
    dimension: 2                   # 2 or 3
    member_count: 4                # members N (with an empty layout: generated, well spread)
    layout: []                     # body coordinates, flat (x1, y1, x2, y2, ...), in the unit ball
    layout_margin: 0.0             # generated layout in the ball of radius 1 - margin; 0: least r_min needed
    member_radius: 0.04            # rho, radius of each member's safety sphere
    separation_margin: 0.02        # delta_m, required gap between member spheres
    r_min: 0.2                     # the planner's constraint (5); checked against the layout at start-up
    setpoint_timeout: 0.5          # seconds without a setpoint before the agent holds the last goals
    publish_rate: 20.0             # formation/goals (and formation/poses), Hz
    diagnostics_rate: 2.0          # diagnostics, Hz
    simulate: true                 # simulated members move toward their goals; publishes formation/poses
    max_speed: 8.0                 # speed limit of simulated members, m/s
    per_member_topics: false       # also member_<i>/goal (PoseStamped)
    # Simulated members start in this scenario's initial container (absolute, relative
    # to the current directory, or to the package share folder).
    scenario: config/scenarios/paper_obstacle.yaml
