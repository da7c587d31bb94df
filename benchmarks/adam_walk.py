"""Adam alone through the continuation walk, measured: python benchmarks/adam_walk.py [--seeds 0,1,5] [--variants ...]

The question: from init="zero", which settings of Adam's problem asked (the last level of the walk,
docs/design.md §8) take the MLP 1 x 32 to the discrepancy stop within 3000 iterations on the seeds whose
from-zero path crosses a fold? The answer's page: docs/results/continuation.md §1.

Each target `measure(make_target("random", seed=k), sigma=0.002, seed=k)` (eta = 10; --sigma to change) is
designed alone, as tests/test_training.py does (with continuation a rod's levels depend on its batch), with
`design(..., surrogate="mlp", optimizer=Adam(...), max_iter=3000, init="zero", baselines=False, verify=False,
continuation=Continuation())`. A variant changes only the named Adam fields (and, under "continuation", the named
`Continuation` fields). Per design: e / (1.2533 sigma), the
stop, the iterations run, the iteration at which the problem asked starts, the first iteration of the problem
asked with e <= 1.05 x the floor, and whether the learned design passes the test (`chosen` the iterate,
`learned_converged`, e / floor <= 1.05). Prints the Markdown table; --out writes it with a JSON beside it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import markdown_table  # noqa: E402

from rodnet import Adam, design  # noqa: E402
from rodnet.inverse import Continuation  # noqa: E402
from rodnet.targets import make_target, measure  # noqa: E402

ETA, MAX_ITER = 10.0, 3000
P = dict(final_space="parameters")  # the problem asked's steps on the parameters, as before function space
VARIANTS = {
    "the default (function space, function_damping=1e-3)": dict(),
    "parameter space (final_space=parameters)": P,
    # function space: the least-squares map's damping (docs/results/continuation.md §1)
    "function_damping=1e-9": dict(function_damping=1e-9),
    "function_damping=1e-6": dict(function_damping=1e-6),
    "function_damping=1e-5": dict(function_damping=1e-5),
    "function_damping=1e-4": dict(function_damping=1e-4),
    "function_damping=1e-2": dict(function_damping=1e-2),
    # parameter space, the rows measured before function space (docs/results/continuation.md §1)
    "the walk's one schedule (final_lr=None)": dict(P, final_lr=None),
    "a schedule of its own, betas kept (final_betas=(0.9, 0.9))": dict(P, final_betas=(0.9, 0.9)),
    "final_lr=0.005, betas kept": dict(P, final_lr=0.005, final_betas=(0.9, 0.9)),
    "final_lr=0.01, betas kept": dict(P, final_lr=0.01, final_betas=(0.9, 0.9)),
    "final_lr=0.1, betas kept": dict(P, final_lr=0.1, final_betas=(0.9, 0.9)),
    "final_betas=(0.9, 0.999)": dict(P, final_betas=(0.9, 0.999)),
    "final_betas=(0.95, 0.95)": dict(P, final_betas=(0.95, 0.95)),
    "final_lr=0.01": dict(P, final_lr=0.01),
    "final_lr=0.01, final_betas=(0.99, 0.99)": dict(P, final_lr=0.01, final_betas=(0.99, 0.99)),
    "betas (0.97, 0.97) on every level": dict(P, betas=(0.97, 0.97)),
    "final_lr=0.005": dict(P, final_lr=0.005),
    "final_lr=0.04": dict(P, final_lr=0.04),
    "lr_min=1e-3": dict(P, lr_min=1e-3),
    "eps=1e-12": dict(P, eps=1e-12),
    "constant lr, final_lr=0.01": dict(P, schedule="constant", final_lr=0.01),
    "constant lr, final_lr=0.005": dict(P, schedule="constant", final_lr=0.005),
    "eps=1e-6": dict(P, eps=1e-6),
    "at most 50 iterations a level": dict(P, continuation=dict(stage_iter=50)),
}


def run(seed: int, fields: dict, sigma: float) -> dict:
    fields = dict(fields)
    walk = Continuation(**fields.pop("continuation", {}))
    floor = 1.2533 * sigma
    target = measure(make_target("random", seed=seed), sigma=sigma, seed=seed)
    t0 = time.perf_counter()
    r = design(target, ETA, surrogate="mlp", optimizer=Adam(**fields), max_iter=MAX_ITER, init="zero",
               baselines=False, verify=False, continuation=walk)
    wall = time.perf_counter() - t0
    h = r.history
    asked = [(it, e) for it, e, lv in zip(h["iteration"], h["e"], h["level"]) if lv == 1.0 and it > 0]
    first = next((it for it, e in asked if e * r.length / floor <= 1.05), None)
    ratio = r.e * r.length / floor
    return dict(seed=seed, e_over_floor=ratio, stop_reason=r.stop_reason, iterations=r.iterations,
                asked_from=asked[0][0] - 1 if asked else None, first_at_1_05=first, wall_s=wall,
                passes=bool(r.chosen == "iterate" and r.learned_converged and ratio <= 1.05),
                e_over_floor_every_100=[round(e * r.length / floor, 4) for it, e in asked if it % 100 == 0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,5")
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS)[:2], help="names in VARIANTS (default: the "
                    "first two)")
    ap.add_argument("--sigma", type=float, default=0.002, help="the noise level of the targets")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    seeds = [int(k) for k in args.seeds.split(",")]
    rows, per = [], []
    for name in args.variants:
        for k in seeds:
            p = run(k, VARIANTS[name], args.sigma)
            per.append(dict(variant=name, **p))
            rows.append([name, k, f"{p['e_over_floor']:.4f}", p["stop_reason"], p["iterations"], p["asked_from"],
                         p["first_at_1_05"] if p["first_at_1_05"] is not None else "—",
                         "yes" if p["passes"] else "no", f"{p['wall_s']:.0f} s"])
            print(rows[-1], flush=True)
    md = markdown_table(["problem asked", "seed", "e / (1.2533σ)", "stop", "iterations run",
                         "problem asked from", "first e ≤ 1.05 × floor", "test passes", "wall time"], rows)
    print(md)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "adam_walk.md").write_text(md + "\n")
        (args.out / "adam_walk.json").write_text(json.dumps(per, indent=1))


if __name__ == "__main__":
    main()
