# @package _global_
# A photo or scan of one dark stroke on light paper: Otsu threshold, skeleton, ordered path, resampled.
# clamp: null takes the top-most (then left-most) end as the clamp; or give a pixel [row, col] near it.
# px_to_m: metres per pixel (used with units: physical).
target:
  kind: image
  path: ???
  px_to_m: 1.0
  clamp: null
  n_points: 101
  units: unit
  theta0: null
  sigma: null
noise:             # measurement effects (rodnet.targets.measure), applied only when set
  sigma: 0.0       # per-axis Gaussian noise (m)
  known_sigma: true # whether the design is told sigma
  quantize: null    # pixel size (m) to round to, or null
  rotate: 0.0       # rad: turns the true shape about the clamp (theta0 turns with it)
