# Inverse design of a rod's natural curvature: python scripts/train.py [GROUP=OPTION ...] [KEY=VALUE ...]
# python scripts/train.py --help lists the groups and examples; --cfg job prints the composed config.
defaults:
  - _self_
  - rod: default           # the rod: default (rod.eta) | rubber (SI units)
  - noise: gaussian        # noise added to the target; listed before target, which picks its own default
  - target: random         # what to design for (target: and, for the paper's patterns, their rod.eta)
  - loads: gravity         # what acts on the rod (effects:)
  - surrogate: poly        # poly | mlp: the model of kappa0(s)
  - optimizer: gauss_newton  # gauss_newton | lbfgs | adam | paper
  - solver: rk4            # forward solver (solver.n_nodes is the design grid N)
  - scene: null            # old command lines: scene=NAME is target=NAME
  - override hydra/help: train

seed: 0            # seeds the measurement noise, the MLP's initial weights and (through target.seed) the random target
method: learn      # learn: the design loop | theory | direct: that baseline alone, scored and written alike
init: direct       # theory | direct | zero: the baseline kappa0 the surrogate is first regressed onto
gradient: adjoint  # adjoint | autograd | odeint_adjoint | finite_difference: d positions / d kappa0
max_iter: 100      # optimiser iterations (every continuation level's included)
strict_method: false  # true: return the optimiser's own design or fail (exit 2), never a baseline that scores better
continuation:      # walk from a problem the optimiser can solve to the one asked (docs/design.md §8)
  stages: auto     # auto: 9 levels from init=zero|random, none from a baseline | N: N levels below the full problem | 0: off
  stage_iter: null # iterations per level below the full problem; null: max_iter // (2 (stages + 1))
  shape: true      # walk the shape with the load; false: ramp the load alone
branch: target     # target: follow the equilibrium nearest the target | loading: the one loading reaches
placement: auto    # auto | fixed | project: measured points at the target's s, or each at its foot on the rod
robust: false      # true: minimise the expected loss over eta (1 +- rod.eta_uncertainty) (docs/design.md §7)
arc_length: known  # known | chord | chord-known-length: the s assigned to measured points (targets.measure)
stopping:
  loss_threshold: 0.0  # stop once the MSE loss is at or below this
  rel_tol: 1.0e-9      # stop once the best loss improves by less than this fraction (optimizer.patience iterations)
  discrepancy: 1.0     # stop once RMS residual per coordinate <= discrepancy * sigma (known sigma); null: off

device: cpu        # cpu | cuda
dtype: float64     # float64 | float32
threads: 1         # torch intra-op threads: the tensors are small, and more threads only contend
overwrite: false   # true: reuse a run directory that holds a previous run's outputs (they are deleted first)
export: []         # [dxf, svg, pyelastica, stl]: natural_shape.dxf / .svg (mm), rod_pyelastica.npz + build_rod.py
                   # (SI, docs/pyelastica.md), natural_shape.stl (a printable tube, mm) and tolerance.md / .json in
                   # the run dir; []: none. In space: [stl, dxf] (dxf a 3D polyline)
export_radius: null  # the STL tube's radius in the user's units; null: rod.si.radius (metres)

figures: true      # false: no PNG figures (metrics.json and the CSV tables only: many targets cost less)

tensorboard:
  enabled: true
  every: 10        # shape figures every k iterations

hydra:
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/train-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:job.num}
  callbacks:
    run_dir_guard:   # refuse a run (or sweep) directory that already holds a run's outputs, unless overwrite=true
      _target_: common.RunDirGuard
    sweep_summary:   # after a multirun: summary.csv and summary.md over its jobs, in the sweep directory
      _target_: common.SweepSummary
