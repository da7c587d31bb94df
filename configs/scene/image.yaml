# @package _global_
# Kept for old command lines: scene=image is target=image (the scene group was split into target, loads, noise).
defaults:
  - override /target: image
