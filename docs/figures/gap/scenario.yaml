# A gap narrower than the container: the constrained method (MATH §6) must change the shape.
# The container starts as a disc of radius 0.5 (width 1.0); two elliptic walls leave a gap
# of width 0.6 at x = 2, so with clearance delta = 0.05 the container's half-width across
# the gap must drop to 0.25, within r_min = 0.2 (it may stretch along the gap up to r_max).
# Going round the walls (they reach |y| = 1.9) costs more than squeezing through.
name: gap
description: container squeezes through a gap narrower than its start width (constrained method)
dimension: 2
time: {t0: 0.0, t1: 1.0, steps: 100}
dynamics: {A: [[0, 0], [0, 0]], B: [[1, 0], [0, 1]]}
initial: {center: [0, 0], shape: [[0.5, 0], [0, 0.5]]}
target:
  center: [4, 0]
  configuration: [[0.25, 0], [0, 0.25]]
  tolerance: {center: 0.05, configuration: 0.05}
obstacles:
  - {name: north_wall, center: [2.0, 1.1], configuration: [[0.09, 0], [0, 0.64]]}
  - {name: south_wall, center: [2.0, -1.1], configuration: [[0.09, 0], [0, 0.64]]}
constraints: {mu: 12.0, nu: 5.0, r_min: 0.2, r_max: 0.7, delta: 0.05}
weights: {alpha: 1.0, beta: 1.0, gamma_obstacle: 0.0, gamma_shape: 0.0,
          lambda_center: 1000.0, lambda_shape: 1000.0}
method: constrained
integrator: zoh
