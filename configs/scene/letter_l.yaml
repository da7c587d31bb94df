# @package _global_
# Kept for old command lines: scene=letter_l is target=letter_l (the scene group was split into target, loads, noise).
defaults:
  - override /target: letter_l
