# @package _global_
# Kept for old command lines: scene=cross is target=cross (the scene group was split into target, loads, noise).
defaults:
  - override /target: cross
