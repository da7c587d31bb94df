# @package _global_
# An inward spiral of 1.75 turns, curvature growing 4x along s (the paper's Fig. pattern b: eta = 15).
rod: {eta: 15.0}
target:
  kind: spiral
  n_points: 101
  turns: 1.75
  growth: 4.0
noise:             # measurement effects (rodnet.targets.measure), applied only when set
  sigma: 0.002     # per-axis Gaussian noise (m), as in the paper's Fig. pattern
  known_sigma: true # whether the design is told sigma
  quantize: null    # pixel size (m) to round to, or null
  rotate: 0.0       # rad: turns the true shape about the clamp (theta0 turns with it)
