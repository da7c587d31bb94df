# @package _global_
# The paper's random targets carried into space (rodnet.targets.random3d): the tangent
# d3 = (cos phi cos theta, cos phi sin theta, sin phi), theta(s) the planar target's degree-5 polynomial
# (coefficients from U[-10, 10], drawn first: the planar random target's theta for the same seed) and phi(s), the
# elevation out of the x-y plane, a second one with coefficients from U[-0.25, 0.25] (|phi| <= 1.5 rad < pi/2:
# never past a pole); S = 1, 101 points uniform in arc length, clamped at the origin with d3(0) known. Gravity -y.
# eta: rod.eta (the default 10). Noise: noise=gaussian (sigma 0.001 on every coordinate of every point).
target:
  kind: random3d
  degree: 5
  coef_range: 10.0
  coef_range_z: 0.25
  n_points: 101
  seed: ${seed}  # which random target: follows `seed` unless set (target.seed=7 keeps it while seed varies the noise)
