# @package _global_
# Measured points from a file (x y | x y 0 | csv with a header naming x, y and optionally s), ordered from
# the clamped end; every point is a measurement, the first too. Outputs are in the file's coordinates (times
# scale). units: unit designs a rod of unit length (divided by the rod length, rod.length or estimated, never
# the noisy polyline's), so rod.eta is eta L^3 of the real rod; physical: the file's units times scale (m per
# file unit), rod.eta in 1/m^3. clamp: [x, y] of the clamp in the file's units when the fixture's position is
# known; null estimates it with the fit. theta0: null estimates the clamp angle; sigma: the sensor's, if known.
defaults:
  - override /noise: none  # real data carries its own noise
target:
  kind: file
  path: ???
  units: unit
  scale: 1.0
  clamp: null
  theta0: null
  sigma: null
