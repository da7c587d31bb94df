"""From-scratch training, measured: python benchmarks/train_sweep.py [--seeds 0,1,...] [--only NAME ...] [--ablation]
    [--continuation N [--load-only]]

The question: From zero or random weights, which surrogate and optimiser reach the noise floor, and how fast?
The answer's page: docs/results/training.md;
its tables are what this script prints (rerun it, paste them there).

Each row of the sweep is one surrogate x optimiser x init, run as one batched `rodnet.design` call over the
paper-protocol targets `measure(make_target("random", seed=k), sigma=0.002, seed=k)` (known s, eta = 10) with
the design's defaults otherwise (the discrepancy stop included) and no baselines, so that what is scored is the
optimiser's own best iterate. Per row: how many targets reach the floor (e / (1.2533 sigma) <= 1.05 and
e_clean <= 0.5 sigma, docs/physics.md §6), the median iteration at which e first falls to 1.05 x the floor, the
median iterations run, the wall time per rod (the batched call's time over its rods: rods share every solve, so a
rod alone costs more), and the median final e / floor and e_clean / sigma. docs/results/training.md's tables
are this script's output.

--ablation measures the choices behind the defaults instead: Adam from zero for 1000 iterations on seeds 2, 3, 4, 6
(unless --seeds), the default settings against one change each (torch's betas and lr, no schedule, no warm-up,
no loss scaling; for the MLP tanh, SIREN's sine, Fourier features, a larger output scale).

--continuation N walks every row through N continuation levels (`rodnet.inverse.Continuation`, docs/design.md §8)
and names it in the row (--load-only: the load ramps alone, the measured points at every level);
docs/results/continuation.md puts its rows beside the plain ones.

Writes the Markdown table and a per-target JSON to outputs/train_sweep/ (--out to change).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from _common import markdown_table

from rodnet import Adam, design
from rodnet.inverse import Continuation
from rodnet.targets import make_target, measure

ROOT = Path(__file__).resolve().parent.parent
SIGMA, ETA = 0.002, 10.0
FLOOR = 1.2533 * SIGMA


@dataclass(frozen=True)
class Row:
    name: str
    surrogate: str
    optimizer: str | Adam  # a name in rodnet.OPTIMIZERS or settings
    init: str
    max_iter: int
    options: dict = field(default_factory=dict)
    default: bool = False  # the API's default design


MLP = dict(width=32, depth=1)  # activation: the default, SiLU
BIG = dict(width=64, depth=2)
ROWS = (
    Row("poly / gauss_newton / direct (the default)", "poly", "gauss_newton", "direct", 100, default=True),
    Row("poly / gauss_newton / zero", "poly", "gauss_newton", "zero", 500),
    Row("poly / adam / zero", "poly", "adam", "zero", 3000),
    Row("poly / adam / random", "poly", "adam", "random", 3000),
    Row("poly / adam, plateau decay / zero", "poly", Adam(schedule="plateau"), "zero", 3000),
    Row("poly / adam_lbfgs / zero", "poly", "adam_lbfgs", "zero", 500),
    Row("poly / adam_lbfgs / random", "poly", "adam_lbfgs", "random", 500),
    Row("poly / lbfgs / zero", "poly", "lbfgs", "zero", 500),
    Row("mlp 1x32 / gauss_newton / direct (surrogate=mlp's default)", "mlp", "gauss_newton", "direct", 100, MLP),
    Row("mlp 1x32 / adam / zero", "mlp", "adam", "zero", 3000, MLP),
    Row("mlp 1x32 / adam / random", "mlp", "adam", "random", 3000, MLP),
    Row("mlp 1x32 / adam, plateau decay / zero", "mlp", Adam(schedule="plateau"), "zero", 3000, MLP),
    Row("mlp 1x32 / adam_lbfgs / zero", "mlp", "adam_lbfgs", "zero", 500, MLP),
    Row("mlp 1x32 / adam_lbfgs / random", "mlp", "adam_lbfgs", "random", 500, MLP),
    Row("mlp 1x32 / lbfgs / zero", "mlp", "lbfgs", "zero", 500, MLP),
    Row("mlp 2x64 / adam / zero", "mlp", "adam", "zero", 3000, BIG),
    Row("mlp 1x32, output_scale 10 / adam / zero", "mlp", "adam", "zero", 3000, dict(MLP, output_scale=10.0)),
    Row("mlp 1x32, output_scale 10 / adam_lbfgs / zero", "mlp", "adam_lbfgs", "zero", 500,
        dict(MLP, output_scale=10.0)),
    Row("mlp 1x32, 4 Fourier octaves / adam / zero", "mlp", "adam", "zero", 3000, dict(MLP, fourier=4)),
    Row("mlp 1x32, 4 Fourier octaves / adam_lbfgs / zero", "mlp", "adam_lbfgs", "zero", 500, dict(MLP, fourier=4)),
)
ABLATION = (
    Row("poly / adam (the default)", "poly", "adam", "zero", 1000, default=True),
    Row("poly / adam, betas (0.9, 0.999)", "poly", Adam(betas=(0.9, 0.999)), "zero", 1000),
    Row("poly / adam, torch's defaults: lr 1e-3, betas (0.9, 0.999), constant", "poly",
        Adam(lr=1e-3, betas=(0.9, 0.999), schedule="constant", warmup=0), "zero", 1000),
    Row("poly / adam, constant lr", "poly", Adam(schedule="constant"), "zero", 1000),
    Row("poly / adam, plateau decay", "poly", Adam(schedule="plateau"), "zero", 1000),
    Row("poly / adam, no warm-up", "poly", Adam(warmup=0), "zero", 1000),
    Row("poly / adam, loss not scaled", "poly", Adam(loss_scale="none"), "zero", 1000),
    Row("mlp 1x32 silu / adam (the default)", "mlp", "adam", "zero", 1000, MLP, default=True),
    Row("mlp 1x32 silu / adam, betas (0.9, 0.999)", "mlp", Adam(betas=(0.9, 0.999)), "zero", 1000, MLP),
    Row("mlp 1x32 silu / adam, no warm-up", "mlp", Adam(warmup=0), "zero", 1000, MLP),
    Row("mlp 1x32 silu / adam, constant lr", "mlp", Adam(schedule="constant"), "zero", 1000, MLP),
    Row("mlp 1x32 silu / adam, plateau decay", "mlp", Adam(schedule="plateau"), "zero", 1000, MLP),
    Row("mlp 1x32 tanh / adam", "mlp", "adam", "zero", 1000, dict(MLP, activation="tanh")),
    Row("mlp 1x32 sin (SIREN) / adam", "mlp", "adam", "zero", 1000, dict(MLP, activation="sin")),
    Row("mlp 1x32 silu, 4 Fourier octaves / adam", "mlp", "adam", "zero", 1000, dict(MLP, fourier=4)),
    Row("mlp 1x32 silu, output_scale 10 / adam", "mlp", "adam", "zero", 1000, dict(MLP, output_scale=10.0)),
    Row("mlp 1x32 silu, output_scale 10 / adam lr 0.01", "mlp", Adam(lr=0.01), "zero", 1000,
        dict(MLP, output_scale=10.0)),
)


def first_at_floor(result) -> int | None:
    """The first iteration of the problem asked (not a continuation level's) with e <= 1.05 x the floor, or None."""
    h = result.history
    for it, e, level in zip(h["iteration"], h["e"], h.get("level", [1.0] * len(h["e"]))):
        if level == 1.0 and e * result.length / FLOOR <= 1.05:
            return it
    return None


def run_row(row: Row, seeds: list[int], max_iter: int | None = None, stages: int = 0, shape: bool = True) -> dict:
    targets = [measure(make_target("random", seed=k), sigma=SIGMA, seed=k) for k in seeds]
    t0 = time.perf_counter()
    results = design(targets, ETA, surrogate=row.surrogate, optimizer=row.optimizer, init=row.init,
                     max_iter=max_iter or row.max_iter, surrogate_options=row.options or None, baselines=False,
                     verify=False, continuation=Continuation(stages=stages, shape=shape) if stages else None)
    wall = time.perf_counter() - t0
    per = []
    for k, r in zip(seeds, results):
        ratio, clean = r.e * r.length / FLOOR, r.e_clean / SIGMA
        per.append(dict(seed=k, e_over_floor=ratio, e_clean_over_sigma=clean, iterations=r.iterations,
                        first_at_floor=first_at_floor(r), stop_reason=r.stop_reason,
                        at_floor=bool(ratio <= 1.05 and clean <= 0.5)))
    firsts = [p["first_at_floor"] for p in per if p["at_floor"] and p["first_at_floor"] is not None]
    name = f"{row.name}, {stages} continuation levels{'' if shape else ' of the load alone'}" if stages else row.name
    return dict(name=name, default=row.default, max_iter=max_iter or row.max_iter, n=len(seeds),
                at_floor=sum(p["at_floor"] for p in per), first_at_floor=float(np.median(firsts)) if firsts else None,
                iterations=float(np.median([p["iterations"] for p in per])), wall_per_rod_s=wall / len(seeds),
                e_over_floor=float(np.median([p["e_over_floor"] for p in per])),
                e_clean_over_sigma=float(np.median([p["e_clean_over_sigma"] for p in per])),
                at_floor_seeds=[p["seed"] for p in per if p["at_floor"]], targets=per)


def table(rows: list[dict]) -> str:
    header = ("surrogate / optimiser / init", "at the floor", "iterations to the floor", "iterations run",
              "wall time per rod", "e / (1.2533σ)", "e_clean / σ")
    return markdown_table(header, [
        (f"**{r['name']}**" if r["default"] else r["name"],
         f"{r['at_floor']}/{r['n']} (seeds {','.join(str(s) for s in r['at_floor_seeds']) or 'none'})",
         "—" if r["first_at_floor"] is None else f"{r['first_at_floor']:.0f}",
         f"{r['iterations']:.0f} (max {r['max_iter']})", f"{r['wall_per_rod_s']:.2f} s", f"{r['e_over_floor']:.2f}",
         f"{r['e_clean_over_sigma']:.2f}") for r in rows])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default=None, help="target seeds k, comma-separated (default 0..9; --ablation: "
                        "2,3,4,6)")
    parser.add_argument("--ablation", action="store_true", help="the choices behind the defaults (module note)")
    parser.add_argument("--only", nargs="*", help="rows whose name contains any of these")
    parser.add_argument("--quick", action="store_true", help="max_iter 50 for every row (a smoke run)")
    parser.add_argument("--continuation", type=int, default=0, help="continuation levels per row (0: none)")
    parser.add_argument("--load-only", action="store_true", help="continuation ramps the load alone")
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "train_sweep")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    seeds = [int(s) for s in (args.seeds or ("2,3,4,6" if args.ablation else "0,1,2,3,4,5,6,7,8,9")).split(",")]
    rows = [r for r in (ABLATION if args.ablation else ROWS) if not args.only or any(o in r.name for o in args.only)]
    done = []
    for row in rows:
        done.append(run_row(row, seeds, max_iter=50 if args.quick else None, stages=args.continuation,
                            shape=not args.load_only))
        print(table(done[-1:]).splitlines()[-1], flush=True)
    md = table(done)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = ("ablation" if args.ablation else "train_sweep") + (f"_continuation{args.continuation}"
                                                               if args.continuation else "")
    stem += "_load_only" if args.continuation and args.load_only else ""
    (args.out / f"{stem}.md").write_text(md + "\n")
    (args.out / f"{stem}.json").write_text(json.dumps(done, indent=1))
    print(md)
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
