"""Design in space, what it costs and how close it gets: python benchmarks/design_space.py [--many 10,100,1000]
[--targets 5] [--no-write]

Three questions, one table each, on the page docs/results/design_space.md that this script writes (--no-write:
print only):
1. What does a design in space cost against a planar design of the same points? The planar random targets
   (the paper's protocol, sigma 0.002 on both coordinates, exact s) designed by the planar model, and the same
   points given as (x, y, 0) to the spatial model, each in its own call (Levenberg-Marquardt from the direct
   baseline, its defaults).
2. How do many targets in one call scale? B random3d targets (sigma 0.002, exact s, sigma given) in one
   `rodnet.design` call, its wall time per target against one cold spatial forward solve of one rod (the goal:
   <= 0.5 cold solves a target).
3. The noise study of the plane, in space: random3d targets at sigma 0.001-0.003 on every coordinate, with exact
   s and sigma given, and as a scanner gives them (chord-length positions, the length and sigma unknown); the
   median e over its floor (1.596 sigma index-matched with exact s, 1.2533 sigma nearest with chord positions,
   docs/physics.md §6.2), the median truth (the clean points' mean distance to the design's curve) over sigma,
   and how many converged.
Timing: wall clock of one call on the project's 2-core CPU, one BLAS and one torch thread, after one untimed
warm-up design; the load average is printed with the tables.
"""

# ruff: noqa: E402 (the BLAS thread setting below must precede the numpy and torch imports)
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

import rodnet
from rodnet.targets import Target, make_target, measure
from rodnet.user_design import FLOOR_PLANE, floor_factor

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_time, fmt, markdown_table

PAGE = Path(__file__).resolve().parent.parent / "docs" / "results" / "design_space.md"
ETA, SIGMA = 10.0, 0.002


def lifted(t: Target) -> Target:
    """The planar target's points as (x, y, 0), its clamp tangent in the plane: the same data for the spatial
    model."""
    tangent = (math.cos(t.theta0), math.sin(t.theta0), 0.0)
    return Target(points=np.column_stack((t.points, np.zeros(t.n))), s=t.s, length=t.length, sigma=t.sigma,
                  clean=np.column_stack((t.clean, np.zeros(t.n))), clamp_tangent=tangent, name=t.name + " (space)")


def space_vs_plane(n_targets: int) -> list[list]:
    rows = []
    for k in range(n_targets):
        flat = measure(make_target("random", seed=k), sigma=SIGMA, seed=k)
        out = []
        for t in (flat, lifted(flat)):
            wall, r = best_time(lambda t=t: rodnet.design(t, ETA), 1)
            out.append((wall, r))
        (tp, rp), (ts, rs) = out
        # the noise is planar (none on z), so both designs are read against the plane's floor
        rows.append([k, fmt(tp, ".2f"), fmt(ts, ".2f"), fmt(ts / tp, ".1f"), fmt(rp.e / (FLOOR_PLANE * SIGMA), ".3f"),
                     fmt(rs.e / (FLOOR_PLANE * SIGMA), ".3f"), fmt(abs(rs.e - rp.e) / rp.e, ".1e"), rp.iterations,
                     rs.iterations, f"{rp.converged}/{rs.converged}"])
    return rows


def cold_solve_time() -> float:
    """One cold spatial forward solve of one rod (a random3d target's direct design), best of 3."""
    t = measure(make_target("random3d", seed=0), sigma=SIGMA, seed=0)
    r = rodnet.design(t, ETA, max_iter=0, verify=False, baselines=False)
    scene = rodnet.Scene(eta=ETA, clamp_frame=r.clamp_frame, b2=r.b2, twist_ratio=r.twist_ratio)
    options = rodnet.SolverOptions(model="spatial")
    wall, _ = best_time(lambda: rodnet.solve(r.kappa0[None], scene, options=options), 3)
    return wall


def many(sizes: list[int], verified: int) -> list[list]:
    """Lean calls (verify=False: the verdicts' loading path in space costs about 3 s a rod, and is batched only
    as far as its energy minimisations are) at every size, and one call with the defaults at `verified`."""
    cold = cold_solve_time()
    rows = []
    for b, verify in [(verified, True)] + [(b, False) for b in sizes]:
        targets = [measure(make_target("random3d", seed=k), sigma=SIGMA, seed=k) for k in range(b)]
        t0 = time.perf_counter()
        out = rodnet.design(targets, ETA, verify=verify)
        wall = time.perf_counter() - t0
        conv = sum(r.converged for r in out)
        ratio = [r.e / (floor_factor(3, r.placement) * SIGMA) for r in out if math.isfinite(r.e)]
        rows.append([b, "defaults" if verify else "verify=False", fmt(wall, ".1f"), fmt(wall / b, ".3f"),
                     fmt(cold, ".3f"), fmt(wall / b / cold, ".2f"), f"{conv}/{b}",
                     fmt(statistics.median(ratio), ".3f")])
        print(rows[-1], flush=True)
    return rows


