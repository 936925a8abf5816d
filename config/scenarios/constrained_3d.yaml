# A 3-D container past three ellipsoidal obstacles, one of them moving (constrained method,
# MATH §6), with an actuator matrix B that is 3 x 2: the vertical direction is driven only
# through a coupling (A = 0, so the third coordinate moves with u_1 + u_2).
name: constrained_3d
description: 3-D container from the origin to (3, 3, 2) past three obstacles, B of size 3 x 2 (constrained method)
dimension: 3
time: {t0: 0.0, t1: 1.0, steps: 100}
dynamics:
  A: [[0, 0, 0], [0, 0, 0], [0, 0, 0]]
  B: [[1, 0], [0, 1], [0.5, 0.5]]
initial: {center: [0, 0, 0], shape: [[0.4, 0, 0], [0, 0.4, 0], [0, 0, 0.4]]}
target:
  center: [3, 3, 3]
  configuration: [[0.16, 0, 0], [0, 0.16, 0], [0, 0, 0.16]]
  tolerance: {center: 0.05, configuration: 0.05}
obstacles:
  - {name: boulder, center: [1.5, 1.6, 1.5], configuration: [[0.16, 0, 0], [0, 0.25, 0], [0, 0, 0.16]]}
  - {name: pillar, center: [2.5, 2.3, 2.5], configuration: [[0.04, 0, 0], [0, 0.04, 0], [0, 0, 0.36]]}
  - {name: drone, center: [0.2, 1.5, 1.0], configuration: [[0.04, 0, 0], [0, 0.04, 0], [0, 0, 0.04]],
     velocity: [1.5, -1.0, 0.0]}
constraints: {mu: 12.0, nu: 5.0, r_min: 0.15, r_max: 0.7, delta: 0.05}
weights: {alpha: 1.0, beta: 1.0, gamma_obstacle: 0.0, gamma_shape: 0.0,
          lambda_center: 1000.0, lambda_shape: 1000.0}
method: constrained
integrator: zoh
