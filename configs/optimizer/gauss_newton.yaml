# Levenberg-Marquardt on the point residuals (the default: fewest forward solves).
_target_: rodnet.inverse.GaussNewton
damping: 1.0e-3
increase: 10.0
decrease: 0.1         # the classic Marquardt factor: lambda / 10 after an accepted step (docs/results/cost.md)
min_damping: 1.0e-9
max_tries: 12
patience: 2         # rel_tol over two accepted steps: a rod still converging is not called stalled
