"""How long one target's theta fit takes, and how good it is: `rodnet.targets.curvefit.fit_target`.

The question: How long does one target's theta fit take, and how close to the clean curve does it land?
The answer's page: docs/results/cost.md (the fit's share of a design's set-up);
its tables are what this script prints (rerun it, paste them there).

    .venv/bin/python benchmarks/bench_fit.py              # times and quality of the fit in the working tree
    .venv/bin/python benchmarks/bench_fit.py --old REV    # the same, side by side with the fits at git revision REV
    .venv/bin/python benchmarks/bench_fit.py --quick      # times only

Times (one thread, best of a few runs, the target's fit cache cleared before each) for exact-s targets (the paper
protocol) and chord-length targets (a traced photo, the paper's chord protocol), from 101 to 10 000 points, also
as a multiple of one cold forward solve (B = 1, eta = 10, N = 201). Quality:
- the paper protocol (random targets seeds 0-9, sigma 0.001 / 0.002 / 0.005 known, exact s): the fit's mean
  distance to the clean curve / sigma over 5 noise draws (150 fits), and on the first 3 draws, for eta 1 / 5 /
  10 / 15, the direct baseline's e / (1.2533 sigma) and e_clean / sigma (`rodnet.baselines.evaluate_e` of
  `direct_kappa0`), mean and median (a few designs land on another equilibrium, docs/physics.md §3.5, and
  dominate the means, so e_clean is also given without them);
- the smoothing rules on the same 150 targets (fit distance only);
- the chord protocol (seeds 0-4 x sigma 0.0005-0.003, nothing known): sigma_hat / sigma, the length error and
  the fit's distance to the true curve / sigma.
With --old the old exact-s fit is the revision's `fit_theta_auto`, its chord fit its `fit_curve`.
"""

# ruff: noqa: E402 (the BLAS thread setting below must precede the numpy and torch imports)
from __future__ import annotations

import os

# one BLAS thread, set before numpy loads: small lstsq and eigh calls slow down several-fold when BLAS threads
# contend for the cores
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import importlib
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

import rodnet
from rodnet.baselines import direct_kappa0, evaluate_e
from rodnet.targets import from_points, make_target, measure
from rodnet.targets.curvefit import fit_curve, fit_target
from rodnet.targets.geometry import distance_to_polyline
from rodnet.targets.synthetic import camera_points, chord_protocol

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_time

ROOT = Path(__file__).resolve().parents[1]
ETAS = (1.0, 5.0, 10.0, 15.0)
SIGMAS = (0.001, 0.002, 0.005)


def load_old(rev: str):
    """rodnet/targets/{fit,curvefit,geometry}.py at git revision `rev`, imported as a package of their own."""
    pkg = Path(tempfile.mkdtemp()) / "old_targets"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for name in ("fit", "curvefit", "geometry"):
        text = subprocess.run(["git", "show", f"{rev}:rodnet/targets/{name}.py"], cwd=ROOT, check=True,
                              capture_output=True, text=True).stdout
        (pkg / f"{name}.py").write_text(text)
    sys.path.insert(0, str(pkg.parent))
    return importlib.import_module("old_targets.fit"), importlib.import_module("old_targets.curvefit")


def new_fit(target):
    target.meta.pop("curve_fit", None)
    return fit_target(target)


def old_fitter(old):
    fit_mod, curve_mod = old

    def fit(target):
        if target.needs_placement:
            return curve_mod.fit_curve(target.points, s=target.s,
                                       length=target.length if target.length_known else None,
                                       theta0=target.theta0 if target.theta0_known else None,
                                       sigma=target.sigma if target.sigma else None)
        return fit_mod.fit_theta_auto(target.points, target.s, target.length, target.theta0, target.sigma)
    return fit


def best_ms(fn, repeats: int) -> float:
    """Best of `repeats` timed calls after one untimed call, in milliseconds."""
    return 1e3 * best_time(fn, repeats, warmup=True)[0]


def timing_targets():
    def chord(n):
        return from_points(measure(make_target("random", seed=1, n_points=n), sigma=0.002, seed=0,
                                   arc_length="chord").points)

    def exact(n, seed=1):
        return measure(make_target("random", seed=seed, n_points=n), sigma=0.002, seed=0)

    return [("exact s, 101 (default target)", exact(101, seed=0), 20),
            ("exact s, 1000", exact(1000), 5), ("exact s, 10000", exact(10000), 2),
            ("chord, 101 (chord protocol)", chord_protocol(seed=0, sigma=0.002), 10),
            ("chord, 190 (camera letter_l)", camera_points("letter_l", n_points=190, sigma_px=1.0, seed=3), 10),
            ("chord, 1000", chord(1000), 3), ("chord, 10000", chord(10000), 1)]


