"""Measure rodnet.calibrate on rods made by an independent solver: python benchmarks/calibration_study.py [--seeds 200]

The question: How accurately does rodnet.calibrate recover eta, and do its 95 % intervals cover?
The answer's page: docs/calibration.md §4;
its tables are what this script prints (rerun it, paste them there).

Every measured rod here comes from scipy's `solve_bvp` on the paper's full 6-state ODE (`rodnet.reference`, which
shares nothing with rodnet's solver), followed from eta = 0 by continuation. Three studies, each one batched
`rodnet.calibrate` call:

1. recovery: straight and curved natural shapes, eta in {2, 10, 40}, sigma in {0, 0.001}, exact arc lengths;
2. coverage of the 95 % interval over --seeds noisy copies (sigma = 0.001, eta = 10 and 40) for three protocols:
   exact s and known length; chord-length s and unknown length; the same and an unknown clamp angle;
3. photos: a 0.5 m straight rod, eta L^3 = 8, drawn as a phone camera sees it (`render_stroke`), traced and
   calibrated, for --photos seeds.

It also writes example inputs for scripts/calibrate.py into the output directory: sag_mm.txt (a straight 0.5 m
rod, eta = 64 1/m^3, measured in millimetres with 0.5 mm noise at unknown positions) and rod.jpg (its photo,
px_to_m in photo.json). Results: study.json and study.md in --out (default outputs/calibration_study).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

import rodnet
from rodnet.reference import bvp_reference
from rodnet.targets import Target, make_target
from rodnet.targets.geometry import chord_length
from rodnet.targets.image import render_stroke

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import markdown_table

NATURAL = {"straight": None, "curved": lambda s: 1.5 + 2.0 * np.asarray(s)}


def points(shape: str, eta: float, n: int = 101, length: float = 1.0):
    s = np.linspace(0.0, length, n)
    q = bvp_reference(NATURAL[shape], eta, length, n_eta=12, tol=1e-10, n_mesh=401)(s)
    return np.stack((q[4], q[5]), 1), s


def noisy(pts, sigma, seed):
    p = pts + sigma * np.random.default_rng(seed).standard_normal(pts.shape)
    return p - p[0]


def recovery() -> list[dict]:
    rows, targets, naturals = [], [], []
    for shape in NATURAL:
        for eta in (2.0, 10.0, 40.0):
            pts, s = points(shape, eta)
            for sigma in (0.0, 0.001):
                rows.append(dict(shape=shape, eta_true=eta, sigma=sigma))
                targets.append(Target(points=noisy(pts, sigma, int(eta)), s=s, length=1.0, theta0=0.0))
                naturals.append(NATURAL[shape])
    t0 = time.perf_counter()
    results = rodnet.calibrate(targets, natural=naturals)
    wall = time.perf_counter() - t0
    for row, r in zip(rows, results):
        row.update(eta=r.eta, rel_error=r.eta / row["eta_true"] - 1, eta_stderr=r.eta_stderr,
                   eta_ci95=list(r.eta_ci95), sigma_estimated=r.sigma_estimated, converged=r.converged,
                   iterations=r.iterations)
    return [dict(rows=rows, wall_time_s=wall)]


PROTOCOLS = {
    "exact s, length known": lambda p, s: Target(points=p, s=s, length=1.0, theta0=0.0),
    "chord s, length estimated": lambda p, s: Target(points=p, theta0=0.0, length_known=False),
    "chord s, length and clamp angle estimated": lambda p, s: Target(points=p, length_known=False,
                                                                     theta0_known=False),
}


def coverage(seeds: int) -> list[dict]:
    out = []
    for eta in (10.0, 40.0):
        pts, s = points("straight", eta)
        for name, make in PROTOCOLS.items():
            targets = [make(noisy(pts, 0.001, seed), s) for seed in range(seeds)]
            t0 = time.perf_counter()
            res = rodnet.calibrate(targets)
            wall = time.perf_counter() - t0
            z = np.array([(r.eta - eta) / r.eta_stderr for r in res])
            out.append(dict(eta_true=eta, protocol=name, seeds=seeds, parameters=list(res[0].parameters),
                            covered=int(sum(r.eta_ci95[0] <= eta <= r.eta_ci95[1] for r in res)),
                            converged=int(sum(r.converged for r in res)), z_mean=float(z.mean()),
                            z_std=float(z.std(ddof=1)), rel_stderr=float(np.mean([r.eta_stderr / eta for r in res])),
                            mean_rel_error=float(np.mean([r.eta / eta - 1 for r in res])), wall_time_s=wall))
    return out


def photo(seed: int, out: Path | None = None) -> dict:
    length, eta = 0.5, 64.0
    dense, _ = points("straight", eta, n=2001, length=length)
    img, drawn = render_stroke(dense, shape=(720, 720), width_px=7.0, specks=4, seed=seed)
    from PIL import Image

    folder = out or Path("/tmp")
    path = folder / ("rod.jpg" if out else f"rodnet_photo_{seed}.jpg")
    Image.fromarray(img).save(path, quality=90)
    px_to_m = length / chord_length(drawn)[-1]
    t0 = time.perf_counter()
    r = rodnet.calibrate(make_target("image", path=str(path), px_to_m=px_to_m), theta0=0.0)
    row = dict(seed=seed, eta=r.eta, rel_error=r.eta / eta - 1, eta_ci95=list(r.eta_ci95), length=r.length,
               covered=bool(r.eta_ci95[0] <= eta <= r.eta_ci95[1]), sigma_estimated=r.sigma_estimated,
               converged=r.converged, wall_time_s=time.perf_counter() - t0, px_to_m=px_to_m)
    if out is None:
        path.unlink()
    return row


def markdown(rec, cov, photos) -> str:
    recovery = markdown_table(
        ("natural shape", "eta", "sigma", "eta recovered", "relative error", "95 % interval", "sigma estimated"),
        ((r["shape"], f"{r['eta_true']:g}", f"{r['sigma']:g}", f"{r['eta']:.8g}", f"{r['rel_error']:.1e}",
          f"[{r['eta_ci95'][0]:.5g}, {r['eta_ci95'][1]:.5g}]", f"{r['sigma_estimated']:.2g}") for r in rec[0]["rows"]))
    coverage = markdown_table(
        ("eta", "protocol", "unknowns", "covered", "z mean", "z sd", "mean relative se", "time (s)"),
        ((f"{c['eta_true']:g}", c["protocol"], ", ".join(c["parameters"]), f"{c['covered']}/{c['seeds']}",
          f"{c['z_mean']:+.2f}", f"{c['z_std']:.2f}", f"{c['rel_stderr']:.2e}", f"{c['wall_time_s']:.2f}")
         for c in cov))
    photo = markdown_table(
        ("seed", "eta recovered", "relative error", "95 % interval", "covered", "length (m)", "time (s)"),
        ((p["seed"], f"{p['eta']:.5g}", f"{p['rel_error']:+.2%}", f"[{p['eta_ci95'][0]:.4g}, {p['eta_ci95'][1]:.4g}]",
          p["covered"], f"{p['length']:.4f}", f"{p['wall_time_s']:.2f}") for p in photos))
    return "\n".join([f"## Recovery (exact s, known length; one batch of 12 rods in {rec[0]['wall_time_s']:.2f} s)", "",
                      recovery, "", "## Coverage of the 95 % interval (straight rod, sigma = 0.001)", "", coverage, "",
                      "## Photos (0.5 m straight rod, eta = 64 1/m^3, camera-like render, traced)", "", photo]) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=200, help="noisy copies per coverage protocol")
    ap.add_argument("--photos", type=int, default=5, help="photo seeds")
    ap.add_argument("--out", type=Path, default=Path("outputs/calibration_study"))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    torch.set_default_dtype(torch.float64)
    args.out.mkdir(parents=True, exist_ok=True)
    pts, _ = points("straight", 64.0, length=0.5)
    np.savetxt(args.out / "sag_mm.txt", 1000.0 * noisy(pts, 0.0005, seed=2), fmt="%.6f",
               header="x y in mm: a straight 0.5 m rod, eta = 64 1/m^3, 0.5 mm noise", comments="# ")
    example = photo(7, args.out)
    (args.out / "photo.json").write_text(json.dumps(dict(px_to_m=example["px_to_m"], length_m=0.5, eta=64.0)))
    rec = recovery()
    cov = coverage(args.seeds)
    photos = [photo(seed) for seed in range(args.photos)]
    (args.out / "study.json").write_text(json.dumps(dict(recovery=rec, coverage=cov, photos=photos), indent=1))
    text = markdown(rec, cov, photos)
    (args.out / "study.md").write_text(text)
    print(text)
    print(f"written: {args.out / 'study.json'}, {args.out / 'study.md'}, example inputs sag_mm.txt, rod.jpg "
          f"(px_to_m = {example['px_to_m']:.6g} in photo.json)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
