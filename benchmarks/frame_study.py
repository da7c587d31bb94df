"""Does rodnet answer in the user's frame? Designs from points files, scored from what train.py wrote.

    python benchmarks/frame_study.py             # 3 targets per cell, about 2 minutes
    python benchmarks/frame_study.py --seeds 1   # a quick look

The paper's protocol as a user's file holds it (docs/physics.md §5.5): the clean curve of unit length where the
generator put it (the clamp at the origin), Gaussian noise on every point, the first one included, x y columns
only (no arc length, sigma, clamp or length given). Each file is designed by `scripts/train.py target=file`
with its defaults and scored by `rodnet.score` (which shares no code with the design) in the file's
coordinates: e, the mean distance from the file's points to the designed curve; truth, the same from the clean
curve. Floors: about 0.80 sigma for e (nearest points), 0 for truth.

The before/after rows put back one cause at a time, through the same CLI:
- clamp: the clamp at the first (noisy) point, `target.clamp=[x0, y0]`, as the loader did before;
- scale: the points divided by their noisy polyline length P (`target.units=physical target.scale=1/P`, the
  given eta then applies to a frame 1 / P the size of the user's), as the loader did before; scored in the
  file's coordinates.
Since every smooth curve is an equilibrium for some kappa0 at any eta (docs/physics.md §3), a design for the
wrong eta L^3 still hangs on the target in its own frame; what it gets wrong is the rod the user has. The
column "hung on the user's rod" takes the natural shape the run wrote, hangs it on the user's rod (eta L^3 as
given, the clamp and angle the run reports) with rodnet's solver, and measures the mean distance from the clean
curve to it.
Writes docs/results/frame.md (the tables) unless --no-write.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import torch  # noqa: E402
from train import design_points  # noqa: E402

from rodnet import Scene, solve  # noqa: E402
from rodnet.score import distances, score_run  # noqa: E402
from rodnet.targets import random_target  # noqa: E402

ETAS = (5.0, 10.0, 15.0)
SIGMAS = (0.001, 0.002, 0.003)


def run(points: np.ndarray, eta: float, work: Path, name: str, *overrides: str) -> tuple[dict, Path, Path]:
    return design_points(points, eta, work, *overrides, name=name)


def case(seed: int, eta: float, sigma: float, work: Path, variant: str) -> dict:
    clean = random_target(seed=seed, n_points=101).points
    pts = clean + sigma * np.random.default_rng(1000 + seed).standard_normal(clean.shape)
    scale = 1.0
    overrides = []
    if variant == "clamp at the first point":
        overrides = [f"target.clamp=[{float(pts[0, 0])!r},{float(pts[0, 1])!r}]"]
    elif variant == "divided by the polyline":
        scale = 1.0 / float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
        overrides = ["target.units=physical", f"target.scale={scale!r}"]
    t0 = time.perf_counter()
    m, out, path = run(pts, eta, work, f"{variant[:5]}_{seed}_{eta:g}_{sigma:g}".replace(" ", "_"), *overrides)
    sc = score_run(out, path, clean=clean, scale=scale)
    hung = hang(out, m, eta, scale)
    return dict(variant=variant, seed=seed, eta=eta, sigma=sigma, e=sc["e"] / scale / sigma,
                truth=sc["truth"] / scale / sigma, converged=bool(m["converged"]), length=m["length"] / scale,
                hung=float(distances(clean, hung).mean()) / sigma, time=time.perf_counter() - t0)


def hang(out: Path, m: dict, eta: float, scale: float) -> np.ndarray:
    """(M, 2) the natural shape the run wrote (natural_shape.csv), in the file's units, hung under gravity on
    the user's rod: eta per file unit^3 (the generator's rod is 1 long, so eta L^3 = eta), clamped where and at
    the angle the run says. A design for the wrong eta L^3 deforms away from the target here."""
    nat = np.genfromtxt(out / "natural_shape.csv", delimiter=",", names=True)
    s, kappa = nat["s"] / scale, nat["kappa0"] * scale
    fine = np.linspace(0.0, s[-1], 801)
    scene = Scene(eta=eta, length=float(s[-1]), theta0=float(m["theta0"]),
                  origin=tuple(float(v) / scale for v in m["clamp"]))
    sol = solve(torch.as_tensor(np.interp(fine, s, kappa))[None], scene)
    if not bool(sol.converged[0]):
        raise RuntimeError(f"{out}: the natural shape does not hang (no converged solve)")
    return np.stack((sol.x[0].numpy(), sol.y[0].numpy()), 1)


def exact_rows(work: Path) -> list[str]:
    """Exact data: a rod kappa0 = 3 sin 4s - 1 at eta = 10 hung by scipy's solve_bvp (`rodnet.reference`),
    101 points at exact positions from the clamp at (0.2, 0.1), clamp angle 0.3; and the paper's clean random
    target. The design must call itself converged (exit 0) when its residual is at the model's resolution."""
    from rodnet.reference import bvp_reference

    s = np.linspace(0.0, 1.0, 101)
    q = bvp_reference(lambda u: 3.0 * np.sin(4.0 * u) - 1.0, 10.0, theta0=0.3, tol=1e-10)(s)
    cases = {"solve_bvp rod, eta = 10": (np.stack((q[4], q[5]), 1) + [0.2, 0.1], 10.0),
             "clean random target (seed 0)": (random_target(seed=0, n_points=101).points, 10.0)}
    lines = ["| exact data | converged | exit status | stop | RMS residual | e (file units) |",
             "|---|---|---|---|---|---|"]
    for label, (pts, eta) in cases.items():
        m, out, path = run(pts, eta, work, label.split()[0] + "_exact")
        rms = (m["loss"] / 2.0) ** 0.5  # loss = mean |r_i|^2 in the file's units
        lines.append(f"| {label} | {m['converged']} | {0 if m['converged'] else 2} | {m['stop_reason']} | "
                     f"{rms:.2g} | {score_run(out, path)['e']:.2g} |")
    return lines


