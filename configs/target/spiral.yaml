# @package _global_
# An inward spiral of 1.75 turns, curvature growing 4x along s (the paper's Fig. pattern b: eta = 15,
# sigma = 0.002).
defaults:
  - override /noise: pattern
rod: {eta: 15.0}
target:
  kind: spiral
  n_points: 101
  turns: 1.75
  growth: 4.0
