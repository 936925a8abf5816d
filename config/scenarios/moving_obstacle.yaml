# A moving obstacle crosses the straight path (constrained method, MATH §6): its centre is
# q_b(t) = q_b + (t - t0) v, and clearance is enforced at its position of the moment,
# between the samples too. A static obstacle sits further along the way.
name: moving_obstacle
description: 2-D container from (0, 0) to (4, 4) past a crossing obstacle and a static one (constrained method)
dimension: 2
time: {t0: 0.0, t1: 1.0, steps: 100}
dynamics: {A: [[0, 0], [0, 0]], B: [[1, 0], [0, 1]]}
initial: {center: [0, 0], shape: [[0.5, 0], [0, 0.5]]}
target:
  center: [4, 4]
  configuration: [[0.36, 0], [0, 0.16]]
  tolerance: {center: 0.05, configuration: 0.05}
obstacles:
  - {name: crossing, center: [3.0, 0.5], configuration: [[0.16, 0], [0, 0.09]], velocity: [-2.0, 2.0]}
  - {name: rock, center: [3.0, 3.3], configuration: [[0.09, 0], [0, 0.16]]}
constraints: {mu: 12.0, nu: 5.0, r_min: 0.2, r_max: 0.7, delta: 0.05}
weights: {alpha: 1.0, beta: 1.0, gamma_obstacle: 0.0, gamma_shape: 0.0,
          lambda_center: 1000.0, lambda_shape: 1000.0}
method: constrained
integrator: zoh
