# python scripts/train.py --help (Hydra's own options: --hydra-help)
app_name: train
header: |-
  rodnet train: design the natural curvature kappa0(s) of a clamped-free planar rod so that, under its loads
  (gravity by default), it sags into a measured target shape. Each run writes metrics.json, the shapes as CSV,
  figures and TensorBoard logs into its own directory (outputs/train/DATE_TIME/) and prints a summary line.
  Exit status: 0 converged, 1 bad config, 2 not converged (outputs written), 130 interrupted.
footer: |-
  Print the composed config with --cfg job, one group with --cfg job --package target; Hydra's options: --hydra-help.
template: |-
  ${hydra.help.header}

  Usage: python scripts/train.py [GROUP=OPTION ...] [KEY=VALUE ...]     a sweep: -m KEY=A,B,C

  Groups (GROUP=OPTION; the default first):
    target          what to design for: random (the paper's; target.seed follows seed unless set), circle,
                    spiral, cross (the paper's patterns, with their eta), letter_u, letter_c, letter_l, letter_a,
                    file (target.path=points.csv), image (target.path=photo.png); a glob, a folder or a
                    list of files ("target.path=scans/*.txt") designs them all in one batch: results.csv;
                    in space: helix (a hanging coil), random3d (the paper's random protocol in 3D)
    loads           what acts on the rod: gravity, tip_force (a dead tip load too), tip_follower (a tendon too)
    noise           noise added to the target: gaussian (sigma 0.001), pattern (0.002), none,
                    unknown_sigma (0.001, not told to the design: it estimates sigma)
    rod             default (rod.eta=10; any rod.eta > 0)
    surrogate       the model of kappa0(s): poly (Legendre series, degree 14), mlp
    optimizer       gauss_newton (Levenberg-Marquardt), lbfgs, adam, adam_lbfgs (Adam, then L-BFGS), paper (the paper's Algorithm 1)
    solver          the forward solver: rk4 (solver.n_nodes is the grid N), dopri5
    experiment      presets, added with +: +experiment=paper_preset, +experiment=honest_chord
    hydra/launcher  where -m sweeps run: basic (one after another), joblib (in parallel here), slurm

  Keys (KEY=VALUE): seed, method=learn|theory|direct, init=direct|theory|zero, max_iter, rod.eta, rod.length,
    target.shard=i/N (job i of N takes a slice of the files), figures=false, target.clamp=[x,y] (the fixture,
    in the file's units; null: estimated), continuation.stages=N|0, strict_method=true (no baseline returned),
    noise.sigma, effects.1.fy (with loads=tip_force), stopping.discrepancy, device=cpu|cuda,
    dtype=float64|float32, tensorboard.enabled, overwrite=true (reuse a run directory).

  Examples:
    python scripts/train.py target=circle noise.sigma=0.003             # the paper's circle, noisier
    python scripts/train.py target=letter_a rod.eta=8 loads=tip_force   # a letter, with a load at the tip
    python scripts/train.py -m hydra/launcher=joblib seed=0,1,2         # three random targets in parallel;
                                                                        # summary.csv and .md in the sweep dir

  ${hydra.help.footer}
