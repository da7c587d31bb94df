# python scripts/simulate.py --help (Hydra's own options: --hydra-help)
app_name: simulate
header: |-
  rodnet simulate: solve the equilibrium of one clamped-free planar rod with a given natural curvature
  kappa0(s) under its loads, and write rod.csv (s, kappa0, theta, M, V, T, x, y), rod.png and simulate.json
  into its own directory (outputs/simulate/DATE_TIME/). Exit status: 0 converged, 1 bad config or not converged.
footer: |-
  Print the composed config with --cfg job; Hydra's options: --hydra-help.
template: |-
  ${hydra.help.header}

  Usage: python scripts/simulate.py [GROUP=OPTION ...] [KEY=VALUE ...]

  Groups (GROUP=OPTION; the default first):
    rod             default (rod.eta=10, rod.length=1), rubber (a 1 m rubber rod in SI units: eta*L^3 ~ 1e4)
    loads           gravity, tip_force (a dead tip load too), tip_follower (a tendon along the tip tangent too)
    solver          rk4 (solver.n_nodes is the grid N), dopri5

  Keys (KEY=VALUE): natural.kind=constant|poly|csv, natural.value, natural.coeffs, natural.path, rod.eta,
    rod.length, rod.theta0, effects.1.fy (with loads=tip_force), device, dtype, overwrite=true.

  Examples:
    python scripts/simulate.py rod.eta=15 natural.kind=poly 'natural.coeffs=[0,6]'
    python scripts/simulate.py rod=rubber solver.n_nodes=1001                 # a very soft rod
    python scripts/simulate.py loads=tip_force solver=dopri5 natural.value=2

  ${hydra.help.footer}
