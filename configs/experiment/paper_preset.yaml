# @package _global_
# The paper's learning framework as published (Algorithm 1): theory init, the paper's Adam settings, its stop
# rule alone. python scripts/train.py +experiment=paper_preset
defaults:
  - override /optimizer: paper
init: theory
max_iter: 1000
stopping:
  discrepancy: null
  rel_tol: 0.0
