"""What a many-target command costs end to end: one batched run over n files against 4 joblib shards of them.

    python benchmarks/bench_many.py              # 40 files; then 160 (40 a shard)
    python benchmarks/bench_many.py --n 400      # one size

Writes n noisy files of the paper's random generator (41 points, coefficients in [-3, 3], sigma = 0.004 in file
units of a rod 2 long), then times, in the same run: `python -c "import torch"` (the floor of any command),
`scripts/train.py target=file "target.path=DIR/*.txt"` (one process, one batched design) and the same with
`-m hydra/launcher=joblib target.shard=0/4,...,3/4` (4 jobs in joblib's worker processes), each with
figures=false tensorboard.enabled=false rod.eta_uncertainty=null max_iter=2, as tests/test_many_targets.py runs
them. The one-process run's read (load and fit), design and output phases come from its own summary line.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CHEAP = ["target=file", "figures=false", "tensorboard.enabled=false", "rod.eta_uncertainty=null", "threads=1",
         "max_iter=2"]


def write_files(folder: Path, n: int) -> None:
    from rodnet.targets import random_target, save_points

    folder.mkdir(parents=True)
    for seed in range(n):
        curve = 2.0 * random_target(seed=seed, n_points=41, coef_range=3.0).points + [1.0, -0.5]
        noise = 0.004 * np.random.default_rng(100 + seed).standard_normal(curve.shape)
        save_points(folder / f"t{seed:05d}.txt", curve + noise)


def timed(args: list[str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    out = subprocess.run(args, capture_output=True, text=True, cwd=ROOT)
    if out.returncode not in (0, 2):
        raise SystemExit(f"failed ({out.returncode}): {' '.join(args)}\n{out.stderr[-2000:]}")
    return time.perf_counter() - t0, out.stdout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[40, 160])
    args = ap.parse_args()
    train = str(ROOT / "scripts" / "train.py")
    print(f"{'files':>6} {'import torch':>12} {'one run':>8} {'read':>6} {'design':>7} {'write':>6} "
          f"{'4 joblib shards':>16}   (seconds)")
    for n in args.n:
        with tempfile.TemporaryDirectory() as tmp:
            scans = Path(tmp) / "scans"
            write_files(scans, n)
            glob = f"target.path={scans / '*.txt'}"
            torch_s, _ = timed([sys.executable, "-c", "import torch"])
            one_s, stdout = timed([sys.executable, train, *CHEAP, glob, f"hydra.run.dir={tmp}/one"])
            phases = re.search(r"read and fitted in ([\d.]+) s, one batched design in ([\d.]+) s, outputs in "
                               r"([\d.]+) s", stdout)
            shards_s, _ = timed([sys.executable, train, "-m", "hydra/launcher=joblib", *CHEAP, glob,
                                 "target.shard=0/4,1/4,2/4,3/4", f"hydra.sweep.dir={tmp}/sweep"])
            read, design, write = (float(v) for v in phases.groups())
            print(f"{n:6d} {torch_s:12.2f} {one_s:8.2f} {read:6.2f} {design:7.2f} {write:6.2f} {shards_s:16.2f}")


if __name__ == "__main__":
    main()
