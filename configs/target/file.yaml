# @package _global_
# Measured points from a file (x y | x y 0 | csv with a header naming x, y and optionally s), ordered from
# the clamped end. units: unit scales the curve to unit length (the paper's convention); physical multiplies
# by scale (m per file unit). theta0: null estimates the clamp angle; sigma: the sensor's, if known.
defaults:
  - override /noise: none  # real data carries its own noise
target:
  kind: file
  path: ???
  units: unit
  scale: 1.0
  theta0: null
  sigma: null
