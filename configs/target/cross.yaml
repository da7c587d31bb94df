# @package _global_
# Two intertwined sine curves as one stroke (the paper's Fig. pattern c: eta = 5, sigma = 0.002). The paper
# shows four rotations: noise.rotate = 0, 1.5708, 3.1416, 4.7124.
defaults:
  - override /noise: pattern
rod: {eta: 5.0}
target:
  kind: cross
  n_points: 101
  half_waves: 3
