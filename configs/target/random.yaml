# @package _global_
# The paper's random targets (Sec. 5.1): theta(s) a degree-5 polynomial with coefficients from U[-10, 10],
# S = 1, 101 points uniform in arc length; theta0 = theta(0) comes from the target. eta: rod.eta (the default
# 10; the paper sweeps 5, 10, 15). Noise: noise=gaussian (sigma 0.001; the paper sweeps 0.0005-0.003).
target:
  kind: random
  degree: 5
  coef_range: 10.0
  n_points: 101
  seed: ${seed}  # which random target: follows `seed` unless set (target.seed=7 keeps it while seed varies the noise)
