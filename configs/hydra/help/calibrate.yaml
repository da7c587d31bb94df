# python scripts/calibrate.py --help (Hydra's own options: --hydra-help)
app_name: calibrate
header: |-
  rodnet calibrate: estimate the material group eta = rho*A*g/(E*I) (and, when not known, the rod length and the
  clamp angle) from points or a photo of a rod of known natural shape hanging under its own weight, by least
  squares through the forward model, with a standard error and a 95 % interval. Each run writes metrics.json,
  calibration.csv, fitted_rod.csv, calibration.png and TensorBoard logs into its own directory
  (outputs/calibrate/DATE_TIME/); a directory that already holds a run is refused unless overwrite=true. Exit
  status: 0 converged, 1 bad config or a refused run directory (one error line), 2 not converged (outputs
  written), 130 interrupted.
footer: |-
  Print the composed config with --cfg job; Hydra's options: --hydra-help. docs/calibration.md has the method.
template: |-
  ${hydra.help.header}

  Usage: python scripts/calibrate.py target.path=FILE [KEY=VALUE ...]

  Keys (KEY=VALUE): target.path (points file or image), target.kind=auto|file|image, target.units=physical|unit,
    target.scale (m per file unit), target.px_to_m (image), natural.path (CSV s,kappa0; default straight),
    rod.length (null: estimated), rod.theta0 (null: estimated), rod.eta_guess, rod.eta_bounds=[lo,hi],
    rod.si={density:..,radius:..} (report E), fit.origin, fit.placement=auto|fixed|project, solver.n_nodes,
    overwrite=true (reuse a run directory that holds a run).
  Groups: target=file | target=image (train.py's loader presets), solver=rk4|dopri5.

  Examples:
    python scripts/calibrate.py target.path=sag.csv rod.length=0.5
    python scripts/calibrate.py target.path=rod.jpg target.px_to_m=2.5e-4 'rod.si={density:1100,radius:0.002}'
    python scripts/calibrate.py target.path=sag.csv natural.path=kappa0.csv rod.theta0=null

  ${hydra.help.footer}
