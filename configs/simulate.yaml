# Forward simulation: python scripts/simulate.py [overrides]
defaults:
  - _self_
  - scene: gravity
  - solver: rk4

rod:
  eta: 10.0        # rho*A*g/(E*I) in 1/m^3; ignored when rod.si is set
  length: 1.0      # arc length S (m)
  theta0: 0.0      # clamp angle (rad) from +x
  origin: [0.0, 0.0]
  si: null         # {youngs_modulus, density, radius | (area, second_moment), g}: eta from SI units

effects:           # the loads; each item names an effect and its parameters
  - {name: gravity}

natural:           # the rod's natural curvature kappa0(s)
  kind: constant   # constant | poly | csv
  value: 0.0       # kind=constant: kappa0 (1/m)
  coeffs: []       # kind=poly: kappa0(s) = sum_k coeffs[k] * s^k
  path: null       # kind=csv: a file with columns s,kappa0

device: cpu
dtype: float64

hydra:
  run:
    dir: outputs/simulate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/simulate-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:job.num}
