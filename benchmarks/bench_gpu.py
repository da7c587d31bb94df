"""Many random targets in one batched `rodnet.design` call, on the GPU and on the CPU: the two times.

    python benchmarks/bench_gpu.py                       # 10 000 targets on cuda, and on cpu
    python benchmarks/bench_gpu.py --n 1000 --cpu-n 200  # fewer; the CPU on a subset (its time per target scales)
    python benchmarks/bench_gpu.py --dtype float32       # single precision on both

The targets are the paper's random ones (seeds 0 .. n-1, sigma = 0.001 known), at eta = 10 with train.py's
defaults (poly surrogate, Levenberg-Marquardt, N = 201, baselines and verification on). Each device designs the
same targets; the fits of the targets are made once, before the timed calls, and each device's call is timed
after a warm-up design of 8 targets (CUDA's kernels and allocator, torch's first-call costs). Without CUDA (a
CPU-only machine) the cuda row is skipped with a message. Where both ran, the largest |kappa0| difference between
the two over the targets both designed is printed too: the same designs, to the solver's tolerance.
"""

# ruff: noqa: E402 (the BLAS thread setting below must precede the numpy and torch imports)
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import platform
import time

import torch

import rodnet
from rodnet.targets import make_target, measure

DTYPES = {"float64": torch.float64, "float32": torch.float32}


def targets(n: int, sigma: float) -> list:
    return [measure(make_target("random", seed=k), sigma=sigma, seed=k) for k in range(n)]


def timed_design(ts: list, eta: float, device: str, dtype: torch.dtype, max_iter: int):
    """(seconds, DesignResults) of one batched call, after a warm-up of 8 targets on the same device."""
    rodnet.design(ts[:8], eta, device=device, dtype=dtype, max_iter=max_iter)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    out = rodnet.design(ts, eta, device=device, dtype=dtype, max_iter=max_iter)
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return time.perf_counter() - t0, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000, help="targets on cuda (and on cpu unless --cpu-n)")
    ap.add_argument("--cpu-n", type=int, default=None, help="targets on cpu (default: --n; the first ones)")
    ap.add_argument("--eta", type=float, default=10.0)
    ap.add_argument("--sigma", type=float, default=0.001)
    ap.add_argument("--max-iter", type=int, default=100)
    ap.add_argument("--dtype", choices=sorted(DTYPES), default="float64")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (train.py's default: 1)")
    args = ap.parse_args()
    if args.n < 8 or (args.cpu_n is not None and args.cpu_n < 8):
        raise SystemExit("error: --n and --cpu-n must be >= 8 (the warm-up designs 8 targets)")
    torch.set_num_threads(args.threads)
    cpu_n = args.n if args.cpu_n is None else min(args.cpu_n, args.n)
    dtype = DTYPES[args.dtype]
    t0 = time.perf_counter()
    ts = targets(args.n, args.sigma)
    print(f"{args.n} random targets (sigma {args.sigma:g}) made in {time.perf_counter() - t0:.1f} s; eta = "
          f"{args.eta:g}, {args.dtype}, max_iter = {args.max_iter}; torch {torch.__version__}, "
          f"{platform.processor() or platform.machine()}, {args.threads} CPU thread(s)")
    rows = {}
    if torch.cuda.is_available():
        name = torch.cuda.get_device_name(0)
        seconds, out = timed_design(ts, args.eta, "cuda", dtype, args.max_iter)
        rows["cuda"] = (args.n, seconds, out, name)
        print(f"peak CUDA memory {torch.cuda.max_memory_allocated() / 2**30:.2f} GiB")
    else:
        print("cuda: skipped (torch sees no CUDA device on this machine)")
    seconds, out = timed_design(ts[:cpu_n], args.eta, "cpu", dtype, args.max_iter)
    rows["cpu"] = (cpu_n, seconds, out, f"{args.threads} thread(s)")
    print(f"{'device':8} {'targets':>8} {'seconds':>9} {'ms/target':>10} {'converged':>10}  where")
    for device, (n, seconds, out, where) in rows.items():
        converged = sum(bool(r.converged) for r in out)
        print(f"{device:8} {n:8d} {seconds:9.2f} {1e3 * seconds / n:10.2f} {converged:10d}  {where}")
    if "cuda" in rows:
        gpu, cpu = rows["cuda"][2], rows["cpu"][2]
        diff = max(float((g.kappa0.double() - c.kappa0.double()).abs().max()) for g, c in zip(gpu, cpu)
                   if not (g.failed or c.failed))
        print(f"max |kappa0(cuda) - kappa0(cpu)| over the first {cpu_n} targets: {diff:.3g}")
        print(f"cpu / cuda time per target: {(rows['cpu'][1] / cpu_n) / (rows['cuda'][1] / args.n):.1f}x")


if __name__ == "__main__":
    main()
