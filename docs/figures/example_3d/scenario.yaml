# A 3-D example of the paper method. The seed says its method "can obtain similar
# results" in three dimensions but gives no numbers; these values are ours.
# gamma_obstacle = 8 (below the escape bound pi^2 ~ 9.87 for this horizon) pushes the
# tube clear of the boulder; with gamma 0 it would cut through it.
name: example_3d
description: 3-D container from the origin to (3, 3, 2) past one ellipsoidal obstacle (paper method)
dimension: 3
time: {t0: 0.0, t1: 1.0, steps: 100}
dynamics:
  A: [[0, 0, 0], [0, 0, 0], [0, 0, 0]]
  B: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
initial: {center: [0, 0, 0], shape: [[0.5, 0, 0], [0, 0.5, 0], [0, 0, 0.5]]}
target:
  center: [3, 3, 2]
  configuration: [[0.25, 0, 0], [0, 0.16, 0], [0, 0, 0.09]]
  tolerance: {center: 0.05, configuration: 0.05}
obstacles:
  - {name: boulder, center: [1.5, 1.8, 1.0], configuration: [[0.16, 0, 0], [0, 0.25, 0], [0, 0, 0.16]]}
constraints: {mu: 12.0, nu: 5.0, r_min: 0.2, r_max: 0.7, delta: 0.05}
weights: {alpha: 1.0, beta: 1.0, gamma_obstacle: 8.0, gamma_shape: 0.0,
          lambda_center: 1000.0, lambda_shape: 1000.0}
method: paper
integrator: zoh
