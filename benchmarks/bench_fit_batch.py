"""Batched fits against the per-target reference: python benchmarks/bench_fit_batch.py [--n 200]

The question: how far do the batched fixed-placement fits (`rodnet.targets.curvefit.fit_targets`, what a
design of many targets runs) lie from the same fits computed one target at a time
(`rodnet.targets.fit_reference.fit_fixed_reference`), with the same decomposition of each smoothing problem
(the SVD of F R^-1, "accurate") and with the one the fit used before batching (the eigh of R^-T P R^-1,
"eigh"), and do the designs built on them score alike? The answer's page: docs/results/cost.md ("Batched
fits and the reference").

Targets: `measure(make_target("random", seed=1000 + k), sigma=0.001, seed=k)`, k = 0..n-1, in four variants:
sigma known (the default protocol), sigma unknown, theta0 unknown (sigma known), and clean points (sigma = 0).
Per variant: the relative difference of the fit's residual sum of squares and of its penalised objective
rss + lam c^T P c, the largest difference in theta and theta' on 2001 points (over the rod length), the
direct baseline's largest kappa0 difference, and how many fits took a different number of Gauss-Newton
steps. Then, for the default protocol, `rodnet.design(targets, 10.0)` twice in one run, once with the batched
fits and once with the reference fits cached on the targets: e / sigma and e_clean / sigma over the targets.
"""

# ruff: noqa: E402 (the BLAS thread setting below must precede the numpy and torch imports)
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

import rodnet
from rodnet.baselines import direct_kappa0
from rodnet.targets import make_target, measure
from rodnet.targets.curvefit import cache_fit, fit_targets
from rodnet.targets.fit_reference import fit_fixed_reference

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import markdown_table  # noqa: E402

SIGMA, ETA = 0.001, 10.0
VARIANTS = ("sigma known", "sigma unknown", "theta0 unknown", "clean")


def targets(n: int, variant: str) -> list:
    """n fresh random targets of a variant (new objects, so no fit is cached on them)."""
    out = []
    for k in range(n):
        clean = make_target("random", seed=1000 + k)
        t = measure(clean, sigma=0.0 if variant == "clean" else SIGMA, seed=k,
                    known_sigma=variant != "sigma unknown")
        out.append(replace(t, theta0_known=False) if variant == "theta0 unknown" else t)
    return out


def objective(fit) -> float:
    """rss + lam c^T P c of a fit (P the basis's penalty; a truncated series has lam = 0)."""
    return fit.rss + fit.lam * float(fit.coef @ fit.basis.penalty() @ fit.coef)


def compare(n: int, variant: str, accurate: bool = True) -> list:
    ts = targets(n, variant)
    batched = fit_targets(ts)
    reference = [fit_fixed_reference(t, accurate) for t in targets(n, variant)]
    s = np.linspace(0.0, 1.0, 2001)
    rss = [abs(b.rss - r.rss) / r.rss for b, r in zip(batched, reference)]
    obj = [abs(objective(b) - objective(r)) / objective(r) for b, r in zip(batched, reference)]
    dth = [np.abs(b.theta(s) - r.theta(s)).max() for b, r in zip(batched, reference)]
    dth1 = [np.abs(b.theta(s, 1) - r.theta(s, 1)).max() for b, r in zip(batched, reference)]
    dk = [float((direct_kappa0(b, ETA, 201) - direct_kappa0(r, ETA, 201)).abs().max())
          for b, r in zip(batched, reference)]
    steps = sum(b.iterations != r.iterations for b, r in zip(batched, reference))
    return [variant, "accurate" if accurate else "eigh", f"{np.median(rss):.1e} / {max(rss):.1e}",
            f"{np.median(obj):.1e} / {max(obj):.1e}",
            f"{np.median(dth):.1e} / {max(dth):.1e}", f"{np.median(dth1):.1e} / {max(dth1):.1e}",
            f"{np.median(dk):.1e} / {max(dk):.1e}", f"{steps} of {n}"]


def designs(n: int) -> tuple[list, list]:
    """e / sigma and e_clean / sigma of the default design, with batched and with reference fits; and the
    paired differences (batched minus reference, per target): mean and its standard error."""
    rows, scores = [], {}
    for name in ("batched", "reference, accurate", "reference, eigh"):
        ts = targets(n, "sigma known")
        if name != "batched":
            for t in ts:
                cache_fit(t, fit_fixed_reference(t, accurate=name.endswith("accurate")))
        res = rodnet.design(ts, ETA)
        e = np.array([r.e for r in res]) / SIGMA
        ec = np.array([r.e_clean for r in res]) / SIGMA
        rows.append([name, f"{np.median(e):.4f}", f"{e.mean():.4f}", f"{np.percentile(e, 90):.4f}",
                     f"{np.median(ec):.4f}", f"{ec.mean():.4f}", f"{np.percentile(ec, 90):.4f}",
                     sum(bool(r.converged) for r in res)])
        scores[name] = (e, ec)
    paired = []
    for name in ("reference, accurate", "reference, eigh"):
        de, dec = (scores["batched"][k] - scores[name][k] for k in (0, 1))
        paired.append([f"batched - ({name})", f"{de.mean():+.4f} ± {de.std(ddof=1) / np.sqrt(n):.4f}",
                       f"{dec.mean():+.4f} ± {dec.std(ddof=1) / np.sqrt(n):.4f}",
                       f"{np.mean(dec > 1e-6):.2f} / {np.mean(dec < -1e-6):.2f}"])
    return rows, paired


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="targets per variant")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"bench_fit_batch: {args.n} random targets per variant, sigma = {SIGMA}, eta = {ETA}\n")
    print("Fits (median / max over the targets):\n")
    print(markdown_table(["targets", "reference", "rss: rel. diff", "objective: rel. diff", "theta: max diff",
                          "theta': max diff", "direct kappa0: max diff", "other step count"],
                         [compare(args.n, v) for v in VARIANTS] + [compare(args.n, v, False) for v in VARIANTS]))
    print("\nDesigns (`rodnet.design(targets, 10.0)`, sigma known):\n")
    rows, paired = designs(args.n)
    print(markdown_table(["fits", "e/sigma median", "mean", "90th pct", "e_clean/sigma median", "mean",
                          "90th pct", "converged"], rows))
    print("\nPer target, paired (mean ± standard error over the targets):\n")
    print(markdown_table(["difference", "e/sigma", "e_clean/sigma", "e_clean higher / lower by > 1e-6"], paired))


if __name__ == "__main__":
    main()
