"""Forward-solve timing: python benchmarks/bench_forward.py [--eta 10] [--repeats 3]

The question: What does one forward solve cost, cold and warm, and what does batching buy?
The answer's page: docs/results/forward.md;
its tables are what this script prints (rerun it, paste them there).

Times cold solves (continuation from the natural shape) and warm solves (Newton from a nearby solution,
as in a design loop) for B rods at once, rk4 at N = 101 and dopri5 at rtol 1e-8.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

import rodnet

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_time


def batch_kappa(b: int, n: int, seed: int = 0) -> torch.Tensor:
    """B smooth random natural curvatures (cubic polynomials in s, |kappa0| of a few 1/m)."""
    g = torch.Generator().manual_seed(seed)
    c = torch.rand(b, 4, generator=g) * 8 - 4
    s = torch.linspace(0, 1, n)
    return sum(c[:, k:k + 1] * s**k for k in range(4))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--eta", type=float, default=10.0)
    ap.add_argument("--n-nodes", type=int, default=101)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 32, 1024])
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (small tensors: 1 is fastest)")
    args = ap.parse_args()
    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, eta = {args.eta}, N = {args.n_nodes}")
    print(f"{'method':<14} {'B':>5} {'cold/solve':>12} {'cold/rod':>10} {'warm/solve':>12} {'warm/rod':>10} "
          f"{'converged':>10}")
    rows = []
    methods = [("rk4", rodnet.SolverOptions()),
               ("dopri5 1e-8", rodnet.SolverOptions(method="dopri5", rtol=1e-8, atol=1e-10))]
    for label, opts in methods:
        for b in args.batches:
            kappa = batch_kappa(b, args.n_nodes)
            scene = rodnet.Scene(eta=args.eta)
            solve = lambda k=kappa: rodnet.solve(k, scene, options=opts)  # noqa: E731
            solve()  # warm-up
            cold, sol = best_time(solve, args.repeats)
            nudged = kappa * 1.01  # a design step: small change, warm start
            warm, wsol = best_time(lambda: rodnet.solve(nudged, scene, options=opts, init=sol), args.repeats)
            conv = int(sol.converged.sum()) + int(wsol.converged.sum())
            rows.append((label, b, cold, warm))
            print(f"{label:<14} {b:>5} {cold * 1e3:>10.1f}ms {cold / b * 1e3:>8.2f}ms {warm * 1e3:>10.1f}ms "
                  f"{warm / b * 1e3:>8.2f}ms {conv:>5}/{2 * b}")
    for label in dict.fromkeys(r[0] for r in rows):
        by_b = {r[1]: r for r in rows if r[0] == label}
        if 1 in by_b and 1024 in by_b:
            print(f"{label}: B=1024 costs {by_b[1024][2] / by_b[1][2]:.1f}x B=1 (cold), "
                  f"{by_b[1024][3] / by_b[1][3]:.1f}x (warm)")


if __name__ == "__main__":
    main()
