"""verify_design timing, per-rod reference vs batched: python scripts/bench_verify.py [--direct] [--repeats 2]

Times `rodnet.verify_design` (second-variation eigenvalue and loading path, docs/physics.md §3.6) on B = 1, 150
and 1000 designed rods at N = 201, next to the per-rod code path it replaced (`reference_stability` and
`reference_loading` of tests/test_stability.py), in the same run and on the same rods. Both are timed on one
thread, best of --repeats; the table also says whether the verdicts agree and by how much the numbers differ.

The rods: B = 1 and 150 are the paper's 150-target grid (eta in {5, 10, 15} x 5 noise levels x 10 seeds, as
scripts/reproduce_paper.py draws it), B = 1000 are random targets (seeds 0..999, eta cycling 5, 10, 15, sigma
0.002), all designed by `rodnet.design` with verify=False. --direct designs the same targets' clean curves with
the direct statics inverse instead (no design engine; seconds instead of half a minute of set-up).
"""

from __future__ import annotations

import os

# one BLAS thread, set before numpy loads (as scripts/reproduce_paper.py does)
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_stability import direct_design, reference_loading, reference_stability  # noqa: E402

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
    """The direct statics inverse of each target's clean curve (sigma is ignored)."""
    rows = [direct_design(seed, eta, n) for eta, _, seed in cases]
    kappa, theta = torch.stack([k for k, _, _ in rows]), torch.stack([t for _, t, _ in rows])
    return Designed(kappa, theta), rodnet.Scene(eta=torch.tensor([c[0] for c in cases]), theta0=theta[:, 0].clone())


def best_time(fn, repeats: int):
    best, out = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def reference(sol: Designed, scene: rodnet.Scene) -> dict:
    st, ld = reference_stability(sol.kappa0, scene, sol.theta), reference_loading(sol.kappa0, scene, sol.theta)
    return dict(stable=st["stable"], reached=ld["reached"], lam=st["min_eigenvalue"], dist=ld["distance"])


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
    print(f"| {'B':>4} | {'per-rod':>9} | {'batched':>9} | {'speed-up':>8} | {'batched/rod':>11} | "
          f"{'cold solves':>11} | verdicts | max dlambda | max ddist | unstable | unreached |")
    print("|" + "---|" * 11)
    for b in (1, 150, 1000):
        sol, scene = sets[b]
        batched(sol, scene)  # warm-up
        old_t, old = best_time(lambda: reference(sol, scene), args.repeats)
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