def print_times(fitters):
    zeros = torch.zeros(1, 201, dtype=torch.float64)
    cold = best_ms(lambda: rodnet.solve(zeros, rodnet.Scene(eta=10.0)), 10)
    print(f"one cold forward solve (B = 1, eta = 10, N = 201): {cold:.1f} ms\n")
    print(f"{'target':32}" + "".join(f"{name + ' ms':>12}{'/solve':>8}" for name in fitters))
    for label, target, repeats in timing_targets():
        row = f"{label:32}"
        for fit in fitters.values():
            try:
                ms = best_ms(lambda: fit(target), repeats)  # noqa: B023
                row += f"{ms:12.1f}{ms / cold:8.2f}"
            except Exception as err:  # the old fits fail on some inputs: say so and go on
                row += f"{'failed':>12}{'':8}  ({type(err).__name__})"
        print(row)


def paper_protocol(draws: int = 5):
    for seed in range(10):
        clean = make_target("random", seed=seed)
        dense = make_target("random", seed=seed, n_points=4001).points
        for sigma in SIGMAS:
            for draw in range(draws):
                yield measure(clean, sigma=sigma, seed=seed + 1000 * draw), dense, sigma, draw


def fit_distance(fit, dense, scale=1.0) -> float:
    return float(distance_to_polyline(fit.positions(np.linspace(0.0, fit.length, 4001)) / scale, dense).mean())


def stats(values) -> str:
    v = np.asarray(values)
    return f"mean {v.mean():7.3f}  median {np.median(v):6.3f}"


def print_quality(fitters):
    print("\nPaper protocol, exact s, sigma known (150 fits; e on 90 of them x 4 eta):")
    for name, fit in fitters.items():
        dist, e, e_clean = [], [], []
        for target, dense, sigma, draw in paper_protocol():
            f = fit(target)
            dist.append(fit_distance(f, dense) / sigma)
            for eta in ETAS if draw < 3 else ():
                ev = evaluate_e(direct_kappa0(f, eta, 101), target, eta)
                e.append(ev.e / (sigma * math.sqrt(math.pi / 2)))
                e_clean.append(ev.e_clean / sigma)
        e, e_clean = np.array(e), np.array(e_clean)
        kept = e <= 2.0  # the designs that stay on the target's equilibrium branch
        print(f"  {name:5} fit to clean curve / sigma: {stats(dist)}")
        print(f"  {'':5} direct e / floor:            {stats(e)}   (> 2x floor: {int(np.sum(~kept))})")
        print(f"  {'':5} direct e_clean / sigma:      {stats(e_clean)}")
        print(f"  {'':5}   the same, e <= 2x floor:   {stats(e_clean[kept])}")

    print("\nSmoothing rules, same targets, fit to clean curve / sigma (placement fixed):")
    for rule in ("ubre", "discrepancy", "gcv"):
        dist = []
        for target, dense, sigma, _ in paper_protocol():
            f = fit_curve(target.points, target.s, target.length, target.theta0,
                          None if rule == "gcv" else sigma, placement="fixed", rule=rule)
            dist.append(fit_distance(f, dense) / sigma)
        label = rule + (" (default)" if rule == "ubre" else " (sigma not used)" if rule == "gcv" else "")
        print(f"  {label:20} {stats(dist)}")

    print("\nChord protocol (seeds 0-4 x sigma 0.0005 / 0.001 / 0.002 / 0.003; length, sigma, clamp unknown):")
    for name, fit in fitters.items():
        ratio, length_err, dist = [], [], []
        for seed in range(5):
            for sigma in (0.0005, 0.001, 0.002, 0.003):
                target = chord_protocol(seed=seed, sigma=sigma)
                truth = target.meta["truth"]
                f = fit(target)
                ratio.append(f.sigma / truth["sigma"])
                length_err.append(abs(f.length / truth["length"] - 1.0))
                dist.append(fit_distance(f, truth["clean_dense"]) / truth["sigma"])
        print(f"  {name:5} sigma_hat / sigma in [{min(ratio):.3f}, {max(ratio):.3f}], |L / L_true - 1| <= "
              f"{max(length_err):.2e}, fit to true curve / sigma: {stats(dist)}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old", metavar="REV", help="also run the fits at this git revision")
    parser.add_argument("--quick", action="store_true", help="times only")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    fitters = {"new": new_fit}
    if args.old:
        fitters = {"old": old_fitter(load_old(args.old)), **fitters}
    print_times(fitters)
    if not args.quick:
        print_quality(fitters)
    return 0


if __name__ == "__main__":
    sys.exit(main())
