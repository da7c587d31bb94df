# @package _global_
# Kept for old command lines: scene=letter_c is target=letter_c (the scene group was split into target, loads, noise).
defaults:
  - override /target: letter_c
