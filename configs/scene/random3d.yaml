# @package _global_
# scene=random3d is target=random3d (the scene group mirrors target for old command lines).
defaults:
  - override /target: random3d
