"""The noisiest target (issue 32 §1): the paper's noise-influence protocol at sigma = 0.003, through train.py.

    python benchmarks/noisiest.py                 # 30 noisy copies, about 6 minutes on one core
    python benchmarks/noisiest.py --seeds 5       # a quick look
    python benchmarks/noisiest.py --points F.txt --clean C.txt   # one file of your own (e.g. the paper's)

The question: on a random path at eta = 15 with 100 points, sigma = 0.003 on every coordinate of every point
(the first too) and sigma not given, does a run converge, estimate sigma, and land near the clean curve?

The protocol. The clean path is the paper's kind (its Sec. 5.1 generator, `rodnet.targets.random_target`:
theta(s) a random quintic with coefficients in [-10, 10], S = 1), 100 points at uniform s; seed `--path-seed`
(default 9: its bending grows from 4 to 75 per unit length towards the tip, the hardest of seeds 0-59 by
curvature that still leaves 3 points per radius). Each noisy copy k adds N(0, sigma^2) to every coordinate
(numpy default_rng(k)). The paper's released file of its noise figure is not in this repository; `--points`
runs it (or any points file) when you have it, with `--clean` for its truth.

Each copy is designed by `python scripts/train.py target=file target.path=F rod.eta=15` as a subprocess
(RODNET_FIGURE_WORKER=0, tensorboard.enabled=false, figures=false, one BLAS thread), and scored from what it
wrote, by `rodnet.score` (plain point-to-polyline distances on deformed_curve.csv, no code shared with the
design):
- exit: train.py's exit status (0 converged, 2 not converged);
- stop: metrics.json's stop_reason;
- σ̂/σ: metrics.json's sigma (estimated, in the file's units) over the true sigma;
- RMS/σ̂: the RMS distance from the measured points to the written curve over σ̂ (about 1 at the noise floor:
  the distance is the normal residual, one component of noise);
- e/σ: the mean of those distances over sigma (about 0.80 at the floor, docs/physics.md §5);
- truth/σ: the mean distance from the clean points to the written curve, over sigma; worst/σ: the largest.
Must hold (issue 32 §1): at least 29 of 30 exit 0, median σ̂/σ in 0.9-1.15, median truth <= 0.4 σ, worst truth
<= 0.7 σ. Writes docs/results/noisiest.md unless --no-write.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import fmt, markdown_table  # noqa: E402

from rodnet.score import distances, read_curve, read_points, score_run  # noqa: E402
from rodnet.targets import random_target  # noqa: E402

PAGE = ROOT / "docs" / "results" / "noisiest.md"
MUST = dict(exit0=29 / 30, sigma=(0.9, 1.15), median_truth=0.4, worst_truth=0.7)
# What was wrong before (commit 99decd2) and what changed; the figures are that commit's, measured with this
# script on a copy of its tree (`git archive 99decd2`), so they are text here, not recomputed.
DIAGNOSIS = """## What was wrong, and what changed

Before (commit 99decd2, `python benchmarks/noisiest.py --seeds 10` on a copy of that commit's tree): 5 of 10
copies exit 2 (no_decrease 4, rel_tol 1); median σ̂/σ 1.198 (0.885-2.401); median truth 0.410σ, worst 1.709σ.
Two causes, both in the smooth fit that places the points and estimates σ (`rodnet/targets/curvefit.py`):

1. **Feet on the wrong stretch.** The path's tip curls back past the rod (its bending grows to 75 per unit
   length). On copy 4 the fit put the feet of points 75-77 at s = 0.88, 0.887, 0.999 while their neighbours sit
   at 0.76-0.80: each is near some point of the curve, but on the other stretch. The design started from these
   stations made monotone, so points 78-88 were held at s >= 0.898-0.999; its feet move only by local Newton
   steps (`project_feet`), so they never came back. The design's RMS residual was 0.0102 against a level of
   0.0037, while the same written curve lies at an RMS distance of 0.0032 from the points (rodnet.score): its
   residuals were up to 11σ at points the curve passes within 1σ of. No Levenberg-Marquardt step decreased the
   loss (gradient cosine 0.19): a stall, and not a stationary one. Now the fit keeps every foot in the points'
   order (`in_order`: a foot more than 3 spacings from its neighbours' running median is put back between
   them, then re-projected), and the design starts from ordered feet too.
