# Adam on the surrogate parameters.
_target_: rodnet.inverse.Adam
lr: 1.0e-3
betas: [0.9, 0.999]
eps: 1.0e-8
patience: 20
