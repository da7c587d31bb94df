# @package _global_
# The letter "L" as one smooth handwriting-like stroke of unit length from its clamped end (the paper's
# Fig. UCLA, no added noise). eta: rod.eta, the default 10 (the paper also uses 5 and 15; any eta > 0 works).
defaults:
  - override /noise: none
target:
  kind: letter_l
  n_points: 101
