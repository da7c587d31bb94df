"""Reproduce the paper's Fig. error grid in one batched job: python benchmarks/reproduce_paper.py [--quick]

The question: Does rodnet's default design beat the paper's released errors on its Fig. error grid?
The answer's page: docs/results/paper.md;
its tables are what this script prints (rerun it, paste them there).

eta in {5, 10, 15} x sigma in {0.0005, 0.001, 0.0015, 0.002, 0.003} x 10 seeded random targets (the paper's
generator: theta a random degree-5 polynomial, coefficients in [-10, 10], S = 1, 101 points) = 150 targets,
all designed together by one `rodnet.design` call (batched Levenberg-Marquardt, Legendre degree 14, direct
init, discrepancy-principle stop with each target's sigma, rel_tol 1e-6, verified). --quick: 2 seeds (30).

Protocol (primary): arc_length="known": the points carry the generator's exact arc lengths s_i, placement
fixed, rod length S = 1 known. Its floor is E[e] = 1.2533 sigma (docs/physics.md §6). The chord protocol
(`arc_length="chord-known-length"`, placement "project", floor ~0.80 sigma): see benchmarks/noise_suite.py
--protocol chord. The paper itself used chord-length s and the
inflated chord length as S (docs/physics.md §5).

Per cell: e_theory, e_direct (baselines), e_opt as mean +- std, median e_opt / (1.2533 sigma), failures, next
to the paper's released numbers. Writes outputs/paper/error_grid.{md,csv,png}; --extra also runs the noise,
model and pattern figures with single-target `rodnet.design` (outputs/paper/extra.md).
"""

# ruff: noqa: E402 (the BLAS thread setting below must precede the numpy and torch imports)
from __future__ import annotations

import os

# one BLAS thread, set before numpy loads: numpy's lstsq (theta fits, baselines) on small matrices
# slows down several-fold when its BLAS threads contend for the 2 cores with torch's
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import csv
import math
import statistics
import sys
import time
from pathlib import Path

import torch

ETAS = (5.0, 10.0, 15.0)
SIGMAS = (0.0005, 0.001, 0.0015, 0.002, 0.003)
FLOOR = math.sqrt(math.pi / 2)  # E[e] / sigma of the clean curve against points at exact arc length

# The authors' released results for the random-target study (their Fig. error), copied from the project's
# physics notes (docs/physics.md §6.3): (n kept, e_opt mean, e_opt std, e_theory mean) per (eta, sigma).
# Failed runs are absent from their files; the cell (5, 0.003) has no released result.
PAPER = {
    (5.0, 0.0005): (10, 0.00216, 0.00102, 0.103), (10.0, 0.0005): (9, 0.00254, 0.00297, 0.072),
    (15.0, 0.0005): (8, 0.00146, 0.00054, 0.058), (5.0, 0.001): (11, 0.00307, 0.00093, 0.105),
    (10.0, 0.001): (9, 0.00354, 0.00071, 0.125), (15.0, 0.001): (8, 0.00350, 0.00068, 0.055),
    (5.0, 0.0015): (9, 0.00476, 0.00149, 0.126), (10.0, 0.0015): (9, 0.00763, 0.01052, 0.166),
    (15.0, 0.0015): (8, 0.00949, 0.01118, 0.168), (5.0, 0.002): (18, 0.00896, 0.00375, 0.173),
    (10.0, 0.002): (11, 0.00884, 0.00198, 0.209), (15.0, 0.002): (9, 0.00788, 0.00333, 0.093),
    (10.0, 0.003): (3, 0.01395, 0.00269, 0.199), (15.0, 0.003): (4, 0.01448, 0.00395, 0.258),
}


def _ms(values):
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return "-", math.nan, math.nan
    m = statistics.fmean(vals)
    sd = statistics.stdev(vals) if len(vals) > 1 else 0.0
    return f"{m:.5f} ± {sd:.5f}", m, sd


