# Levenberg-Marquardt on the point residuals (the default: fewest forward solves).
_target_: rodnet.inverse.GaussNewton
damping: 1.0e-3
increase: 10.0
decrease: 0.3
min_damping: 1.0e-9
max_tries: 12
patience: 1
