"""Which of rodnet's planar designs stay in their plane? python benchmarks/stability_space.py [--seeds 10]

The question: rodnet designs a rod in the plane. Hung as a real rod, a round rubber one (b2 = 1, poisson 0.5,
twist_ratio 2/3), a round rod that twists more easily (twist_ratio 0.4), or a ribbon twice as soft out of the plane
(b2 = 0.5, twist_ratio 2/3), does it hang in its designed shape, or fall out of its plane?
The answer's page: docs/results/spatial_stability.md; its tables are what this script prints (rerun it, paste them).

The designs: `rodnet.design` with its defaults on the paper's targets at the paper's eta and noise: the letters U,
C, L, A at eta = 5, 10 and 15 without added noise (Fig. UCLA), the circle and the spiral at eta = 15 with sigma =
0.002 (Fig. pattern), and random targets (seeds 0..--seeds-1) at eta = 5, 10 and 15 with sigma = 0.001 (Sec. 5.1).
For each design and section: the in-plane lowest eigenvalue (`rodnet.stability`, the planar verdict), the
out-of-plane one and its family (`rodnet.stability_space.out_of_plane`, docs/physics.md "Rods in space:
stability"), and the loading path in space with 1e-3 of out-of-plane rest curvature (`rodnet.loading_space`, an
independent energy minimisation): whether it reaches the design, and how far out of the plane it ends (max |z|/S).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from rodnet import Scene, design, reached_by_loading, stability
from rodnet.loading_space import planar_loading_space
from rodnet.stability_space import out_of_plane
from rodnet.targets import make_target, measure

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import fmt, markdown_table

SECTIONS = {"round rubber (b2 1, C/B 2/3)": (1.0, 2 / 3), "round, C/B 0.4": (1.0, 0.4),
            "ribbon (b2 0.5, C/B 2/3)": (0.5, 2 / 3)}


def targets(seeds: int):
    """(label, target, eta) of the paper's targets, measured as the paper does."""
    out = []
    for name in ("letter_u", "letter_c", "letter_l", "letter_a"):
        for eta in (5.0, 10.0, 15.0):
            out.append((f"{name} eta {eta:g}", make_target(name, eta=eta), eta))
    for name in ("circle", "spiral"):
        out.append((f"{name} eta 15", measure(make_target(name, eta=15.0), sigma=0.002, seed=0), 15.0))
    for seed in range(seeds):
        for eta in (5.0, 10.0, 15.0):
            out.append((f"random {seed} eta {eta:g}", measure(make_target("random", seed=seed), sigma=0.001,
                                                               seed=seed), eta))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="random targets per eta (default 10, the paper's)")
    ap.add_argument("--out", default="outputs/stability_space.md")
    args = ap.parse_args(argv)
    torch.set_default_dtype(torch.float64)
    cases = targets(args.seeds)
    t0 = time.perf_counter()
    results = design([t for _, t, _ in cases], [eta for _, _, eta in cases], baselines=False)
    wall_design = time.perf_counter() - t0
    rows, counts, judged_count = [], {name: [0, 0, 0] for name in SECTIONS}, 0
    for (label, target, eta), res in zip(cases, results):
        scene = Scene(eta=eta, length=float(target.length), theta0=float(target.theta0))
        sol = res.solution
        planar = float(stability(res.kappa0, scene, sol.theta).min_eigenvalue[0])
        in_plane = bool(reached_by_loading(res.kappa0, scene, sol.theta).reached[0])
        row = [label, f"{res.e:.2g}", "yes" if res.converged else "no", fmt(planar, ".3g"),
               "yes" if in_plane else "no"]
        judged = planar > 0 and in_plane  # the out-of-plane question is only asked of a rod that hangs so in-plane
        for name, (b2, c) in SECTIONS.items():
            side = out_of_plane(sol.theta, scene, b2=b2, twist_ratio=c)
            path = planar_loading_space(res.kappa0, scene, sol.theta, b2=b2, twist_ratio=c)
            lam, reached = float(side.min_eigenvalue[0]), bool(path.reached[0])
            side_z = float(path.out_of_plane[0]) / float(target.length)
            row += [f"{lam:.3g} ({side.family[0]})", f"{'yes' if reached else 'no'} ({side_z:.2g})"]
            counts[name][0] += judged and lam > 0
            counts[name][1] += judged and reached
            counts[name][2] += judged and (lam > 0) == reached
        judged_count += judged
        rows.append(row)
        print(" | ".join(row), flush=True)
    header = ["target", "e", "converged", "in-plane lambda_1", "reached in the plane"]
    for name in SECTIONS:
        header += [f"{name}: out-of-plane lambda_1 (mode)", f"{name}: reached in space (max abs z / S)"]
    table = markdown_table(header, rows)
    summary = markdown_table(
        ["section", "designs stable and reached in the plane", "of them stable out of the plane",
         "reached by loading in space", "second variation and loading in space agree"],
        [[name, judged_count, *c] for name, c in counts.items()])
    text = (f"{table}\n\n{summary}\n\n{len(cases)} designs in {wall_design:.0f} s (rodnet.design, batched); "
            f"the checks in {time.perf_counter() - t0 - wall_design:.0f} s.\n")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
