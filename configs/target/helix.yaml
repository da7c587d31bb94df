# @package _global_
# A helical coil hanging from its clamp at the origin (rodnet.targets.helix): axis along gravity (-y), radius
# 0.05, 2 turns in a rod of length 1 (pitch, the drop per turn, follows: 0.39; give target.pitch=... with
# target.turns=null instead), 101 points at exact arc lengths, clamp tangent known. eta: rod.eta (the default 10).
target:
  kind: helix
  radius: 0.05
  turns: 2.0
  pitch: null
  length: 1.0
  n_points: 101