2. **The smoothing smooths the tip away.** The P-spline's one smoothing weight (robust GCV) is set by the whole
   curve; where the bending grows steeply towards the tip it oversmooths the tip: σ̂ = 2.29σ and 2.40σ on
   copies 5 and 9, with the design then stopping at once at that level, 1.0-1.7σ from the clean curve. It is
   the selection, not the start: started from the true curve's own angles the P-spline fit still ends at
   σ̂ = 1.6σ and 1.76σ on two such copies (path 12 copy 1, path 9 copy 9). Now short Legendre series
   (degrees 8 and 12, fourth-derivative penalty, which costs a smooth steep bend little) compete with the
   P-spline in every projected fit, from both starts, by the rule that already chose between the starts
   (`_best_fit`: the lowest σ̂, the shortest of those within 15 % of it, never a curve longer than the points'
   polyline); the P-spline keeps the near-corners of handwriting.

And one rule in the engine (`rodnet/inverse/optimizers.py`, docs/design.md §5): a Levenberg-Marquardt stall
(rel_tol, no_decrease) whose full Gauss-Newton step would lower the RMS residual by no more than the model's
resolution stops as `stationary`, converged, with its RMS residual over σ in the message; a stall that is not
stationary stays a stall and exits 2. No copy below stops there: 29 meet the discrepancy level, and copy 29's
stall is not stationary. What is left, copy 29: the feet of points 90-95 jumped as a block of six to the curled
tip (s = 1.002-1.005 of 1.005, against 0.894 for point 89 and 0.978-1.004 for points 96-99); a block that long
beside the tip's own points passes `in_order`'s running median of 7, so the design's RMS residual is 0.00571
against a level of 0.00404, while the curve it wrote lies at an RMS distance of 0.00327 from the points. A rule
on the order itself (a foot ahead of a later one by more than two spacings) would catch it; not done here.

