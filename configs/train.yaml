# Inverse design of a rod's natural curvature: python scripts/train.py [overrides]
# e.g. python scripts/train.py rod.eta=15 noise.sigma=0.002 surrogate=mlp optimizer=lbfgs seed=3 scene=circle
defaults:
  - _self_
  - scene: random        # the target (sets target: and noise:, and rod.eta for patterns)
  - surrogate: poly      # poly | mlp: the model of kappa0(s)
  - optimizer: gauss_newton  # gauss_newton | lbfgs | adam | paper
  - solver: rk4          # forward solver (solver.n_nodes is the design grid N)

seed: 0            # seeds the measurement noise and the MLP's initial weights
method: learn      # learn: the design loop | theory | direct: that baseline alone, scored and written alike
init: direct       # theory | direct | zero: the baseline kappa0 the surrogate is first regressed onto
gradient: adjoint  # adjoint | autograd | odeint_adjoint | finite_difference: d positions / d kappa0
max_iter: 100      # optimiser iterations
branch: target     # target: follow the equilibrium nearest the target | loading: the one loading reaches
placement: auto    # auto | fixed | scale: measured points at the target's s, or at a fitted c * s
arc_length: known  # known | chord | chord-known-length: the s assigned to measured points (targets.measure)
stopping:
  loss_threshold: 0.0  # stop once the MSE loss is at or below this
  rel_tol: 1.0e-9      # stop once the best loss improves by less than this fraction (optimizer.patience iterations)
  discrepancy: 1.0     # stop once RMS residual per coordinate <= discrepancy * sigma (known sigma); null: off

rod:
  eta: 10.0        # rho*A*g/(E*I) in 1/m^3; ignored when rod.si is set
  length: null     # the rod length in the target's units when known; null: the target's own (generated), or estimated
                   # from the points (files, images: their polyline is longer than the rod)
  theta0: 0.0      # unused by the design: the clamp angle comes from the target
  origin: [0.0, 0.0]
  si: null         # {youngs_modulus, density, radius | (area, second_moment), g}: eta from SI units

effects:           # the loads; the baselines assume gravity alone
  - {name: gravity}

noise:             # measurement effects for scenes that set none (the scene's noise node wins)
  sigma: 0.001     # per-axis Gaussian noise (m)
  known_sigma: true
  quantize: null
  rotate: 0.0

device: cpu        # cpu | cuda
dtype: float64     # float64 | float32
threads: 1         # torch intra-op threads: the tensors are small, and more threads only contend

tensorboard:
  enabled: true
  every: 10        # shape figures every k iterations

hydra:
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/train-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:job.num}
