# @package _global_
# Two intertwined sine curves as one stroke (the paper's Fig. pattern c: eta = 5, sigma = 0.002). The paper
# shows four rotations: noise.rotate = 0, 1.5708, 3.1416, 4.7124.
rod: {eta: 5.0}
target:
  kind: cross
  n_points: 101
  half_waves: 3
noise:             # measurement effects (rodnet.targets.measure), applied only when set
  sigma: 0.002     # per-axis Gaussian noise (m), as in the paper's Fig. pattern
  known_sigma: true # whether the design is told sigma
  quantize: null    # pixel size (m) to round to, or null
  rotate: 0.0       # rad: turns the true shape about the clamp (theta0 turns with it)
