# @package _global_
# Kept for old command lines: scene=random is target=random (the scene group was split into target, loads, noise).
defaults:
  - override /target: random
