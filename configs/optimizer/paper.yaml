# The paper's Algorithm 1: Adam on 100 x the gradient clipped to norm 1; stop at 0.5 sum|r|^2 < 1e-3 after
# 100 iterations (docs/physics.md §7). For the full preset (theory init, no discrepancy stop): +experiment=paper_preset
_target_: rodnet.inverse.PaperAdam
lr: 1.0e-3
betas: [0.9, 0.999]
eps: 1.0e-8
grad_scale: 100.0
clip_norm: 1.0
half_sse_threshold: 1.0e-3
min_iter: 100
patience: 20
