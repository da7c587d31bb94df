# Accuracy vs time: python scripts/benchmark.py [quick=true] [axes=[solver,gradient]] [out_dir=...]
# One fixed seeded suite; every axis writes rows (axis, setting, time_s, error, error_kind) into one table.
defaults:
  - _self_

quick: false         # true: the quick_overrides below replace the matching keys (<= 5 min on 2 cores)
out_dir: null        # null: the run directory (hydra.run.dir below); a path writes there instead
threads: 1           # torch intra-op threads (small tensors: 1 is fastest)
repeats: 3           # timings are the best of this many runs
axes: [solver, gradient, optimizer, surrogate, batch, engine]

suite:               # the targets: the paper's generator (random), measured at known arc length
  seeds: [0, 1]
  eta: 10.0
  sigma: 0.001
  patterns: [circle, spiral, cross, letter_a]  # designed by the optimiser axis too (sigma above, eta above)

solver:
  eta: 10.0
  rk4_nodes: [25, 50, 101, 201, 401]
  dopri5_rtol: [1.0e-4, 1.0e-6, 1.0e-8, 1.0e-10]
  dopri5_nodes: 101
  reference_nodes: 801   # dopri5 at rtol 1e-12 on this grid is the fine-grid reference
  n_query: 101

gradient:
  eta: 10.0
  n_nodes: 101
  n_params: 8          # the loss is differentiated w.r.t. P Legendre coefficients of kappa0 (grid independent)
  methods: [adjoint, autograd, odeint_adjoint, finite_difference]
  reference_nodes: 801 # reference: central differences (eps 1e-5) with dopri5 rtol 1e-12 on this grid

optimizer:
  names: [paper, adam, lbfgs, gauss_newton]
  max_iter: {paper: 300, adam: 300, lbfgs: 60, gauss_newton: 50}
  n_nodes: 201
  init: theory         # the paper's init for the optimiser comparison (the fast rows use rodnet's direct init)
  fast: true           # also the cheapest Gauss-Newton settings (N = 51, degree 10) and rodnet's defaults, alone and batched

surrogate:
  poly_degrees: [6, 8, 10, 14, 17, 20]
  mlp: [{width: 8, depth: 1}, {width: 8, depth: 2}]
  optimizer: gauss_newton
  max_iter: 50

engine:              # design time / one cold forward solve (B = 1, eta = 10, N = 201), measured in the same run
  sigma: 0.002
  photo_pixels: 600    # the camera-like target: letter_l, 190 points, this many pixels across
  photo_sigma_px: 0.5
  grid_seeds: 10       # the paper grid: 3 eta x 5 sigma x this many seeds
  many: 1000           # random targets in one call

batch:
  sizes: [1, 4, 16, 64, 256, 1024]
  eta: 10.0
  n_nodes: 101

quick_overrides:
  repeats: 1
  suite: {seeds: [0], patterns: []}
  solver: {dopri5_rtol: [1.0e-4, 1.0e-6, 1.0e-8, 1.0e-10], reference_nodes: 401}
  gradient: {reference_nodes: 401}
  optimizer: {max_iter: {paper: 150, adam: 150, lbfgs: 40, gauss_newton: 30}}
  surrogate: {poly_degrees: [6, 10, 14, 20], mlp: [{width: 8, depth: 1}]}
  batch: {sizes: [1, 16, 256, 1024]}
  engine: {grid_seeds: 2, many: 200}

hydra:
  run:
    dir: outputs/benchmark/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
