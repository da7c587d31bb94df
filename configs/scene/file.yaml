# @package _global_
# Kept for old command lines: scene=file is target=file (the scene group was split into target, loads, noise).
defaults:
  - override /target: file
