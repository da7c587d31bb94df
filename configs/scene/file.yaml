# @package _global_
# Measured points from a file (x y | x y 0 | csv with a header naming x, y and optionally s), ordered from
# the clamped end. units: unit scales the curve to unit length (the paper's convention); physical multiplies
# by scale (m per file unit). theta0: null estimates the clamp angle; sigma: the sensor's, if known.
target:
  kind: file
  path: ???
  units: unit
  scale: 1.0
  theta0: null
  sigma: null
noise:             # measurement effects (rodnet.targets.measure), applied only when set
  sigma: 0.0       # per-axis Gaussian noise (m)
  known_sigma: true # whether the design is told sigma
  quantize: null    # pixel size (m) to round to, or null
  rotate: 0.0       # rad: turns the true shape about the clamp (theta0 turns with it)
