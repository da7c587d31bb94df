"""How rodnet does on real-looking measured data: python benchmarks/real_data.py [--quick] [--seeds N] [--out DIR]

The question: How close to the noise floor are designs from data without exact s, sigma, length or clamp angle?
The answer's page: docs/results/real_data.md;
its tables are what this script prints (rerun it, paste them there).

Every target here is what a measurement hands rodnet: points with chord-length s and noise on every point,
with no sigma, no rod length, no clamp and no clamp angle given (`rodnet.targets.synthetic`). `rodnet.design`
(default settings) has to estimate all four and place every point on the rod itself. The truth the points
came from (meta["truth"]) is used only for scoring.

Two groups of targets, run side by side:
1. camera-like: `camera_points(kind, n_points=200, pixels=1000, sigma_px, seed=1)` for the letters l, a, u, c
   and a random curve, sigma_px in {0, 1} (pixel rounding always), designed with eta = 10; one row each.
2. the paper's chord protocol (Sec. 5.1): `chord_protocol(seed, sigma)`, eta in {5, 10, 15} x sigma in
   {0.0005, 0.001, 0.002, 0.003}, seeds 0..N-1; one row per (eta, sigma) cell, medians over the seeds.

Every figure is scored from what the design wrote (`rodnet.report.write_outputs`: deformed_curve.csv), in the
user's coordinates (the points as measured), by `rodnet.score`, which shares no code with the design; the truth
is the clean curve where it was (docs/physics.md §5.5).
How to read the columns (all distances in the user's units):
- e: the mean distance from the measured points to the designed deformed curve (each at its nearest point).
- e/floor = e / floor_distance, where floor_distance is the mean distance from the same points to the
  TRUE curve (each at its nearest point). 1.0: the design fits the points as well as the true curve does;
  below 1 it fits some of the noise; above 1.1 it is visibly worse than the truth (flagged).
- e/1.2533σ: the paper's normalisation (1.2533 sigma = E|noise| at exact arc length). With nearest-point
  placement a fit at the noise level reaches about 0.64, not 1.
- truth/σ: mean distance from the true curve's dense points to the designed deformed curve, in units of the
  true noise sigma (for camera rows, sigma includes the pixel rounding px/sqrt(12)); how far the design is
  from the curve the data came from, i.e. the error that matters. truth/px: the same in pixels (camera rows;
  the natural unit for sigma_px = 0).
- σ̂/σ: the noise level rodnet estimated, over the true one (flagged outside 0.7-1.4).
- ΔL: length / true length - 1, the error of the estimated rod length.
- e_theory, e_direct: the two baselines (paper's theory inverse and the direct kappa0), scored the same way
  as e, shown as e_x/floor; the design returns the best of its iterates and these, so e <= both.
- iters, conv (converged: first-order optimum or the discrepancy level; for cells "k/n"), t (design wall time s).
- flags: e/floor > 1.1 (F), σ̂/σ outside 0.7-1.4 (S), not converged (C), verify_design warning (W).

There is no comparison with an earlier version of rodnet here: that code is gone, so only rodnet's current
numbers are reported.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one BLAS thread: a shared machine
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402

import rodnet  # noqa: E402
from rodnet.gradients import hermite_curve  # noqa: E402
from rodnet.report import natural_shape, write_outputs  # noqa: E402
from rodnet.score import distances, score_run  # noqa: E402
from rodnet.targets import frame_of, user_points  # noqa: E402
from rodnet.targets.synthetic import camera_points, chord_protocol  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import fmt, markdown_table  # noqa: E402

KINDS = ("letter_l", "letter_a", "letter_u", "letter_c", "random")
SIGMA_PX = (0.0, 1.0)
CAMERA_ETA = 10.0
ETAS = (5.0, 10.0, 15.0)
SIGMAS = (0.0005, 0.001, 0.002, 0.003)
FLOOR = math.sqrt(math.pi / 2)  # 1.2533
FIGURE = Path("docs/figures/real_data.png")


def deformed_dense(res, n: int = 4001) -> np.ndarray:
    """(n, 2) the designed deformed centre line, Hermite-interpolated between the solver nodes."""
    sol = res.solution
    s = res.s
    h = float(s[1] - s[0])
    q = torch.linspace(0.0, float(s[-1]), n, dtype=sol.x.dtype).unsqueeze(0)
    return hermite_curve(h, sol.x, sol.y, sol.theta, q)[0].detach().cpu().numpy()


def score(group: str, label: str, target, eta: float, **info) -> tuple[dict, object]:
    """Design the target, write its outputs and score what was written, in the user's (the file's)
    coordinates, with `rodnet.score` against the truth where it was: one raw row."""
    truth = target.meta["truth"]
    res = rodnet.design(target, eta)
    frame = frame_of(target)
    measured = user_points(target)
    clean = frame.to_user(truth["clean_dense"])  # the clean curve where it was (the frame maps it exactly)
    with tempfile.TemporaryDirectory() as tmp:
        m = write_outputs(res, target, tmp)
        written = score_run(tmp, measured, clean=clean)
    unit = 1.0 / frame.factor  # user units per design unit
    floor = float(distances(measured, clean).mean())
    sig = truth["sigma"] * unit
    truth_dist = written["truth"]
    e = written["e"]
    length = m["length"]
    res_e_theory = None if m["e_theory"] is None else m["e_theory"]
    res_e_direct = None if m["e_direct"] is None else m["e_direct"]
    row = dict(group=group, label=label, name=target.name, eta=eta, **info,
               n_points=len(target.points), sigma_true=sig, floor_distance=floor,
               e=e, e_over_floor=e / floor, e_over_paper=e / (FLOOR * sig),
               truth_distance=truth_dist, truth_over_sigma=truth_dist / sig,
               truth_over_px=truth_dist / (truth["px"] * unit) if "px" in truth else float("nan"),
               sigma_estimated=m["sigma_estimated"],
               sigma_ratio=(m["sigma_estimated"] / sig) if m["sigma_estimated"] is not None else float("nan"),
               length=length, length_true=truth["length"] * unit, length_error=length / (truth["length"] * unit) - 1,
               length_source=res.length_source, theta0=res.theta0, theta0_true=truth["theta0"],
               e_theory=res_e_theory, e_direct=res_e_direct,
               e_theory_over_floor=_ratio(res_e_theory, 1.0, floor),
               e_direct_over_floor=_ratio(res_e_direct, 1.0, floor),
               iterations=res.iterations, converged=bool(res.converged), stop_reason=res.stop_reason,
               chosen=res.chosen, stable=res.stable, reached=res.reached, warning=res.warning or "",
               wall_time_s=res.wall_time_s,
               at_direct=res.e_direct is not None and abs(res.e - res.e_direct) <= 1e-9 * res.e)
    row["flags"] = flags(row["e_over_floor"], row["sigma_ratio"], row["converged"], bool(row["warning"]))
    return row, res


def _ratio(e, length, floor):
    return float("nan") if e is None else e * length / floor


def flags(e_floor, sigma_ratio, converged, warned) -> str:
    out = ""
    if not e_floor <= 1.1:
        out += "F"
    if not 0.7 <= sigma_ratio <= 1.4:
        out += "S"
    if not converged:
        out += "C"
    if warned:
        out += "W"
    return out


CAMERA_HEADER = ("target", "σ_px", "e", "e/floor", "e/1.2533σ", "truth/σ", "truth/px", "σ̂/σ", "ΔL", "e_theory/floor",
                 "e_direct/floor", "chosen", "iters", "conv", "t (s)", "flags")


def camera_table(rows: list[dict]) -> str:
    return markdown_table(CAMERA_HEADER, ((
        r["kind"], f"{r['sigma_px']:g}", fmt(r["e"], ".2e"), fmt(r["e_over_floor"]), fmt(r["e_over_paper"]),
        fmt(r["truth_over_sigma"]), fmt(r["truth_over_px"]), fmt(r["sigma_ratio"]), fmt(r["length_error"], "+.2e"),
        fmt(r["e_theory_over_floor"]), fmt(r["e_direct_over_floor"]), r["chosen"], r["iterations"],
        "yes" if r["converged"] else "no", f"{r['wall_time_s']:.2f}", r["flags"] or "-") for r in rows))


def median(rows, key):
    vals = [r[key] for r in rows if r[key] is not None and not (isinstance(r[key], float) and math.isnan(r[key]))]
    return statistics.median(vals) if vals else float("nan")


def chord_cells(rows: list[dict]) -> list[dict]:
    cells = []
    for eta in ETAS:
        for sigma in SIGMAS:
            rs = [r for r in rows if r["eta"] == eta and r["sigma"] == sigma]
            if not rs:
                continue
            cell = dict(eta=eta, sigma=sigma, n=len(rs), converged=sum(r["converged"] for r in rs),
                        max_e_over_floor=max(r["e_over_floor"] for r in rs),
                        flags="".join(sorted(set("".join(r["flags"] for r in rs)))))
            for key in ("e", "e_over_floor", "e_over_paper", "truth_over_sigma", "sigma_ratio", "length_error",
                        "e_theory_over_floor", "e_direct_over_floor", "iterations", "wall_time_s"):
                cell[key] = median(rs, key)
            cell["flagged_seeds"] = ",".join(str(r["seed"]) for r in rs if r["flags"])
            cells.append(cell)
    return cells


CHORD_HEADER = ("eta", "σ", "n", "e", "e/floor", "max e/floor", "e/1.2533σ", "truth/σ", "σ̂/σ", "ΔL", "e_theory/floor",
                "e_direct/floor", "iters", "conv", "t (s)", "flags (seeds)")


def chord_table(cells: list[dict]) -> str:
    return markdown_table(CHORD_HEADER, ((
        f"{c['eta']:g}", f"{c['sigma']:g}", c["n"], fmt(c["e"], ".2e"), fmt(c["e_over_floor"]),
        fmt(c["max_e_over_floor"]), fmt(c["e_over_paper"]), fmt(c["truth_over_sigma"]), fmt(c["sigma_ratio"]),
        fmt(c["length_error"], "+.2e"), fmt(c["e_theory_over_floor"]), fmt(c["e_direct_over_floor"]),
        fmt(c["iterations"], ".0f"), f"{c['converged']}/{c['n']}", fmt(c["wall_time_s"], ".2f"),
        f"{c['flags']} ({c['flagged_seeds']})" if c["flags"] else "-") for c in cells))


def plot(path: Path, example, cam_rows: list[dict], chord_rows: list[dict], cells: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    target, res = example
    truth = target.meta["truth"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 6.2), gridspec_kw=dict(width_ratios=(1.0, 1.1)))
    curve = deformed_dense(res)
    nat = natural_shape(res.s.numpy(), res.kappa0.detach().numpy(), res.theta0, tuple(curve[0]))
    ax.plot(nat[:, 0], nat[:, 1], "--", color="tab:blue", lw=1.5, label="designed natural (unloaded) shape")
    ax.plot(truth["clean_dense"][:, 0], truth["clean_dense"][:, 1], "-", color="0.6", lw=4, label="true curve")
    ax.plot(curve[:, 0], curve[:, 1], "-", color="tab:green", lw=1.5,
            label=f"designed rod under gravity (eta={CAMERA_ETA:g})")
    ax.plot(target.points[:, 0], target.points[:, 1], ".", color="k", ms=2.5, label="measured points")
    ax.plot([curve[0, 0]], [curve[0, 1]], "ks", ms=6, label="clamp")
    ax.set_aspect("equal")
    ax.set_xlabel("x (unit polyline length)")
    ax.set_ylabel("y")
    row = next(r for r in cam_rows if r["kind"] == "letter_l" and r["sigma_px"] == 1.0)
    ax.set_title(f"(a) camera-like letter_l, sigma_px = 1: e/floor = {row['e_over_floor']:.3f}, "
                 f"truth/sigma = {row['truth_over_sigma']:.2f}", fontsize=10)
    ax.legend(loc="best", fontsize=8)

    labels, values, colors = [], [], []
    for r in cam_rows:
        labels.append(f"camera {r['kind']}, σ_px={r['sigma_px']:g}")
        values.append(r["e_over_floor"])
        colors.append("tab:purple" if r["sigma_px"] else "tab:orange")
    cam_n = len(labels)
    for c in cells:
        labels.append(f"chord eta={c['eta']:g}, σ={c['sigma']:g} (n={c['n']})")
        values.append(c["e_over_floor"])
        colors.append("tab:blue")
    y = np.arange(len(labels))[::-1]
    bx.scatter(values, y, c=colors, s=40, zorder=3)
    for i, c in enumerate(cells):  # individual seeds behind the median
        seeds = [r["e_over_floor"] for r in chord_rows if r["eta"] == c["eta"] and r["sigma"] == c["sigma"]]
        bx.scatter(seeds, np.full(len(seeds), y[cam_n + i]), s=10, color="tab:blue", alpha=0.35, zorder=2)
    bx.axvline(1.0, color="k", lw=1, label="1.0: as good as the true curve")
    bx.axvline(1.1, color="tab:red", lw=1, ls="--", label="1.1: flag threshold")
    bx.set_yticks(y)
    bx.set_yticklabels(labels, fontsize=8)
    bx.set_xlabel("e / floor  (mean point distance to the design / to the true curve)")
    bx.set_title("(b) e/floor per target: camera rows (orange σ_px=0, purple σ_px=1);\n"
                 "chord-protocol cells: median (large) and single seeds (small)", fontsize=10)
    bx.grid(axis="x", alpha=0.3)
    bx.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def provenance() -> str:
    """The commit the run used, and whether rodnet/ had uncommitted changes (others edit it concurrently)."""
    import subprocess

    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "rodnet"], capture_output=True, text=True,
                               check=True).stdout.split("\n")
    except (OSError, subprocess.CalledProcessError):
        return "git: unavailable"
    changed = [line[3:] for line in dirty if line.strip()]
    state = f", with uncommitted changes in {', '.join(changed)}" if changed else ", rodnet/ clean"
    return f"git HEAD {head}{state}"


def _eta_independent(rows: list[dict]) -> str:
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["sigma"], r["seed"]), []).append(r["e"])
    spread = [(max(es) - min(es)) / max(es) for es in groups.values() if len(es) > 1]
    same = sum(1 for x in spread if x <= 1e-6)
    worst = max(spread) if spread else float("nan")
    return f"{same} of {len(groups)} (sigma, seed) groups (to 1e-6 relative; largest spread {worst:.1e})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one seed per chord-protocol cell")
    ap.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 per chord-protocol cell (default 5)")
    ap.add_argument("--out", default="outputs", help="directory for real_data.md and real_data.csv")
    ap.add_argument("--figure", default=str(FIGURE), help=f"PNG path (default {FIGURE})")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    n_seeds = 1 if args.quick else args.seeds
    if n_seeds < 1:
        ap.error("--seeds must be >= 1")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    jobs = [("camera", kind, sp) for kind in KINDS for sp in SIGMA_PX]
    jobs += [("chord", (eta, sigma), seed) for eta in ETAS for sigma in SIGMAS for seed in range(n_seeds)]
    t_start = time.perf_counter()
    cam_rows, chord_rows, example = [], [], None
    for group, a, b in tqdm(jobs, desc="targets", file=sys.stderr):
        if group == "camera":
            t0 = time.perf_counter()
            target = camera_points(a, n_points=200, pixels=1000, sigma_px=b, seed=1)
            info = dict(target_time_s=time.perf_counter() - t0)
            row, res = score("camera", f"{a} sigma_px={b:g}", target, CAMERA_ETA, kind=a, sigma_px=b, seed=1,
                             **info)
            cam_rows.append(row)
            if a == "letter_l" and b == 1.0:
                example = (target, res)
        else:
            eta, sigma = a
            t0 = time.perf_counter()
            target = chord_protocol(b, sigma)
            info = dict(target_time_s=time.perf_counter() - t0)
            row, _ = score("chord", f"eta={eta:g} sigma={sigma:g} seed={b}", target, eta, kind="random",
                           sigma=sigma, seed=b, **info)
            chord_rows.append(row)
    total = time.perf_counter() - t_start
    cells = chord_cells(chord_rows)

    md = [
        "# rodnet on real-looking measured data",
        "",
        f"`python benchmarks/real_data.py{' --quick' if args.quick else ''}"
        f"{f' --seeds {args.seeds}' if not args.quick and args.seeds != 5 else ''}`; "
        f"{len(jobs)} designs in {total:.1f} s (torch threads = 1; {provenance()}). rodnet.design defaults; "
        "sigma, rod length "
        "and clamp angle are estimated by rodnet, never given. Column meanings: the module docstring of "
        "benchmarks/real_data.py (e/floor = 1: as good as the true curve on these points; e/1.2533σ at the noise "
        "is about 0.64 with nearest-point placement).",
        "",
        f"## Camera-like targets (n = 200 points, 1000 px, seed 1, eta = {CAMERA_ETA:g})",
        "",
        camera_table(cam_rows),
        "",
        f"## Paper's chord protocol (101 points, medians over seeds 0..{n_seeds - 1})",
        "",
        chord_table(cells),
        "",
        "flags: F e/floor > 1.1, S σ̂/σ outside 0.7-1.4, C not converged, W verify_design warning.",
    ]
    rows = cam_rows + chord_rows
    at_init = [r for r in rows if r["iterations"] == 0 and r["at_direct"]]
    design_time = sum(r["wall_time_s"] for r in rows)
    md += ["", "## Notes (computed from this run)", "",
           f"- {len(at_init)} of {len(rows)} designs stopped at iteration 0 with e == e_direct: the initial "
           "design (the direct baseline on the smooth fit) already met the discrepancy level, so the "
           "optimiser took no step; the theory baseline is far worse (e_theory/floor column).",
           f"- chord protocol: the same points (sigma, seed) give the same e for every eta in "
           f"{_eta_independent(chord_rows)} (when all do: the direct inverse reproduces the fitted shape "
           "at any eta, so eta changes kappa0, not the fit, and the eta rows differ only in time).",
           f"- design time (sum of wall_time_s) {design_time:.1f} s; building the targets "
           f"{sum(r['target_time_s'] for r in rows):.1f} s; whole run {total:.1f} s.",
           "- no comparison with an earlier rodnet version: that code is gone; only current numbers."]
    flagged = [r for r in rows if r["flags"]]
    if flagged:
        md += ["", "### Flagged targets", ""]
        for r in flagged:
            md.append(f"- {r['label']} [{r['flags']}]: e/floor {r['e_over_floor']:.3f}, σ̂/σ "
                      f"{fmt(r['sigma_ratio'])}, converged {r['converged']} ({r['stop_reason']}), "
                      f"iterations {r['iterations']}, chosen {r['chosen']}"
                      + (f", warning: {r['warning']}" if r["warning"] else ""))
    else:
        md += ["", "No target was flagged."]
    text = "\n".join(md) + "\n"
    print(text)
    (out / "real_data.md").write_text(text)

    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(out / "real_data.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, restval="")
        w.writeheader()
        w.writerows(rows)
    plot(Path(args.figure), example, cam_rows, chord_rows, cells)
    print(f"wrote {out / 'real_data.md'}, {out / 'real_data.csv'}, {args.figure}; total {total:.1f} s",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
