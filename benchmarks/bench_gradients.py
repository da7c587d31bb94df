"""What gradient accuracy costs in time: python benchmarks/bench_gradients.py [--quick]

The question: What does gradient accuracy cost in time and memory, for each gradient method?
The answer's page: docs/results/gradients.md;
its tables are what this script prints (rerun it, paste them there).

Every gradient method on the same problems: a loss MSE(Gamma(s_i), target_i) at 41 points, differentiated
with respect to the 6 Legendre coefficients of kappa0. For each eta and grid size N it reports the wall time
of forward + backward, the peak memory the call added (resident set, measured in a fresh subprocess), and the
max relative error against a reference: central differences of the same loss on a fine grid (N = 1601), so
the error includes the discretisation error of the forward model at N.

Forward solves are cold (continuation from the natural shape), as for the first step of a design.
Writes outputs/bench_gradients.csv and outputs/bench_gradients.md.
"""

from __future__ import annotations

import argparse
import csv
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import torch

METHODS = ("adjoint", "autograd", "odeint_adjoint", "finite_difference")
COEFFS = [2.0, -1.0, 0.8, 0.3, -0.2, 0.1]
REF_N = 1601


def problem(eta: float, n: int):
    import rodnet

    grid = torch.linspace(0, 1, n, dtype=torch.float64)
    u = 2 * grid - 1
    basis = torch.stack([torch.special.legendre_polynomial_p(u, k) for k in range(len(COEFFS))])  # (P, N)
    s_query = torch.linspace(0.025, 1.0, 41, dtype=torch.float64)
    target = torch.stack((s_query * 0.8, -0.5 * s_query**2), -1)
    scene = rodnet.Scene(eta=eta)

    def loss(c, gradient="adjoint"):
        curve = rodnet.deformed_curve((c @ basis)[None], scene, s_query, gradient=gradient)
        return ((curve[0] - target) ** 2).sum(-1).mean()
    return loss


def reference_gradient(eta: float, eps: float = 1e-6) -> torch.Tensor:
    loss = problem(eta, REF_N)
    c = torch.tensor(COEFFS, dtype=torch.float64)
    g = torch.zeros_like(c)
    with torch.no_grad():
        for i in range(len(c)):
            e = torch.zeros_like(c)
            e[i] = eps
            g[i] = (loss(c + e, "autograd") - loss(c - e, "autograd")) / (2 * eps)
    return g


def worker(method: str, eta: float, n: int, repeats: int, threads: int) -> dict:
    """One measurement, meant to run in its own process so peak memory is its own."""
    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(threads)
    loss = problem(eta, n)
    c0 = torch.tensor(COEFFS, dtype=torch.float64)
    c = c0.clone().requires_grad_(True)
    tiny = problem(eta, 11)
    tiny(c0.clone().requires_grad_(True), method).backward()  # warm-up of code paths on a tiny grid
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    loss(c, method).backward()  # the measured call: the peak resident set it adds
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - before
    best, best_fwd = float("inf"), float("inf")
    for _ in range(repeats):
        c = c0.clone().requires_grad_(True)
        t = time.perf_counter()
        value = loss(c, method)
        t_fwd = time.perf_counter() - t
        value.backward()
        best = min(best, time.perf_counter() - t)
        best_fwd = min(best_fwd, t_fwd)
    return dict(method=method, eta=eta, n=n, time_s=best, forward_s=best_fwd, backward_s=best - best_fwd,
                peak_mb=peak_mb, grad=c.grad.tolist())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="eta 10 only, N in {51, 201}")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="outputs")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (small tensors: 1 is fastest)")
    ap.add_argument("--worker", nargs=3, metavar=("METHOD", "ETA", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        m, eta, n = args.worker
        print(json.dumps(worker(m, float(eta), int(n), args.repeats, args.threads)))
        return

    etas = [10.0] if args.quick else [1.0, 10.0, 30.0]
    sizes = [51, 201] if args.quick else [51, 101, 201, 401]
    rows = []
    for eta in etas:
        ref = reference_gradient(eta)
        for n in sizes:
            for method in METHODS:
                cmd = [sys.executable, __file__, "--worker", method, str(eta), str(n), "--repeats", str(args.repeats),
                       "--threads", str(args.threads)]
                done = subprocess.run(cmd, check=True, capture_output=True, text=True)
                res = json.loads(done.stdout.splitlines()[-1])
                g = torch.tensor(res.pop("grad"))
                res["rel_error"] = float((g - ref).abs().max() / ref.abs().max())
                rows.append(res)
                print(f"eta={eta:>5} N={n:>4} {method:<18} {res['time_s'] * 1e3:8.1f} ms "
                      f"(fwd {res['forward_s'] * 1e3:7.1f}, bwd {res['backward_s'] * 1e3:7.1f})  "
                      f"peak +{res['peak_mb']:6.1f} MB  rel.err {res['rel_error']:.2e}", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    keys = ["method", "eta", "n", "time_s", "forward_s", "backward_s", "peak_mb", "rel_error"]
    with (out / "bench_gradients.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    lines = ["| eta | N | method | forward + backward (ms) | backward (ms) | peak memory (MB) | max rel. error |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['eta']:g} | {r['n']} | {r['method']} | {r['time_s'] * 1e3:.1f} | {r['backward_s'] * 1e3:.1f} | "
              f"{r['peak_mb']:.1f} | {r['rel_error']:.1e} |" for r in rows]
    (out / "bench_gradients.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'bench_gradients.csv'} and {out / 'bench_gradients.md'}")


if __name__ == "__main__":
    main()
