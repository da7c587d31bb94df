# No added noise: a clean target (the paper's letters), or real data that carries its own (files, images).
defaults:
  - gaussian
  - _self_
sigma: 0.0
