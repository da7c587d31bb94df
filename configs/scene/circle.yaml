# @package _global_
# A circle of circumference 1 hanging below the clamp (the paper's Fig. pattern a: eta = 15, sigma = 0.002).
rod: {eta: 15.0}
target:
  kind: circle
  n_points: 101
  turns: 1.0
noise:             # measurement effects (rodnet.targets.measure), applied only when set
  sigma: 0.002     # per-axis Gaussian noise (m), as in the paper's Fig. pattern
  known_sigma: true # whether the design is told sigma
  quantize: null    # pixel size (m) to round to, or null
  rotate: 0.0       # rad: turns the true shape about the clamp (theta0 turns with it)
