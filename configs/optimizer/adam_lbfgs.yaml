# The usual hand-over for training from scratch: Adam (optimizer/adam.yaml's settings; its cosine spans its
# adam_iter iterations) to find the basin, then per-rod L-BFGS from where Adam stopped to converge in it.
# python scripts/train.py surrogate=mlp optimizer=adam_lbfgs init=zero max_iter=500
_target_: rodnet.inverse.AdamLBFGS
adam_iter: 200
adam:
  _target_: rodnet.inverse.Adam
  lr: 0.1
  betas: [0.9, 0.9]
  eps: 1.0e-8
  schedule: cosine
  warmup: 50
  lr_min: 1.0e-4
  decay_iter: null
  factor: 0.5
  plateau: 50
  threshold: 1.0e-2
  loss_scale: initial
  patience: 1000
lbfgs:
  _target_: rodnet.inverse.LBFGS
  lr: 1.0
  history_size: 20
  max_eval: 25
  armijo: 1.0e-4
  patience: 3