def table(rows: list[dict], by: str) -> list[str]:
    lines = [f"| {by} | targets | converged | median e / sigma | median truth / sigma | worst truth / sigma | "
             "median hung on the user's rod / sigma | median length error |", "|---|---|---|---|---|---|---|---|"]
    keys = sorted({r[by] for r in rows}, key=lambda v: (isinstance(v, str), v))
    for k in keys:
        sel = [r for r in rows if r[by] == k]
        lines.append(f"| {k} | {len(sel)} | {sum(r['converged'] for r in sel)} | "
                     f"{np.median([r['e'] for r in sel]):.3f} | {np.median([r['truth'] for r in sel]):.3f} | "
                     f"{max(r['truth'] for r in sel):.3f} | {np.median([r['hung'] for r in sel]):.3f} | "
                     f"{100 * np.median([abs(r['length'] - 1.0) for r in sel]):.2f} % |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="targets per (eta, sigma) cell")
    ap.add_argument("--no-write", action="store_true", help="print only; do not rewrite docs/results/frame.md")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for variant in ("rodnet (clamp and length estimated)", "clamp at the first point", "divided by the polyline"):
            for eta in ETAS:
                for sigma in SIGMAS:
                    for seed in range(args.seeds):
                        rows.append(case(seed, eta, sigma, work, variant))
                        r = rows[-1]
                        print(f"{variant[:24]:24s} eta={eta:g} sigma={sigma:g} seed={seed}: e/sigma={r['e']:.3f} "
                              f"truth/sigma={r['truth']:.3f} converged={r['converged']} ({r['time']:.1f} s)",
                              flush=True)
        exact = exact_rows(work)
    ours = [r for r in rows if r["variant"].startswith("rodnet")]
    text = ["# The user's frame: designs scored from what a run wrote", "",
            f"`python benchmarks/frame_study.py --seeds {args.seeds}`: the paper's protocol with noise on every point, "
            "as points files through `scripts/train.py target=file`, scored by `rodnet.score` in the file's "
            "coordinates (benchmarks/frame_study.py says how). Floors: e about 0.80 sigma, truth 0.", "",
            "## rodnet, by noise level (eta 5, 10, 15 pooled)", "", *table(ours, "sigma"), "",
            "## One cause at a time put back (all cells pooled)", "", *table(rows, "variant"), "",
            "## Exact data", "", *exact, ""]
    print("\n".join(text))
    if not args.no_write:
        out = ROOT / "docs" / "results" / "frame.md"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text("\n".join(text))
        print(f"wrote {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
