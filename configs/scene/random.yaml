# @package _global_
# The paper's random targets (Sec. 5.1): theta(s) a degree-5 polynomial with coefficients from U[-10, 10],
# S = 1, 101 points uniform in arc length. theta0 = theta(0) comes from the target. eta: the default 10
# (the paper sweeps 5, 10, 15).
target:
  kind: random
  degree: 5
  coef_range: 10.0
  n_points: 101
  seed: ${seed}
noise:             # measurement effects (rodnet.targets.measure), applied only when set
  sigma: 0.001     # per-axis Gaussian noise (m); the trainer's default scene (the paper sweeps 0.0005-0.003)
  known_sigma: true # whether the design is told sigma
  quantize: null    # pixel size (m) to round to, or null
  rotate: 0.0       # rad: turns the true shape about the clamp (theta0 turns with it)
