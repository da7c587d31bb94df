# @package _global_
# Kept for old command lines: scene=letter_u is target=letter_u (the scene group was split into target, loads, noise).
defaults:
  - override /target: letter_u
