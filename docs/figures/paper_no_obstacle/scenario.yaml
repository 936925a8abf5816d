# The seed paper's case "without obstacle constraint" (Mathematics 2022, 10(19), 3478, section 4).
# The paper's own numbers did not survive in its text, so these values are ours:
# the 2-D setting, horizon [0, 1] and step 0.01 of the seed's tables S1-S4, and a
# start, target and obstacle placed so that the straight path crosses the obstacle.
# The obstacle weight gamma rewards distance from the obstacle (MATH.md section 4);
# with A = 0, B = I, alpha = 1 the Riccati equation escapes for gamma >= (pi / 1)^2 ~ 9.87
# on this horizon, so gamma stays below that.
name: paper_no_obstacle
description: "the same container and obstacle without the obstacle term (gamma = 0), so the tube crosses the obstacle"
dimension: 2
time: {t0: 0.0, t1: 1.0, steps: 100}
dynamics: {A: [[0, 0], [0, 0]], B: [[1, 0], [0, 1]]}
initial: {center: [0, 0], shape: [[0.5, 0], [0, 0.5]]}
target:
  center: [4, 4]
  configuration: [[0.36, 0], [0, 0.16]]
  tolerance: {center: 0.05, configuration: 0.05}
obstacles:
  - {name: rock, center: [2.0, 2.6], configuration: [[0.09, 0], [0, 0.25]], velocity: [0, 0]}
constraints: {mu: 12.0, nu: 5.0, r_min: 0.2, r_max: 0.7, delta: 0.05}
weights: {alpha: 1.0, beta: 1.0, gamma_obstacle: 0.0, gamma_shape: 0.0,
          lambda_center: 1000.0, lambda_shape: 1000.0}
method: paper
integrator: zoh
