# torch.optim.LBFGS with strong-Wolfe line search, one quasi-Newton iteration per design iteration.
_target_: rodnet.inverse.LBFGS
lr: 1.0
history_size: 20
max_eval: 25
patience: 3
