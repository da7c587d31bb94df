# The paper's noise for its pattern figures (circle, spiral, cross): sigma = 0.002.
defaults:
  - gaussian
  - _self_
sigma: 0.002
