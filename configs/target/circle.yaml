# @package _global_
# A circle of circumference 1 hanging below the clamp (the paper's Fig. pattern a: eta = 15, sigma = 0.002).
defaults:
  - override /noise: pattern
rod: {eta: 15.0}
target:
  kind: circle
  n_points: 101
  turns: 1.0
