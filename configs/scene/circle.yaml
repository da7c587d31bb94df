# @package _global_
# Kept for old command lines: scene=circle is target=circle (the scene group was split into target, loads, noise).
defaults:
  - override /target: circle
