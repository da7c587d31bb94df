# @package _global_
# Kept for old command lines: scene=spiral is target=spiral (the scene group was split into target, loads, noise).
defaults:
  - override /target: spiral
