"""Designs under tip loads, measured: python benchmarks/loads_sweep.py [--seeds 0,1,...] [--etas 5,10,15] [--sigma S]

Each row is one load of configs/loads/ (tip_force: a dead (0, -0.3) at the tip; tip_follower: a tension of -0.2
along the tip tangent) at one eta, designed with the defaults (Levenberg-Marquardt from the direct inverse, which
carries the load: docs/physics.md §2.2) as one batched `rodnet.design` call over the paper-protocol targets
`measure(make_target("random", seed=k), sigma, seed=k)`. Per row: how many designs converge at e / (1.2533
sigma) <= 1.05, the direct baseline's e / floor alone, the iterations and the wall time per rod, and for every
design that does not, why (its stop and the verdicts: an unstable equilibrium, or one loading does not reach).
docs/results/continuation.md's "Designs under loads" table is this script's output.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from _common import markdown_table

from rodnet import Gravity, TipFollowerForce, TipForce, design
from rodnet.targets import make_target, measure

ROOT = Path(__file__).resolve().parent.parent
LOADS = {"tip_force": (Gravity(), TipForce(0.0, -0.3)), "tip_follower": (Gravity(), TipFollowerForce(-0.2))}


def run_row(name: str, eta: float, seeds: list[int], sigma: float) -> dict:
    targets = [measure(make_target("random", seed=k), sigma=sigma, seed=k) for k in seeds]
    t0 = time.perf_counter()
    results = design(targets, eta, effects=LOADS[name])
    wall = time.perf_counter() - t0
    floor = 1.2533 * sigma
    per = []
    for k, r in zip(seeds, results):
        ratio = r.e * r.length / floor
        good = bool(r.converged and ratio <= 1.05)
        why = None if good else (f"{r.stop_reason}, e/floor {ratio:.2f}" + (f": {r.warning}" if r.warning else ""))
        per.append(dict(seed=k, e_over_floor=ratio, e_direct_over_floor=r.e_direct / floor, converged=r.converged,
                        iterations=r.iterations, stable=r.stable, reached=r.reached, ok=good, why=why,
                        warning=r.warning))
    return dict(load=name, eta=eta, n=len(seeds), ok=sum(p["ok"] for p in per),
                e_over_floor=float(np.median([p["e_over_floor"] for p in per])),
                e_direct_over_floor=float(np.median([p["e_direct_over_floor"] for p in per])),
                worst_direct=float(max(p["e_direct_over_floor"] for p in per)),
                iterations=float(np.median([p["iterations"] for p in per])), wall_per_rod_s=wall / len(seeds),
                warned=[p["seed"] for p in per if p["warning"]], targets=per)


def table(rows: list[dict]) -> str:
    header = ("load", "η", "converged at e/floor ≤ 1.05", "median e/floor", "direct alone: median (worst) e/floor",
              "median iterations", "wall time per rod", "verdict warnings (seeds)")
    return markdown_table(header, [
        (r["load"], f"{r['eta']:g}", f"{r['ok']}/{r['n']}", f"{r['e_over_floor']:.3f}",
         f"{r['e_direct_over_floor']:.3f} ({r['worst_direct']:.3f})", f"{r['iterations']:.0f}",
         f"{r['wall_per_rod_s']:.2f} s", ",".join(str(s) for s in r["warned"]) or "none") for r in rows])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1,2,3,4,5,6,7,8,9")
    parser.add_argument("--etas", default="5,10,15")
    parser.add_argument("--sigma", type=float, default=0.002)
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "loads_sweep")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    seeds = [int(s) for s in args.seeds.split(",")]
    rows = []
    for name in LOADS:
        for eta in (float(e) for e in args.etas.split(",")):
            rows.append(run_row(name, eta, seeds, args.sigma))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    md = table(rows)
    notes = [f"- {r['load']}, η = {r['eta']:g}, seed {p['seed']}: "
             + (p["why"] or f"converged at the floor; {p['warning']}") for r in rows for p in r["targets"]
             if p["why"] or p["warning"]]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "loads_sweep.md").write_text(md + "\n\n" + "\n".join(notes) + "\n")
    (args.out / "loads_sweep.json").write_text(json.dumps(rows, indent=1))
    print(md)
    print("\n".join(notes))
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
