# @package _global_
# Measured points from a file (x y | x y z | csv with a header naming x, y and optionally z and s), ordered from
# the clamped end; every point is a measurement, the first too. A z that is not all zero is a rod in space. Outputs
# are in the file's coordinates (times scale). units: unit designs a rod of unit length (divided by the rod length,
# rod.length or estimated, never the noisy polyline's), so rod.eta is eta L^3 of the real rod; physical: the file's
# units times scale (m per file unit), rod.eta in 1/m^3. clamp: [x, y] of the clamp in the file's units when the
# fixture's position is known; null estimates it with the fit. theta0: null estimates the clamp angle; sigma: the
# sensor's, if known. path: one file, or several in one batched design: a glob ("scans/*.txt"), a directory (its
# files) or a list ([a.txt,b.csv]); each gets targets/<stem>/ and the run dir results.csv / results.md
# (scripts/many_targets.py).
defaults:
  - override /noise: none  # real data carries its own noise
target:
  kind: file
  path: ???
  shard: null  # i/N: job i (0 <= i < N) takes the i-th of N slices of the sorted files (a multirun)
  units: unit
  scale: 1.0
  clamp: null
  theta0: null
  sigma: null
