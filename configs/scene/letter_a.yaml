# @package _global_
# Kept for old command lines: scene=letter_a is target=letter_a (the scene group was split into target, loads, noise).
defaults:
  - override /target: letter_a
