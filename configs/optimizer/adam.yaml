# Adam on the surrogate parameters, per rod, for training from scratch: a linear warm-up over 50 iterations to
# lr = 0.1, then a cosine decay to 1e-4 over the rest of max_iter (decay_iter: null). betas (0.9, 0.9), not
# torch's 0.999: the loss falls by three to four decades in a few hundred iterations, and a second moment that
# remembers 1000 iterations keeps the early, large gradients and shrinks every later step (measured in
# docs/results/training.md). Adam sees each rod's loss over its initial loss (loss_scale: initial). Under
# continuation one pair of moments spans every level, one schedule the levels below the problem asked, and the
# problem asked restarts it from final_lr with final_betas; for an MLP its steps are taken on kappa0 at the
# nodes (final_space: auto; docs/design.md §8).
_target_: rodnet.inverse.Adam
lr: 0.1
betas: [0.9, 0.9]
eps: 1.0e-8
schedule: cosine     # constant | cosine | plateau
warmup: 50           # iterations of linear warm-up to lr
lr_min: 1.0e-4       # where the cosine (or plateau) decay ends
decay_iter: null     # cosine: iterations from lr to lr_min; null: max_iter - warmup
factor: 0.5          # plateau: lr times factor once the best loss has not improved ...
plateau: 50          # ... for this many iterations ...
threshold: 1.0e-2    # ... by this fraction
loss_scale: initial  # initial | none
patience: 1000       # rel_tol's window: long, as the loss wanders above its best while lr is high
final_lr: 0.02       # continuation: the problem asked restarts the schedule from this peak; null: it goes on
final_betas: [0.97, 0.97]  # continuation: the moments' decay rates on the problem asked
final_space: auto          # continuation: the problem asked's steps on kappa0 at the nodes (function),
                           # on the parameters (parameters), or auto: function for an MLP, parameters for Legendre
function_damping: 1.0e-3   # function space: the least-squares map's damping, relative to mean diag(Jk^T Jk)
