# Calibrate eta = rho*A*g/(E*I) from a rod of known natural shape hanging under gravity:
#   python scripts/calibrate.py target.path=sag.csv                     # points (x y | x y 0 | csv x,y[,s]), metres
#   python scripts/calibrate.py target.path=rod.jpg target.px_to_m=2.5e-4 rod.length=0.5
#   python scripts/calibrate.py target.path=sag.csv natural.path=kappa0.csv rod.theta0=0.0   # a known clamp angle
# train.py's loader presets work too: target=file | target=image (and the old scene=file | scene=image).
defaults:
  - _self_
  - noise: none           # nothing is added to measured data (train.py's target presets name this group)
  - target: null          # null: the target node below; file | image: train.py's presets (configs/target/)
  - solver: rk4           # the forward solver; solver.n_nodes is the grid N on the rod
  - scene: null           # old command lines: scene=file is target=file
  - override hydra/help: calibrate

target:                   # what was measured (rodnet.targets.make_target); keys that a loader does not take are ignored
  kind: auto              # auto: image for .png .jpg .jpeg .tif .tiff .bmp .gif .webp, else file | file | image
  path: ???
  units: physical         # file: physical (coordinates times scale, in metres) | unit (scaled to unit length)
  scale: 1.0              # file: metres per file unit (1000 mm per m: 0.001)
  sigma: null             # the sensor's noise level when known (file units); null: estimated from the residuals
  px_to_m: null           # image: metres per pixel; null leaves the image in unit length (eta then per unit^3);
                          #   auto: from the marker below, which also undoes the camera's tilt (the photo extra)
  marker:                 # image, px_to_m: auto: a printed marker in the rod's plane
    kind: null            #   checkerboard | aruco (DICT_4X4_50)
    size_mm: null         #   a square's side, or the ArUco marker's
    pattern: null         #   the checkerboard's inner corners [columns, rows]
  clamp: null             # image: pixel [row, col] near the clamped end; null: the top-most end
  n_points: 101           # image: points traced along the stroke
  method: flatten         # image: flatten | sauvola | otsu thresholding
  threshold: null
  background_px: null
  denoise_px: 1.0
  smooth_px: 2.5
  min_area_fraction: 0.05
  ends: auto              # image: the free ends, flat (a rod cut square) | round (a pen's cap) | auto (told apart)

natural:
  path: null              # CSV with columns s,kappa0: the rod's known natural curvature (1/m); null: straight

rod:
  length: null            # the rod length in the target's units when known; null: estimated from the points
  theta0: null            # the clamp angle (rad from +x) when known; null (the default): estimated, like train.py
  eta_guess: null         # a start for eta (> 0); null: the direct statics estimate (docs/calibration.md)
  eta_bounds: null        # [low, high], both > 0: keep eta inside
  si: null                # {density, radius | (area, second_moment), g}: also report Young's modulus E (Pa)

fit:
  origin: true            # estimate the clamp position (the first point carries noise too)
  placement: auto         # auto | fixed (the points' own s) | project (each point at its foot on the rod)
  max_iter: 50            # Levenberg-Marquardt iterations

device: cpu
dtype: float64
threads: 1
tensorboard:
  enabled: true
overwrite: false          # true: reuse a run directory that holds a previous run's outputs (they are deleted first)

hydra:
  run:
    dir: outputs/calibrate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/calibrate-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:job.num}
  callbacks:
    run_dir_guard:        # refuse a run (or sweep) directory that already holds a run's outputs, unless overwrite=true
      _target_: common.RunDirGuard
