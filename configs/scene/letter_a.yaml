# @package _global_
# The letter "A" as one smooth handwriting-like stroke of unit length from its clamped end (the paper's
# Fig. UCLA, no added noise). eta: the default 10; the paper also uses 5 and 15 (rod.eta=5 | rod.eta=15).
target:
  kind: letter_a
  n_points: 101
noise:             # measurement effects (rodnet.targets.measure), applied only when set
  sigma: 0.0       # per-axis Gaussian noise (m)
  known_sigma: true # whether the design is told sigma
  quantize: null    # pixel size (m) to round to, or null
  rotate: 0.0       # rad: turns the true shape about the clamp (theta0 turns with it)
