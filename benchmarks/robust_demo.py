"""Robust design under an uncertain eta: python benchmarks/robust_demo.py [--u 0.3] [--seeds 5]

The question: What does robust design over an uncertain eta buy over the nominal design?
The answer's page: docs/design.md §7;
its tables are what this script prints (rerun it, paste them there).

For random paper-protocol targets (known s, sigma = 0.002, eta = 10), designs kappa0 for the nominal eta and for
the expected loss over [eta (1 - u), eta (1 + u)] (`rodnet.design(..., robust=True)`), then scores both by
independent solves at 9 eta values across the interval: the expected MSE (Gauss-Legendre, 3 nodes, what the
robust design minimises), e at the nominal eta and the worst e over the interval (docs/design.md §7).
"""

from __future__ import annotations

import argparse
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

import rodnet  # noqa: E402
from rodnet.curve import hermite_curve  # noqa: E402
from rodnet.targets import make_target, measure  # noqa: E402


def scores(res, target, eta, u):
    """Expected MSE over the 3-node Gauss-Legendre rule, e at eta, worst e over 9 etas across the interval."""
    x, w = np.polynomial.legendre.leggauss(3)
    grid = np.concatenate((eta * (1 + u * x), eta * np.linspace(1 - u, 1 + u, 9)))
    scene = rodnet.Scene(eta=torch.tensor(grid), theta0=float(target.theta0))
    sol = rodnet.solve(res.kappa0[None].expand(len(grid), -1).contiguous(), scene)
    h = res.length / (res.kappa0.numel() - 1)
    curve = hermite_curve(h, sol.x, sol.y, sol.theta, res.s_points[None].expand(len(grid), -1))
    r = curve - torch.as_tensor(target.points)
    mse = r.square().sum(-1).mean(-1)
    e = r.norm(dim=-1).mean(-1) / res.length
    return float((torch.as_tensor(w / w.sum()) * mse[:3]).sum()), float(e[3 + 4]), float(e[3:].max())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--u", type=float, default=0.3, help="relative half-width of the eta interval")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--eta", type=float, default=10.0)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    targets = [measure(make_target("random", seed=k), sigma=0.002, seed=k) for k in range(args.seeds)]
    kw = dict(discrepancy=None, max_iter=40, placement="fixed", verify=False)
    nominal = rodnet.design(targets, args.eta, **kw)
    robust = rodnet.design(targets, args.eta, robust=True, eta_uncertainty=args.u, **kw)
    print(f"eta = {args.eta:g}, interval +-{args.u:g}: expected MSE, e at eta, worst e over the interval")
    print("| seed | nominal: E[MSE] | e(eta) | worst e | robust: E[MSE] | e(eta) | worst e |")
    print("|---|---|---|---|---|---|---|")
    for k, (t, a, b) in enumerate(zip(targets, nominal, robust)):
        sa, sb = scores(a, t, args.eta, args.u), scores(b, t, args.eta, args.u)
        print(f"| {k} | {sa[0]:.4g} | {sa[1]:.4g} | {sa[2]:.4g} | {sb[0]:.4g} | {sb[1]:.4g} | {sb[2]:.4g} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