def error_grid(seeds: int, out: Path, max_iter: int, rel_tol: float = 1e-6) -> dict:
    from rodnet import design
    from rodnet.targets import make_target, measure

    cases = [(eta, sig, seed) for eta in ETAS for sig in SIGMAS for seed in range(seeds)]
    targets = [measure(make_target("random", seed=seed), sigma=sig, seed=seed, arc_length="known")
               for _, sig, seed in cases]
    t0 = time.perf_counter()
    res = design(targets, [c[0] for c in cases], n_nodes=201, max_iter=max_iter, rel_tol=rel_tol,
                 surrogate_options=dict(degree=14))
    wall = time.perf_counter() - t0
    print(f"{len(cases)} designs in {wall:.1f} s", flush=True)
    rows = []
    for (eta, sig, seed), r in zip(cases, res.rows()):
        r = {k: v for k, v in r.items() if k != "eta"}
        rows.append(dict(eta=eta, sigma=sig, seed=seed, **r, ratio=r["e"] / (FLOOR * sig)))
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "error_grid_cases.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    cells, beats, compared = [], 0, 0
    for eta in ETAS:
        for sig in SIGMAS:
            rs = [r for r in rows if r["eta"] == eta and r["sigma"] == sig]
            ok = [r for r in rs if not r["failed"]]
            s_opt, m_opt, sd_opt = _ms([r["e"] for r in ok])
            s_th, _, _ = _ms([r["e_theory"] for r in rs])
            s_di, _, _ = _ms([r["e_direct"] for r in rs])
            med = statistics.median(r["ratio"] for r in ok) if ok else math.nan
            p = PAPER.get((eta, sig))
            beat = None if p is None else m_opt < p[1]
            compared += p is not None
            beats += bool(beat)
            cells.append(dict(eta=eta, sigma=sig, n=len(rs), failed=len(rs) - len(ok),
                              not_converged=sum(not r["converged"] for r in rs), e_theory=s_th, e_direct=s_di,
                              e_opt=s_opt, e_opt_mean=m_opt, e_opt_std=sd_opt, median_ratio=med,
                              max_ratio=max((r["ratio"] for r in ok), default=math.nan),
                              paper_n=p[0] if p else None, paper_e_opt=f"{p[1]:.5f} ± {p[2]:.5f}" if p else "-",
                              paper_e_opt_mean=p[1] if p else None, paper_e_theory=p[3] if p else None,
                              beats_paper=beat))
    with open(out / "error_grid.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(cells[0]))
        w.writeheader()
        w.writerows(cells)
    lines = [f"Fig. error grid: {len(cases)} targets in one `rodnet.design` call, {wall:.1f} s wall "
             f"({wall / len(cases) * 1e3:.0f} ms per case; set-up, baselines and verification included); "
             f"{torch.get_num_threads()} thread(s). Protocol: known arc length, placement fixed, S = 1. "
             f"Failures: {res.n_failed}; not converged: {sum(not r.converged for r in res)}. "
             f"Unstable or not reached by loading: {sum(r.stable is False or r.reached is False for r in res)}. "
             f"e_opt below the paper's mean in {beats} of {compared} cells with a released number.", "",
             "| η | σ | n | failed | e_theory | e_direct | e_opt | median e_opt/1.2533σ | max | paper e_opt (n) "
             "| paper e_theory | beats paper |", "|" + "---|" * 12]
    for c in cells:
        lines.append(f"| {c['eta']:g} | {c['sigma']:g} | {c['n']} | {c['failed']} | {c['e_theory']} | "
                     f"{c['e_direct']} | {c['e_opt']} | {c['median_ratio']:.3f} | {c['max_ratio']:.3f} | "
                     f"{c['paper_e_opt']} ({c['paper_n'] or '-'}) | {c['paper_e_theory'] or '-'} | "
                     f"{'-' if c['beats_paper'] is None else ('yes' if c['beats_paper'] else 'no')} |")
    (out / "error_grid.md").write_text("\n".join(lines) + "\n")
    _plot(cells, out / "error_grid.png")
    print("\n".join(lines))
    return dict(wall=wall, cases=len(cases), failed=res.n_failed, beats=beats, compared=compared, cells=cells)


def _plot(cells, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, len(ETAS), figsize=(4 * len(ETAS), 3.4), sharey=True)
    x = np.arange(len(SIGMAS))
    for ax, eta in zip(axes, ETAS):
        cs = [c for c in cells if c["eta"] == eta]
        ours = [c["e_opt_mean"] for c in cs]
        ours_sd = [c["e_opt_std"] for c in cs]
        paper = [c["paper_e_opt_mean"] or np.nan for c in cs]
        ax.bar(x - 0.2, paper, 0.4, label="paper e_opt", color="tab:gray")
        ax.bar(x + 0.2, ours, 0.4, yerr=ours_sd, label="rodnet e_opt", color="tab:blue", capsize=2)
        ax.plot(x, [FLOOR * s for s in SIGMAS], "k--", lw=1, label="1.2533σ floor")
        ax.set_xticks(x, [f"{s:g}" for s in SIGMAS])
        ax.set_xlabel("σ")
        ax.set_title(f"η = {eta:g}")
    axes[0].set_ylabel("e")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def extra_figures(out: Path) -> None:
    """Noise influence, model influence and pattern/UCLA figures with the single-target design.

    Letters here are the package's generated letters (no camera), measured at known arc length; the paper's
    UCLA letters were camera-captured, so their numbers are context, not a like-for-like reference.
    """
    from rodnet import design
    from rodnet.baselines import evaluate_e, theory_inverse
    from rodnet.targets import make_target, measure

    def run(target, eta):
        """rodnet's default design (direct init); if it does not converge, the paper's theory init as well."""
        r = design(target, eta, max_iter=50, verify=False, baselines=False)
        if r.converged:
            return r, "direct"
        r2 = design(target, eta, max_iter=50, init="theory", verify=False, baselines=False)
        r2.wall_time_s += r.wall_time_s
        return (r2, "direct ✗ → theory") if r2.e < r.e else (r, "direct ✗, theory ✗")

    lines = ["| figure | target | η | σ | e_opt | e_clean | converged | init | time s | paper |", "|" + "---|" * 10]
    paper_noise = {0.0: 0.00009, 0.001: 0.0031, 0.0015: 0.0040, 0.002: 0.0126, 0.003: 0.0150}
    base = make_target("letter_a")
    for sig, ref in paper_noise.items():
        t = measure(base, sigma=sig, seed=0, arc_length="known")
        r, how = run(t, 15.0)
        lines.append(f"| noise | letter_a | 15 | {sig:g} | {r.e:.5f} | {r.e_clean:.5f} | {r.converged} | {how} | "
                     f"{r.wall_time_s:.1f} | {ref} (random path) |")
    t = measure(make_target("random", seed=0), sigma=0.001, seed=0, arc_length="known")
    for deg in (6, 11, 16):
        ev = evaluate_e(theory_inverse(t, 10.0, degree=deg, n_nodes=201), t, 10.0)
        lines.append(f"| model (theory θ-fit degree {deg}) | random 0 | 10 | 0.001 | {ev.e:.5f} | "
                     f"{ev.e_clean:.5f} | {ev.converged} | - | - | - |")
    paper_pat = {("circle", 15.0): "0.0034", ("spiral", 15.0): "0.0038", ("cross", 5.0): "0.0062–0.0081"}
    runs = [(name, eta, {}) for name in ("circle", "spiral", "cross") for eta in ETAS]
    runs += [("cross", 5.0, dict(rotation=k * math.pi / 2)) for k in (1, 2, 3)]  # the paper's four rotations
    for name, eta, params in runs:
        tt = measure(make_target(name, **params), sigma=0.002, seed=0, arc_length="known")
        r, how = run(tt, eta)
        label = name + (f" rot {params['rotation']:.2f}" if params else "")
        lines.append(f"| pattern | {label} | {eta:g} | 0.002 | {r.e:.5f} | {r.e_clean:.5f} | {r.converged} | "
                     f"{how} | {r.wall_time_s:.1f} | {paper_pat.get((name, eta), '-')} |")
    paper_ucla = {"u": (0.0004, 0.0005, 0.0008), "c": (0.0001, 0.0025, 0.0017), "l": (0.0010, 0.0008, 0.0007),
                  "a": (0.0021, 0.0021, 0.0021)}
    for letter, refs in paper_ucla.items():
        for eta, ref in zip(ETAS, refs):
            tt = make_target(f"letter_{letter}")
            r, how = run(tt, eta)
            ec = f"{r.e_clean:.5f}" if r.e_clean is not None else "-"
            lines.append(f"| UCLA | letter_{letter} | {eta:g} | 0 | {r.e:.5f} | {ec} | {r.converged} | {how} | "
                         f"{r.wall_time_s:.1f} | {ref} |")
    (out / "extra.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--quick", action="store_true", help="2 seeds per cell (30 targets) instead of --seeds")
    ap.add_argument("--max-iter", type=int, default=50)
    ap.add_argument("--rel-tol", type=float, default=1e-6, help="per-rod stop on the relative loss decrease")
    ap.add_argument("--out", default="outputs/paper")
    ap.add_argument("--extra", action="store_true", help="also the noise, model and pattern/UCLA figures")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    torch.set_default_dtype(torch.float64)
    out = Path(args.out)
    summary = error_grid(2 if args.quick else args.seeds, out, args.max_iter, args.rel_tol)
    if args.extra:
        extra_figures(out)
    return 0 if summary["failed"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