The paper's released file of its noise figure is not in this repository; this page runs the paper's protocol on
the generator's path 9 instead. `--points F --clean C` runs any file.
"""


def run_train(points_file: Path, run_dir: Path, eta: float, extra: list[str]) -> int:
    """train.py on one points file, as a user runs it; returns its exit status."""
    env = dict(os.environ, RODNET_FIGURE_WORKER="0", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
               OPENBLAS_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    cmd = [sys.executable, str(ROOT / "scripts" / "train.py"), "target=file", f"target.path={points_file}",
           f"rod.eta={eta}", "tensorboard.enabled=false", "figures=false", f"hydra.run.dir={run_dir}", *extra]
    out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    if out.returncode not in (0, 2):
        raise RuntimeError(f"train.py failed ({out.returncode}) on {points_file}:\n{out.stderr[-3000:]}")
    return out.returncode


def case(name: str, points: np.ndarray, clean: np.ndarray | None, sigma: float, eta: float, work: Path,
         extra: list[str]) -> dict:
    """One design through train.py, scored from what it wrote."""
    path = work / f"{name}.txt"
    np.savetxt(path, points)
    run_dir = work / name
    t0 = time.perf_counter()
    code = run_train(path, run_dir, eta, extra)
    wall = time.perf_counter() - t0
    m = json.loads((run_dir / "metrics.json").read_text())
    sc = score_run(run_dir, read_points(path), clean=clean)
    d = distances(read_points(path), read_curve(run_dir))
    sig_hat = m.get("sigma")
    return dict(name=name, exit=code, stop=m["stop_reason"], converged=bool(m["converged"]),
                iters=m["iterations"], chosen=m.get("chosen"), sigma_hat=sig_hat,
                sigma_ratio=None if sig_hat is None else sig_hat / sigma,
                noise_std=None if clean is None else float(np.std(points - clean)),
                rms_over_sigma_hat=None if not sig_hat else float(np.sqrt(np.mean(d**2))) / sig_hat,
                e=sc["e"] / sigma, truth=None if clean is None else sc["truth"] / sigma,
                truth_max=None if clean is None else sc["truth_max"] / sigma,
                length=m.get("length"), wall=wall, message=m.get("message", ""))


def summary(rows: list[dict]) -> list[str]:
    """The must-hold lines, computed from the rows."""
    n = len(rows)
    ok = sum(r["exit"] == 0 for r in rows)
    sig = [r["sigma_ratio"] for r in rows if r["sigma_ratio"] is not None]
    tr = [r["truth"] for r in rows if r["truth"] is not None]
    med_sig = statistics.median(sig) if sig else math.nan
    med_tr = statistics.median(tr) if tr else math.nan
    worst = max(tr) if tr else math.nan
    lo, hi = MUST["sigma"]
    need = math.ceil(MUST["exit0"] * n - 1e-9)
    stops = {}
    for r in rows:
        stops[r["stop"]] = stops.get(r["stop"], 0) + 1
    return [f"- exit 0: {ok} of {n} (must: at least {need}) — {'holds' if ok >= need else 'FAILS'}",
            f"- median σ̂/σ: {med_sig:.3f} (must: {lo}-{hi}) — {'holds' if lo <= med_sig <= hi else 'FAILS'}",
            f"- median truth/σ: {med_tr:.3f} (must: <= {MUST['median_truth']}) — "
            f"{'holds' if med_tr <= MUST['median_truth'] else 'FAILS'}",
            f"- worst truth/σ: {worst:.3f} (must: <= {MUST['worst_truth']}) — "
            f"{'holds' if worst <= MUST['worst_truth'] else 'FAILS'}",
            "- stops: " + ", ".join(f"{k} {v}" for k, v in sorted(stops.items())),
            f"- wall time: {sum(r['wall'] for r in rows):.0f} s for {n} runs of train.py"]


def table(rows: list[dict]) -> str:
    head = ["copy", "exit", "stop", "iters", "chosen", "σ̂/σ", "RMS/σ̂", "e/σ", "truth/σ", "worst/σ", "length",
            "t (s)"]
    body = [[r["name"], r["exit"], r["stop"], r["iters"], r["chosen"], fmt(r["sigma_ratio"]),
             fmt(r["rms_over_sigma_hat"]), fmt(r["e"]), fmt(r["truth"]), fmt(r["truth_max"]), fmt(r["length"], ".4f"),
             fmt(r["wall"], ".1f")] for r in rows]
    return markdown_table(head, body)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=30, help="noisy copies 0..N-1 of the clean path")
    ap.add_argument("--path-seed", type=int, default=9, help="the clean random path (random_target's seed)")
    ap.add_argument("--n-points", type=int, default=100)
    ap.add_argument("--sigma", type=float, default=0.003)
    ap.add_argument("--eta", type=float, default=15.0)
    ap.add_argument("--points", help="one points file to design instead of the copies (x y columns)")
    ap.add_argument("--clean", help="its clean points (x y), for the truth")
    ap.add_argument("--no-write", action="store_true", help="print only; leave docs/results/noisiest.md")
    ap.add_argument("overrides", nargs="*", help="extra train.py overrides for every run")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if args.points:
            clean = read_points(args.clean) if args.clean else None
            rows.append(case(Path(args.points).stem, read_points(args.points), clean, args.sigma, args.eta, work,
                             args.overrides))
        else:
            clean = random_target(seed=args.path_seed, n_points=args.n_points).points
            for k in range(args.seeds):
                pts = clean + args.sigma * np.random.default_rng(k).standard_normal(clean.shape)
                rows.append(case(f"copy{k}", pts, clean, args.sigma, args.eta, work, args.overrides))
                r = rows[-1]
                print(f"{r['name']}: exit {r['exit']} {r['stop']} σ̂/σ {fmt(r['sigma_ratio'])} "
                      f"truth/σ {fmt(r['truth'])} ({r['wall']:.1f} s)", flush=True)
    what = (f"`{args.points}`" if args.points else
            f"random path seed {args.path_seed}, {args.n_points} points, {args.seeds} noisy copies")
    cmd = "python benchmarks/noisiest.py" + ("" if args.seeds == 30 else f" --seeds {args.seeds}") + (
        "" if args.path_seed == 9 else f" --path-seed {args.path_seed}") + "".join(f" {o}" for o in args.overrides)
    lines = ["# The noisiest target: the paper's noise protocol at σ = 0.003, through train.py", "",
             "Does a run on the paper's random path at η = 15 (100 points, σ = 0.003 on every coordinate, σ not "
             "given) converge, estimate σ and land near the clean curve? (issue 32 §1)", "",
             f"Regenerate: `{cmd}` (the module docstring says how each column is computed; every figure is scored "
             "by `rodnet.score` from the deformed_curve.csv that train.py wrote, in the file's coordinates). "
             f"Measured on this project's 2-core CPU, one thread; {what}, η = {args.eta:g}, σ = {args.sigma:g}; "
             f"{time.perf_counter() - t0:.0f} s in all.", "", "## Must hold", "", *summary(rows), "",
             DIAGNOSIS, "## Each copy", "", table(rows), ""]
    text = "\n".join(lines)
    print(text)
    if not args.no_write and not args.points:
        PAGE.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
