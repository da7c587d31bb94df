# Forward simulation: python scripts/simulate.py [GROUP=OPTION ...] [KEY=VALUE ...]; --help lists the groups.
defaults:
  - _self_
  - rod: default           # default (rod.eta) | rubber (SI units)
  - loads: gravity         # gravity | tip_force | tip_follower
  - solver: rk4
  - override hydra/help: simulate

natural:           # the rod's rest shape: kappa0(s) in the plane, or u0(s) = (kappa1, kappa2, tau) in space
  kind: constant   # constant | poly | csv
  value: 0.0       # kind=constant: kappa0 (1/m), or [kappa1, kappa2, tau]
  coeffs: []       # kind=poly: kappa0(s) = sum_k coeffs[k] * s^k, or three lists [[kappa1's], [kappa2's], [tau's]]
  path: null       # kind=csv: a file with columns s,kappa0 or s,kappa1,kappa2,tau

device: cpu
dtype: float64
overwrite: false   # true: reuse a run directory that holds a previous run's outputs (they are deleted first)

hydra:
  run:
    dir: outputs/simulate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/simulate-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:job.num}
  callbacks:
    run_dir_guard:
      _target_: common.RunDirGuard
