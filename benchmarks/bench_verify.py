"""verify_design timing, one rod at a time vs batched: python benchmarks/bench_verify.py [--direct] [--repeats 2]

The question: How much faster is the batched stability verdict than one rod at a time, and do they agree?
The answer's page: docs/results/cost.md (the verification's share);
its tables are what this script prints (rerun it, paste them there).

Times `rodnet.verify_design` (second-variation eigenvalue and loading path, docs/physics.md §3.6) on B = 1, 150
and 1000 designed rods at N = 201, called once per rod and once for the whole batch, in the same run and on the
same rods. Both are timed on one thread, best of --repeats; the table also says whether the verdicts agree and
by how much the numbers differ. (tests/test_stability.py checks the batched path against the per-rod reference
code it replaced.)

The rods: B = 1 and 150 are the paper's 150-target grid (eta in {5, 10, 15} x 5 noise levels x 10 seeds, as
benchmarks/reproduce_paper.py draws it), B = 1000 are random targets (seeds 0..999, eta cycling 5, 10, 15, sigma
0.002), all designed by `rodnet.design` with verify=False. --direct designs the same targets' clean curves with
the direct statics inverse instead (no design engine; seconds instead of half a minute of set-up).
"""

from __future__ import annotations

import os

# one BLAS thread, set before numpy loads (as benchmarks/reproduce_paper.py does)
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

import rodnet

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import best_time

ETAS = (5.0, 10.0, 15.0)
SIGMAS = (0.0005, 0.001, 0.0015, 0.002, 0.003)


class Designed:
    """The designed equilibria as verify_design reads them: theta, kappa0 (B, N), converged, residual (B,)."""

    def __init__(self, kappa: torch.Tensor, theta: torch.Tensor, converged=None, residual=None):
        self.kappa0, self.theta = kappa, theta
        self.converged = torch.ones(len(theta), dtype=torch.bool) if converged is None else converged
        self.residual = torch.zeros(len(theta)) if residual is None else residual


def engine_rods(cases: list[tuple[float, float, int]], n: int) -> tuple[Designed, rodnet.Scene]:
    """Design each (eta, sigma, seed) target with rodnet.design, in one batched call."""
    from rodnet.targets import make_target, measure

    targets = [measure(make_target("random", seed=seed), sigma=sig, seed=seed, arc_length="known")
               for _, sig, seed in cases]
    res = rodnet.design(targets, [c[0] for c in cases], n_nodes=n, verify=False)
    kappa = torch.stack([r.kappa0 for r in res]).double()
    theta = torch.cat([r.solution.theta for r in res]).double()
    converged = torch.cat([r.solution.converged for r in res])
    residual = torch.cat([torch.as_tensor(r.solution.residual).reshape(-1) for r in res])
    scene = rodnet.Scene(eta=torch.tensor([c[0] for c in cases]), theta0=theta[:, 0].clone())
    return Designed(kappa, theta, converged, residual), scene


def direct_rods(cases: list[tuple[float, float, int]], n: int) -> tuple[Designed, rodnet.Scene]:
    """The direct statics inverse of each target's clean curve (sigma is ignored), solved from that curve."""
    from rodnet.baselines import direct_inverse
    from rodnet.targets import make_target

    targets = [make_target("random", seed=seed) for _, _, seed in cases]
    kappa = torch.stack([direct_inverse(t, eta, n_nodes=n) for t, (eta, _, _) in zip(targets, cases)])
    scene = rodnet.Scene(eta=torch.tensor([c[0] for c in cases]),
                         theta0=torch.tensor([float(t.theta0) for t in targets]))
    sol = rodnet.solve(kappa, scene)
    return Designed(kappa, sol.theta, sol.converged, sol.residual), scene


def one_at_a_time(sol: Designed, scene: rodnet.Scene) -> dict:
    rows = [batched(Designed(sol.kappa0[i:i + 1], sol.theta[i:i + 1], sol.converged[i:i + 1],
                             sol.residual[i:i + 1]),
                    rodnet.Scene(eta=scene.eta[i:i + 1], theta0=scene.theta0[i:i + 1]))
            for i in range(len(sol.theta))]
    return {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}


def batched(sol: Designed, scene: rodnet.Scene) -> dict:
    v = rodnet.verify_design(None, scene, sol)
    as_array = np.atleast_1d
    return dict(stable=as_array(v["stable"]), reached=as_array(v["reached_by_loading"]),
                lam=as_array(v["min_eigenvalue"]), dist=as_array(v["loading_distance"]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--direct", action="store_true", help="direct-inverse designs instead of rodnet.design")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--n-nodes", type=int, default=201)
    args = ap.parse_args()
    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(1)
    make = direct_rods if args.direct else engine_rods
    grid = [(eta, sig, seed) for eta in ETAS for sig in SIGMAS for seed in range(10)]
    spread = [(ETAS[k % 3], 0.002, k) for k in range(1000)]
    t = time.perf_counter()
    sets = {150: make(grid, args.n_nodes), 1000: make(spread, args.n_nodes)}
    sol150, scene150 = sets[150]
    one = Designed(sol150.kappa0[:1], sol150.theta[:1], sol150.converged[:1], sol150.residual[:1])
    sets[1] = (one, rodnet.Scene(eta=scene150.eta[:1], theta0=scene150.theta0[:1]))
    print(f"designs ({'direct inverse' if args.direct else 'rodnet.design'}, N = {args.n_nodes}): "
          f"{time.perf_counter() - t:.1f} s of set-up, not timed")
    kappa = torch.zeros(1, args.n_nodes)
    cold, _ = best_time(lambda: rodnet.solve(kappa, rodnet.Scene(eta=10.0)), max(args.repeats, 3))
    print(f"one cold forward solve (B = 1, eta = 10, N = {args.n_nodes}): {cold * 1e3:.1f} ms\n")
    print(f"| {'B':>4} | {'one by one':>9} | {'batched':>9} | {'speed-up':>8} | {'batched/rod':>11} | "
          f"{'cold solves':>11} | verdicts | max dlambda | max ddist | unstable | unreached |")
    print("|" + "---|" * 11)
    for b in (1, 150, 1000):
        sol, scene = sets[b]
        batched(sol, scene)  # warm-up
        old_t, old = best_time(lambda: one_at_a_time(sol, scene), args.repeats)
        new_t, new = best_time(lambda: batched(sol, scene), args.repeats)
        same = (old["stable"] == new["stable"]).all() and (old["reached"] == new["reached"]).all()
        finite = np.isfinite(old["dist"])
        same = same and (finite == np.isfinite(new["dist"])).all()
        dlam = float(np.abs(old["lam"] - new["lam"]).max())
        ddist = float(np.abs(old["dist"][finite] - new["dist"][finite]).max(initial=0.0))
        print(f"| {b:>4} | {old_t * 1e3:>7.0f}ms | {new_t * 1e3:>7.1f}ms | {old_t / new_t:>7.1f}x | "
              f"{new_t / b * 1e3:>9.2f}ms | {new_t / cold:>11.1f} | {'same' if same else 'DIFFER':>8} | "
              f"{dlam:>11.1e} | {ddist:>9.1e} | {int((~new['stable']).sum()):>8} | "
              f"{int((~new['reached']).sum()):>9} |")


if __name__ == "__main__":
    main()
