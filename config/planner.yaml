# Parameters of the planner (node ellipsoid_planner):
#   ros2 run ellipsoid_ros planner --ros-args --params-file config/planner.yaml
# The scenario file gives the defaults of dynamics, constraints, weights, initial
# state, target and horizon; the parameters below that are commented out default
# to the scenario's values, set them to override single fields.
ellipsoid_planner:
  ros__parameters:
    # Scenario file: absolute, relative to the current directory, or to the package share folder.
    scenario: config/scenarios/paper_obstacle.yaml
    # frame_id: map                 # frame of every message in and out (default: the scenario's)
    # paper | constrained. The constrained method enforces (3)-(6) and certifies each plan
    # (a solve takes 0.1-0.7 s in 2-D on 2 cores); without this line, the scenario's.
    method: constrained
    # integrator: zoh               # euler | zoh | rk4 (default: the scenario's)
    # horizon: 1.0                  # seconds from a new target to its final time (default: t1 - t0)
    # step: 0.01                    # grid step of a plan, seconds (default: (t1 - t0) / steps)
    publish_rate: 50.0              # container/setpoint, Hz
    markers_rate: 10.0              # container/markers, Hz
    diagnostics_rate: 2.0           # diagnostics, Hz (also sent at once on a phase change or a new plan)
    replan_period: 0.5              # least seconds between two obstacle-triggered replans (coalesced)
    solve_time_limit: 0.0           # seconds a constrained solve may take (0: the time its horizon has left)
    estimate_obstacle_velocity: true  # velocity of each obstacle from its last two sightings (moving ones)
    solver_process: true            # solve in a process of its own (false: a thread of the node's process)
    geometry_tolerance: 1.0e-4      # obstacle/target changes smaller than this are not changes
    use_feedback: false             # true: estimate (q, X) from formation/poses (MATH section 7)
    feedback_timeout: 0.5           # seconds after which formation/poses is stale (propagate instead)
    setpoint_lookahead: 0.0         # seconds ahead of the state the setpoint is (>= one period with feedback)
    layout: []                     # members' body coordinates, flat (x1, y1, x2, y2, ...); needed with use_feedback
    tube_markers: 12                # ellipses drawn along the planned tube in container/markers
    # With a target in the scenario, the manoeuvre starts once the first `obstacles` message is
    # in and container/setpoint has had `start_subscribers` subscribers for `start_settle`
    # seconds (a subscription can learn of the publisher later than the publisher of it),
    # or after `start_wait` seconds.
    start_wait: 2.0
    start_subscribers: 1
    start_settle: 1.0
    # target_tolerance:             # the target set M of a target from the topic (default: the scenario's)
    #   center: 0.05
    #   configuration: 0.05
    # weights:                      # MATH section 4 (default: the scenario's)
    #   alpha: 1.0
    #   beta: 1.0
    #   gamma_obstacle: 6.0
    #   gamma_shape: 0.0
    #   lambda_center: 1000.0
    #   lambda_shape: 1000.0
    # constraints:                  # (3)-(6) (default: the scenario's)
    #   mu: 12.0
    #   nu: 5.0
    #   r_min: 0.2
    #   r_max: 0.7
    #   delta: 0.05
