# @package _global_
# scene=helix is target=helix (the scene group mirrors target for old command lines).
defaults:
  - override /target: helix
