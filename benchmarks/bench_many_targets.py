"""What a batched design costs per target, in cold solves: python benchmarks/bench_many_targets.py [--n 1 150 1000]

The question: How many cold forward solves does one `rodnet.design` call cost per target, at 1, 150 and 1000
targets (and 10 000 with --n 10000), with the defaults and lean, and how much of it is the per-target set-up?
The answer's page: docs/results/cost.md ("Many targets in one call"); its table is what this script prints.

The unit: one cold forward solve (B = 1, eta = 10, N = 201, kappa0 = 0, `rodnet.solve`), best of 5, timed in the
same run, before every timed call of a row (the row's unit is the best of those: the machine's speed drifts
within a run). The targets: n = 150 is the paper's grid (eta in {5, 10, 15} x sigma in {0.0005 ... 0.003} x seeds
0..9; its 50 measurements are fitted once each, across eta); every other n is the random targets
`measure(make_target("random", seed=1000 + k), sigma=0.001, seed=k)`, k = 0..n-1, at eta = 10, each fitted
afresh (new targets for every timed call, so no fit is reused from an earlier call, made before the clock
starts: making the synthetic targets, about 1 ms a target, is not the design's cost). "defaults" is
`rodnet.design(targets, eta)`; "lean" adds baselines=False, verify=False. "set-up" is the set-up alone, as the
default design runs it (`rodnet.inverse.setup.prefit`, batched over the targets: the fits, the theory and
direct baselines, the first shapes; then `prepare` per target), timed on fresh targets too; its share is of
the defaults' time. "iterations (longest)" and "converged" are those of the defaults' designs: the
optimiser's iterations summed over the targets (the longest target's), and how many converged.
One thread (torch and BLAS); the best of --repeats (3) timed calls per cell up to 1000 targets, as the unit is
the best of 5 (on a shared machine other jobs only ever add time), one call above 1000.
"""

# ruff: noqa: E402 (the BLAS thread setting below must precede the numpy and torch imports)
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import platform
import sys
import time
from pathlib import Path

import torch

import rodnet
from rodnet.inverse.setup import prefit, prepare
from rodnet.targets import make_target, measure

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_time  # noqa: E402

GRID = 150  # the paper's grid


def targets(n: int) -> tuple[list, list[float]]:
    """(targets, etas): the paper grid for n = 150, else n random targets at eta = 10; new objects each call."""
    if n == GRID:
        ts, etas = [], []
        for eta in (5.0, 10.0, 15.0):
            for sig in (0.0005, 0.001, 0.0015, 0.002, 0.003):
                for seed in range(10):
                    ts.append(measure(make_target("random", seed=seed), sigma=sig, seed=seed))
                    etas.append(eta)
        return ts, etas
    return [measure(make_target("random", seed=1000 + k), sigma=0.001, seed=k) for k in range(n)], [10.0] * n


def cold_solve() -> float:
    """The unit: the best of 5 cold solves (B = 1, eta = 10, N = 201, kappa0 = 0)."""
    return best_time(lambda: rodnet.solve(torch.zeros(1, 201), rodnet.Scene(eta=10.0)), 5)[0]


def timed(fn, n: int, repeats: int, units: list) -> tuple[float, object]:
    """The best time of `repeats` calls of fn(targets, etas), each on fresh targets made before its clock
    starts (making the synthetic targets is not the design's cost), and the last call's result. Before each
    call the unit is timed again into `units`, so that a row is compared with the machine as it was then."""
    best, out = float("inf"), None
    for _ in range(repeats):
        ts, etas = targets(n)
        units.append(cold_solve())
        t, out = best_time(lambda: fn(ts, etas), 1)
        best = min(best, t)
    return best, out


def setup(ts, etas) -> None:
    """The set-up of the default design, alone: `prefit` and `prepare` with design()'s defaults and its shared
    cache."""
    cache = {}
    prefit(ts, etas, "direct", True, "target", 11, 201, cache)
    for t, eta in zip(ts, etas):
        prepare(t, eta, "direct", "auto", None, True, 11, 201, 1.0, "target", lambda m: None, cache=cache)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1, GRID, 1000], help="target counts (150: the paper grid)")
    ap.add_argument("--repeats", type=int, default=3,
                    help="timed calls per cell up to 1000 targets, the best kept (1 above 1000)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cold_solve()
    rodnet.design(targets(1)[0], 10.0)  # warm-up: first-call costs of torch and the caches
    print(f"bench_many_targets: torch {torch.__version__}, {torch.get_num_threads()} thread(s), "
          f"{platform.processor() or platform.machine()}\n")
    print("| targets | one cold solve: ms | defaults: s | cold solves per target | lean: s | cold solves per target | "
          "set-up alone: ms per target | set-up share of defaults | iterations (longest) | converged |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for n in args.n:
        reps = args.repeats if n <= 1000 else 1
        units: list = []
        t_def, res = timed(rodnet.design, n, reps, units)
        t_lean = timed(lambda ts, etas: rodnet.design(ts, etas, baselines=False, verify=False), n, reps, units)[0]
        t_set = timed(setup, n, reps, units)[0]
        unit = min(units)
        label = f"{n} (paper grid)" if n == GRID else str(n)
        its = [r.iterations for r in res]
        print(f"| {label} | {1e3 * unit:.1f} | {t_def:.2f} | {t_def / n / unit:.3f} | {t_lean:.2f} | "
              f"{t_lean / n / unit:.3f} | {1e3 * t_set / n:.1f} | {t_set / t_def:.0%} | {sum(its)} ({max(its)}) | "
              f"{sum(r.converged for r in res)}/{n} |", flush=True)


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"\n({time.perf_counter() - t0:.0f} s in all)")
