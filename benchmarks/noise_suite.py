"""The paper's noisy random-target study, with rodnet's default design: python benchmarks/noise_suite.py

The question: How close to the noise floor does the default design get on the paper's random targets?
The answer's page: docs/results/noise.md;
its tables are what this script prints (rerun it, paste them there).

eta in {5, 10, 15} x sigma in {0.0005, 0.001, 0.002, 0.003} x seeds {0, 1, 2}; the paper's generator (theta a
random degree-5 polynomial, coefficients in [-10, 10], S = 1, 101 points). For every case it reports
e / (1.2533 sigma) (1.2533 sigma = sigma sqrt(pi/2) is E[e] of the clean curve itself against points at exact
arc length, docs/physics.md §6), whether it converged, and the paper's released mean for the cell.

Two protocols (docs/physics.md §5), both with the known rod length S = 1:
- "known": the points carry the generator's exact arc lengths s_i (`measure(arc_length="known")`); placement
  fixed. This is what a synthetic benchmark can give, but a real measurement cannot.
- "chord": the points carry the chord length of the noisy polyline (`arc_length="chord-known-length"`), as a
  real measurement would, and the design places each point at its foot on the rod (placement "project").
  Its floor is lower
  (~0.80 sigma, the normal noise only), so the same ratio means a better fit.
The paper used chord-length s *and* took S from it (inflated by the noise); neither protocol here copies that,
because it is that choice which dominates the paper's error.

Options: --protocol known|chord|both, --optimizer gauss_newton|lbfgs|adam, --gradient adjoint|autograd,
--seeds N, --out results.json.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time

import torch

from rodnet import OPTIMIZERS, design
from rodnet.targets import make_target, measure

ETAS = (5.0, 10.0, 15.0)
SIGMAS = (0.0005, 0.001, 0.002, 0.003)
FLOOR = math.sqrt(math.pi / 2)  # 1.2533

# The authors' released results for the random-target study (their Fig. error), as tabulated in the project's
# physics notes (fact 5): mean e_opt of the learning framework per (eta, sigma) cell, over the runs that did not
# fail (n < 10 in some cells). Cells absent from their files have no reference.
PAPER_E_OPT = {
    (5.0, 0.0005): 0.00216, (10.0, 0.0005): 0.00254, (15.0, 0.0005): 0.00146,
    (5.0, 0.001): 0.00307, (10.0, 0.001): 0.00354, (15.0, 0.001): 0.00350,
    (5.0, 0.0015): 0.00476, (10.0, 0.0015): 0.00763, (15.0, 0.0015): 0.00949,
    (5.0, 0.002): 0.00896, (10.0, 0.002): 0.00884, (15.0, 0.002): 0.00788,
    (10.0, 0.003): 0.01395, (15.0, 0.003): 0.01448,
}
ARC = {"known": "known", "chord": "chord-known-length"}


def run_case(eta, sigma, seed, protocol, optimizer, gradient, max_iter):
    target = measure(make_target("random", seed=seed), sigma=sigma, seed=seed, arc_length=ARC[protocol])
    t0 = time.perf_counter()
    res = design(target, eta, optimizer=optimizer, gradient=gradient, max_iter=max_iter, baselines=False)
    ref = PAPER_E_OPT.get((eta, sigma))
    return dict(protocol=protocol, eta=eta, sigma=sigma, seed=seed, e=res.e, ratio=res.e / (FLOOR * sigma),
                e_clean_over_sigma=res.e_clean / sigma, converged=res.converged, stop_reason=res.stop_reason,
                iterations=res.iterations, reached=res.reached,
                paper_e=ref, beats_paper=None if ref is None else res.e <= ref,
                wall_time_s=time.perf_counter() - t0)


def summarise(rows, protocol):
    rows = [r for r in rows if r["protocol"] == protocol]
    ratios = [r["ratio"] for r in rows]
    worse = [r for r in rows if r["beats_paper"] is False]
    return dict(protocol=protocol, cases=len(rows), converged=sum(r["converged"] for r in rows),
                median_ratio=statistics.median(ratios), max_ratio=max(ratios),
                median_e_clean_over_sigma=statistics.median(r["e_clean_over_sigma"] for r in rows),
                worse_than_paper=len(worse), compared_with_paper=sum(r["paper_e"] is not None for r in rows))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--protocol", choices=("known", "chord", "both"), default="both")
    ap.add_argument("--optimizer", choices=sorted(OPTIMIZERS), default="gauss_newton")
    ap.add_argument("--gradient", default="adjoint")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--max-iter", type=int, default=100)
    ap.add_argument("--out", default=None, help="write every case and the summaries to this JSON file")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    torch.set_default_dtype(torch.float64)
    protocols = ("known", "chord") if args.protocol == "both" else (args.protocol,)
    rows = []
    print(f"{'prot':5s} {'eta':>4s} {'sigma':>7s} {'seed':>4s} {'e':>9s} {'e/1.25s':>7s} {'paper':>8s} "
          f"{'conv':>5s} {'stop':>12s} {'it':>3s} {'time':>5s}")
    for protocol in protocols:
        for eta in ETAS:
            for sigma in SIGMAS:
                for seed in range(args.seeds):
                    r = run_case(eta, sigma, seed, protocol, args.optimizer, args.gradient, args.max_iter)
                    rows.append(r)
                    paper = f"{r['paper_e']:.5f}" if r["paper_e"] is not None else "-"
                    print(f"{protocol:5s} {eta:4g} {sigma:7g} {seed:4d} {r['e']:9.3e} {r['ratio']:7.3f} {paper:>8s} "
                          f"{str(r['converged']):>5s} {r['stop_reason']:>12s} {r['iterations']:3d} "
                          f"{r['wall_time_s']:5.1f}", flush=True)
    summaries = [summarise(rows, p) for p in protocols]
    ok = True
    for s in summaries:
        print(f"[{s['protocol']}] {s['converged']}/{s['cases']} converged; median e/(1.2533 sigma) = "
              f"{s['median_ratio']:.3f} (max {s['max_ratio']:.3f}); median e_clean/sigma = "
              f"{s['median_e_clean_over_sigma']:.3f}; worse than the paper's cell mean: {s['worse_than_paper']} of "
              f"{s['compared_with_paper']}")
        ok &= s["converged"] == s["cases"] and s["worse_than_paper"] == 0
    if summaries[0]["protocol"] == "known":
        ok &= summaries[0]["median_ratio"] <= 1.1
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(dict(cases=rows, summaries=summaries), fh, indent=2)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