def noise(n_targets: int) -> list[list]:
    rows = []
    for sigma in (0.001, 0.002, 0.003):
        for label, known in (("exact s, sigma given", True), ("chord s, length and sigma unknown", False)):
            ratios, truths, conv, walls = [], [], 0, []
            for k in range(n_targets):
                t = measure(make_target("random3d", seed=100 + k), sigma=sigma, seed=k, known_sigma=known,
                            arc_length="known" if known else "chord")
                t0 = time.perf_counter()
                r = rodnet.design(t, ETA)
                walls.append(time.perf_counter() - t0)
                ratios.append(r.e * r.length / (floor_factor(3, r.placement) * sigma))
                truths.append(r.e_clean * r.length / sigma)
                conv += bool(r.converged)
            rows.append([sigma, label, fmt(statistics.median(ratios), ".3f"), fmt(statistics.median(truths), ".3f"),
                         f"{conv}/{n_targets}", fmt(statistics.median(walls), ".1f")])
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--many", default="10,100,1000", help="batch sizes of question 2 (comma-separated)")
    ap.add_argument("--targets", type=int, default=5, help="targets per row of questions 1 and 3")
    ap.add_argument("--verified", type=int, default=10, help="targets of question 2's one call with the defaults")
    ap.add_argument("--only-many", action="store_true", help="question 2 alone (the page is not written)")
    ap.add_argument("--no-write", action="store_true", help="print the tables, leave the page alone")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    rodnet.design(measure(make_target("random3d", seed=0), sigma=SIGMA, seed=0), ETA, max_iter=2)  # warm-up
    if args.only_many:
        print(markdown_table(["targets", "call", "wall s", "s / target", "cold solve s", "cold solves / target",
                              "converged", "median e/floor"], many([int(v) for v in args.many.split(",")],
                                                                    args.verified)))
        return 0
    t1 = markdown_table(["seed", "plane s", "space s", "space / plane", "e/floor plane", "e/floor space",
                         "e: relative difference", "iterations plane", "iterations space", "converged"],
                        space_vs_plane(args.targets))
    print(t1, flush=True)
    t3 = markdown_table(["sigma", "data", "median e/floor", "median truth/sigma", "converged", "median s"],
                        noise(args.targets))
    print(t3, flush=True)
    t2 = markdown_table(["targets", "call", "wall s", "s / target", "cold solve s", "cold solves / target", "converged",
                         "median e/floor"], many([int(v) for v in args.many.split(",")], args.verified))
    print(t2, flush=True)
    load = " ".join(f"{v:.2f}" for v in os.getloadavg())
    page = f"""# Design in space: cost and accuracy

Regenerate: `python benchmarks/design_space.py` (its docstring says what each table asks). Project CPU, 2 cores,
one thread; load average at the end of the run: {load}.

## 1. A design in space against a planar design of the same points

The paper's random targets (sigma {SIGMA} on x and y, exact s, eta {ETA:g}), designed by the planar model and,
as (x, y, 0), by the spatial model, each alone with `rodnet.design`'s defaults (baselines and verification on).
The noise has no z part, so both are read against the plane's floor 1.2533 sigma. The spatial model solves three
curvatures and a frame per node instead of one angle; its fit and direct inverse are its own.

{t1}

## 2. Many targets in one call

B random3d targets (sigma {SIGMA} on every coordinate, exact s, sigma given) in one `rodnet.design` call,
against one cold spatial forward solve of one rod. The goal was <= 0.5 cold solves a target. The spatial verdicts'
loading path (`verify`, physics.md §10) costs about 3 s a rod, so the large calls are lean (`verify=False`). A
call lasts as long as its slowest rods: a rod whose residual stalls just above the discrepancy level (RMS a hair
over sigma, e/floor about 1.0) runs Levenberg-Marquardt to max_iter (100), about a second an iteration, and
among 100 targets a few do; a rod whose direct design has no converged solve is `failed`.

{t2}

## 3. The noise study, in space

random3d targets (seeds 100-{100 + args.targets - 1}), eta {ETA:g}. e/floor: e over 1.596 sigma (index-matched, exact
s) or 1.2533 sigma (each point at its foot, chord s); truth: the clean points' mean distance to the design's curve,
over sigma.

{t3}
"""
    if not args.no_write:
        PAGE.write_text(page)
        print(f"wrote {PAGE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
