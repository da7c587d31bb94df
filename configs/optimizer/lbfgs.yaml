# L-BFGS per rod: its own history and Armijo backtracking line search, one quasi-Newton step per design
# iteration, on each rod's loss over its initial loss (docs/design.md §3).
_target_: rodnet.inverse.LBFGS
lr: 1.0
history_size: 20
max_eval: 25
armijo: 1.0e-4
patience: 3
