# python scripts/simulate.py --help (Hydra's own options: --hydra-help)
app_name: simulate
header: |-
  rodnet simulate: solve the equilibrium of one clamped-free rod, in the plane or in space, with a given rest
  shape (kappa0(s), or kappa1, kappa2, tau) under its loads, judge its stability, and write rod.csv (s, the rest
  shape, x, y, z, the frame d1, d2, d3, the internal force n and moment m; theta, M, V, T in the plane), rod.png
  and simulate.json (dim, model, converged, stable, reached_by_loading, min_eigenvalue, tip, ...) into its own
  directory (outputs/simulate/DATE_TIME/). Exit status: 0 converged, 1 bad config or not converged.
footer: |-
  Print the composed config with --cfg job; Hydra's options: --hydra-help.
template: |-
  ${hydra.help.header}

  Usage: python scripts/simulate.py [GROUP=OPTION ...] [KEY=VALUE ...]

  Groups (GROUP=OPTION; the default first):
    rod             default (rod.eta=10, rod.length=1), rubber (a 1 m rubber rod in SI units: eta*L^3 ~ 1e4)
    loads           gravity, tip_force (a dead tip load too), tip_follower (a tendon along the tip tangent too)
    solver          rk4 (solver.n_nodes is the grid N), dopri5

  Keys (KEY=VALUE): natural.kind=constant|poly|csv, natural.value (kappa0 or [kappa1,kappa2,tau]),
    natural.coeffs (kappa0's or [[kappa1's],[kappa2's],[tau's]]), natural.path (s,kappa0 or s,kappa1,kappa2,tau),
    rod.eta, rod.length, rod.theta0, rod.gravity, rod.clamp_frame, rod.b2, rod.poisson, rod.twist_ratio,
    effects.1.fx, .fy, .fz (with loads=tip_force), device, dtype, overwrite=true.

  Examples:
    python scripts/simulate.py rod.eta=15 natural.kind=poly 'natural.coeffs=[0,6]'
    python scripts/simulate.py rod=rubber solver.n_nodes=1001                 # a very soft rod
    python scripts/simulate.py loads=tip_force solver=dopri5 natural.value=2
    python scripts/simulate.py 'natural.value=[2,0.5,0.3]' rod.b2=0.5 loads=tip_force effects.1.fz=0.2

  ${hydra.help.footer}
