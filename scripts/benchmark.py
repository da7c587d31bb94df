"""Accuracy vs time: python scripts/benchmark.py [quick=true] [axes=[solver,batch]] (Hydra; configs/benchmark.yaml)

A fixed seeded suite, one function per axis, all rows in one table (axis, setting, target, time_s, error,
error_kind):
- solver: rk4 on N nodes and dopri5 at rtol; error = max |Gamma(s_i) - Gamma_ref(s_i)| at 101 points against
  dopri5 rtol 1e-12 on a fine grid (same smooth kappa0(s), cold solves);
- gradient: d L / d phi for L = sum c_i . Gamma(s_i) (fixed random c) w.r.t. P Legendre coefficients of
  kappa0, by each method on the design grid; error = relative 2-norm error against central differences on
  the fine reference grid (what the gradient should be) and on the same grid (the method's own exactness);
- optimizer: `rodnet.design` with each optimiser from the paper's theory init on the suite targets (the paper
  preset with its own stopping rule, the others with the discrepancy principle); error = final e (e_clean
  alongside); plus rodnet's cheapest settings from the direct init (Gauss-Newton at N = 51, degree 10;
  `design_batch` per case);
- surrogate: Gauss-Newton with Legendre degrees and small MLPs; error = final e;
- batch: cold forward solves of B rods at once; time per rod (no error: each rod is the same solve);
- engine: what a design costs in units of one cold forward solve (B = 1, eta = 10, N = 201), measured in the
  same run: the default design of one target, a 190-point chord-length target as a traced photo gives, the
  paper's 150-target grid in one call, and many random targets in one call (time per target), each with the
  default settings and with the baselines and verification off ("lean").
Writes results.csv, results.md and pareto.png into the run directory (out_dir, default: Hydra's run dir).
Timings are wall-clock, best of `repeats`. The headline ranks designs by e_clean (the distance to the true
curve) where the truth is known: ranking by e against the noisy points would reward fitting the noise.
"""

# ruff: noqa: E402 (the BLAS thread setting below must precede the numpy and torch imports)
from __future__ import annotations

import os

# one BLAS thread, set before numpy loads: numpy's lstsq (theta fits, baselines) on small matrices
# slows down several-fold when its BLAS threads contend for the 2 cores with torch's
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import csv
import logging
import math
import time
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

import rodnet
from rodnet.gradients import deformed_curve, hermite_curve
from rodnet.surrogates import legendre_features
from rodnet.targets import make_target, measure
from rodnet.targets.synthetic import camera_points

# the benchmark's smooth kappa0(s): Legendre coefficients on u = 2 s - 1 (S = 1)
PHI = torch.tensor([2.0, -3.0, 1.5, 1.0, -0.5, 0.3, -0.2, 0.1, 0.05, -0.05], dtype=torch.float64)
REFERENCE = rodnet.SolverOptions(method="dopri5", rtol=1e-12, atol=1e-14)


def _best(fn, repeats: int):
    """Best wall time of `repeats` calls after one untimed warm-up call (TorchScript compiles on first use)."""
    fn()
    best, out = math.inf, None
    for _ in range(max(1, repeats)):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def _kappa_nodes(phi: torch.Tensor, n: int) -> torch.Tensor:
    """kappa0 (N,) (or (N, B) for phi (B, P)) on N uniform nodes over [0, 1] from Legendre coefficients."""
    s = torch.linspace(0.0, 1.0, n, dtype=torch.float64)
    return legendre_features(2 * s - 1, phi.shape[-1] - 1) @ (phi.mT if phi.ndim == 2 else phi)


def _curve(sol, s_q):
    h = float(sol.s[1] - sol.s[0])
    return hermite_curve(h, sol.x, sol.y, sol.theta, s_q.expand(sol.x.shape[0], -1))


def _row(axis, setting, time_s, error, kind, target="-", **extra):
    return dict(axis=axis, setting=setting, target=target, time_s=time_s, error=error, error_kind=kind,
                e_clean=extra.get("e_clean"), iterations=extra.get("iterations"), converged=extra.get("converged"),
                time_per_rod_s=extra.get("time_per_rod_s"), cold_solves=extra.get("cold_solves"),
                cold_solves_per_target=extra.get("cold_solves_per_target"))


def solver_axis(cfg) -> list[dict]:
    c = cfg.solver
    scene = rodnet.Scene(eta=float(c.eta))
    s_q = torch.linspace(0.0, 1.0, int(c.n_query))[None]
    phi = PHI[:6]
    ref = _curve(rodnet.solve(_kappa_nodes(phi, c.reference_nodes)[None], scene, options=REFERENCE), s_q)
    runs = [(f"rk4 N={n}", n, rodnet.SolverOptions()) for n in c.rk4_nodes]
    runs += [(f"dopri5 rtol={r:g} N={c.dopri5_nodes}", c.dopri5_nodes,
              rodnet.SolverOptions(method="dopri5", rtol=float(r), atol=float(r) * 1e-2)) for r in c.dopri5_rtol]
    rows = []
    for label, n, opts in runs:
        kappa = _kappa_nodes(phi, int(n))[None]
        t, sol = _best(lambda k=kappa, o=opts: rodnet.solve(k, scene, options=o), cfg.repeats)
        err = float((_curve(sol, s_q) - ref).norm(dim=-1).max())
        rows.append(_row("solver", label, t, err, "forward max |dGamma| (m)", converged=bool(sol.converged.all())))
    return rows


def _loss_fd(phi, scene, s_q, cot, n, opts, eps=1e-5):
    p = phi.shape[0]
    bumps = torch.eye(p) * eps
    phis = torch.cat((phi + bumps, phi - bumps))
    kappa = (legendre_features(2 * torch.linspace(0, 1, n) - 1, p - 1) @ phis.T).T
    sol = rodnet.solve(kappa, scene, options=opts)
    loss = (_curve(sol, s_q) * cot).sum((1, 2))
    return (loss[:p] - loss[p:]) / (2 * eps)


def gradient_axis(cfg) -> list[dict]:
    c = cfg.gradient
    scene = rodnet.Scene(eta=float(c.eta))
    s_q = torch.linspace(0.0, 1.0, 101)[None]
    cot = torch.randn(1, 101, 2, generator=torch.Generator().manual_seed(0))
    phi0 = PHI[:int(c.n_params)].clone()
    ref = _loss_fd(phi0, scene, s_q, cot, int(c.reference_nodes), REFERENCE)
    same = _loss_fd(phi0, scene, s_q, cot, int(c.n_nodes), rodnet.SolverOptions())  # the discrete derivative
    basis = legendre_features(2 * torch.linspace(0, 1, int(c.n_nodes)) - 1, phi0.shape[0] - 1)
    sol0 = rodnet.solve((basis @ phi0)[None], scene)
    rows = []
    for m in c.methods:
        def run(m=m):
            phi = phi0.clone().requires_grad_(True)
            curve = deformed_curve((basis @ phi)[None], scene, s_q, gradient=m, init=sol0)
            (curve * cot).sum().backward()
            return phi.grad
        t, g = _best(run, cfg.repeats)
        rows.append(_row("gradient", f"{m} (rk4 N={c.n_nodes})", t, float((g - ref).norm() / ref.norm()),
                         "gradient rel. error vs fine FD"))
        rows.append(_row("gradient", f"{m} (rk4 N={c.n_nodes})", t, float((g - same).norm() / same.norm()),
                         "gradient rel. error vs same-grid FD"))
    return rows


def _suite(cfg, patterns: bool = True):
    s = cfg.suite
    out = [(f"random seed {k}", measure(make_target("random", seed=int(k)), sigma=float(s.sigma), seed=int(k),
                                         arc_length="known")) for k in s.seeds]
    if patterns:
        out += [(p, measure(make_target(p), sigma=float(s.sigma), seed=0, arc_length="known")) for p in s.patterns]
    return out


def _design_row(axis, setting, name, target, eta, **kw):
    t0 = time.perf_counter()
    try:
        r = rodnet.design(target, eta, verify=False, baselines=False, **kw)
    except (RuntimeError, ValueError) as err:
        return _row(axis, setting, time.perf_counter() - t0, math.nan, f"failed: {err}"[:60], target=name,
                    converged=False)
    return _row(axis, setting, time.perf_counter() - t0, r.e, "design e", target=name, e_clean=r.e_clean,
                iterations=r.iterations, converged=r.converged)


def optimizer_axis(cfg) -> list[dict]:
    c, eta = cfg.optimizer, float(cfg.suite.eta)
    rows = []
    suite = _suite(cfg)
    for name, target in suite:
        for opt in c.names:
            # the paper preset is the paper's Algorithm 1: theory init, its own stopping rule (no discrepancy)
            disc = None if opt == "paper" else 1.0
            rows.append(_design_row("optimizer", f"{opt} (init {c.init}, poly 14, N={c.n_nodes})", name, target,
                                    eta, optimizer=opt, init=c.init, discrepancy=disc,
                                    max_iter=int(c.max_iter[opt]), n_nodes=int(c.n_nodes)))
        if c.fast:
            rows.append(_design_row("optimizer", "gauss_newton (init direct, poly 10, N=51)", name, target, eta,
                                    optimizer="gauss_newton", max_iter=int(c.max_iter.gauss_newton), n_nodes=51,
                                    surrogate_options=dict(degree=10)))
    if c.fast:
        rows += [_design_row("optimizer", "gauss_newton (init direct, defaults)", name, target, eta)
                 for name, target in suite]
        rnd = [(n, t) for n, t in suite if n.startswith("random")]
        t0 = time.perf_counter()
        res = rodnet.design([t for _, t in rnd], eta, verify=False, baselines=False)
        per = (time.perf_counter() - t0) / len(rnd)
        for (name, _), r in zip(rnd, res):  # amortised: the batch's wall time / B
            rows.append(_row("optimizer", f"gauss_newton (init direct, defaults) B={len(rnd)} per case", per, r.e,
                             "design e", target=name, e_clean=r.e_clean, iterations=r.iterations,
                             converged=r.converged))
    return rows


def surrogate_axis(cfg) -> list[dict]:
    c, eta = cfg.surrogate, float(cfg.suite.eta)
    rows = []
    for name, target in _suite(cfg, patterns=False):
        for d in c.poly_degrees:
            rows.append(_design_row("surrogate", f"poly degree {d}", name, target, eta, optimizer=c.optimizer,
                                    max_iter=int(c.max_iter), surrogate_options=dict(degree=int(d))))
        for m in c.mlp:
            rows.append(_design_row("surrogate", f"mlp {m.width}x{m.depth}", name, target, eta, surrogate="mlp",
                                    optimizer=c.optimizer, max_iter=int(c.max_iter),
                                    surrogate_options=dict(width=int(m.width), depth=int(m.depth))))
    return rows


def batch_axis(cfg) -> list[dict]:
    c = cfg.batch
    scene = rodnet.Scene(eta=float(c.eta))
    g = torch.Generator().manual_seed(0)
    rows = []
    for b in c.sizes:
        phi = PHI[:6] * (1 + 0.2 * (torch.rand(int(b), 6, generator=g) - 0.5))
        kappa = _kappa_nodes(phi, int(c.n_nodes)).T.contiguous()
        t, sol = _best(lambda k=kappa: rodnet.solve(k, scene), cfg.repeats if b <= 256 else 1)
        rows.append(_row("batch", f"B={b} (rk4 N={c.n_nodes}, cold)", t, math.nan, "none",
                         converged=bool(sol.converged.all()), time_per_rod_s=t / int(b)))
    return rows


def engine_axis(cfg) -> list[dict]:
    """Design time over the time of one cold forward solve (B = 1, eta = 10, N = 201), all in this run."""
    c = cfg.engine
    unit, _ = _best(lambda: rodnet.solve(torch.zeros(1, 201), rodnet.Scene(eta=10.0)), max(cfg.repeats, 5))
    rows = [_row("engine", "one cold forward solve (B=1, eta=10, N=201)", unit, math.nan, "none",
                 cold_solves=1.0)]
    photo = camera_points("letter_l", n_points=190, pixels=int(c.photo_pixels), sigma_px=float(c.photo_sigma_px),
                          seed=0)
    one = measure(make_target("random", seed=0), sigma=float(c.sigma), seed=0)
    cases = [("default design, one target", "random seed 0", [one], False),
             ("190-point chord-length target (camera-like)", "camera letter_l", [photo], False),
             (f"paper grid: {15 * int(c.grid_seeds)} targets in one call", "paper grid", _paper_grid(int(c.grid_seeds)),
              True),
             (f"{int(c.many)} random targets in one call", "random", [
                 measure(make_target("random", seed=1000 + k), sigma=float(c.sigma), seed=k)
                 for k in range(int(c.many))], True)]
    for label, name, targets, batched in cases:
        etas = [t.eta or 10.0 for t in targets] if batched else 10.0
        for mode, kw in (("defaults", {}), ("lean: baselines and verify off", dict(baselines=False, verify=False))):
            reps = 1 if len(targets) > 1 else cfg.repeats
            t, res = _best(lambda ts=targets, e=etas, k=kw: rodnet.design(ts if batched else ts[0], e, **k), reps)
            res = res if batched else [res]
            per = t / len(targets)
            e_clean = [r.e_clean for r in res if r.e_clean is not None]
            rows.append(_row("engine", f"{label} ({mode})", t, float(np.median([r.e for r in res])), "design e",
                             target=name, e_clean=float(np.median(e_clean)) if e_clean else None,
                             iterations=max(r.iterations for r in res), converged=sum(r.converged for r in res),
                             time_per_rod_s=per, cold_solves=t / unit, cold_solves_per_target=per / unit))
    return rows


def _paper_grid(seeds: int) -> list:
    """The paper's random-target grid (benchmarks/reproduce_paper.py), eta in target.eta."""
    out = []
    for eta in (5.0, 10.0, 15.0):
        for sig in (0.0005, 0.001, 0.0015, 0.002, 0.003):
            for seed in range(seeds):
                t = measure(make_target("random", seed=seed), sigma=sig, seed=seed)
                t.eta = eta
                out.append(t)
    return out


AXES = {"solver": solver_axis, "gradient": gradient_axis, "optimizer": optimizer_axis, "surrogate": surrogate_axis,
        "batch": batch_axis, "engine": engine_axis}


def _fmt(v):
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:.4g}"
    return "-" if v is None else str(v)


def highlights(rows) -> list[str]:
    """The engine's cost in cold solves; the paper preset's accuracy and time per target, and the cheapest design
    at least as accurate, ranked by e_clean (distance to the true curve) where the truth is known."""
    out = []
    for r in rows:
        if r["axis"] == "engine" and r["cold_solves"] is not None and r["error_kind"] != "none":
            per = r["cold_solves_per_target"]
            out.append(f"engine: {r['setting']}: {r['time_s']:.3f} s = {r['cold_solves']:.3g} cold solves"
                       + (f" ({per:.3g} per target)" if abs(per - r["cold_solves"]) > 1e-12 else ""))
    for p in [r for r in rows if r["axis"] == "optimizer" and r["setting"].startswith("paper")]:
        key = "e_clean" if p["e_clean"] is not None else "error"
        same = [r for r in rows if r["target"] == p["target"] and r["error_kind"] == "design e" and r is not p
                and r[key] is not None and r[key] <= p[key]]
        if not same:
            out.append(f"{p['target']}: paper preset {key} = {p[key]:.3g} in {p['time_s']:.2f} s; nothing else "
                       f"reached it")
            continue
        best = min(same, key=lambda r: r["time_s"])
        out.append(f"{p['target']}: paper preset {key} = {p[key]:.3g} (e = {p['error']:.4g}) in {p['time_s']:.2f} s; "
                   f"cheapest with {key} at least as small: {best['setting']}, {key} = {best[key]:.3g} "
                   f"(e = {best['error']:.4g}) in {best['time_s']:.3f} s ({p['time_s'] / best['time_s']:.0f}x faster)")
    return out


def write(rows, out: Path, notes: list[str]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "results.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(_fmt(r[k]) for k in cols) + " |" for r in rows]
    (out / "results.md").write_text("\n".join(notes + [""] + lines) + "\n")
    pareto(rows, out / "pareto.png")


def pareto(rows, path: Path) -> None:
    """One panel: each design setting's median wall time against its median e_clean over the suite targets,
    labelled in place, with the Pareto front (no other setting both faster and closer to the truth)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    designs = [r for r in rows if r["error_kind"] == "design e" and r["axis"] in ("optimizer", "surrogate")
               and r["e_clean"] is not None and math.isfinite(r["time_s"])]
    points = []
    for setting in dict.fromkeys(r["setting"] for r in designs):
        rs = [r for r in designs if r["setting"] == setting]
        points.append((setting, float(np.median([r["time_s"] for r in rs])),
                       float(np.median([r["e_clean"] for r in rs])), rs[0]["axis"]))
    fig = Figure(figsize=(10, 6.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    colours = {"optimizer": "tab:blue", "surrogate": "tab:orange"}
    placed: list[tuple[float, float]] = []
    for setting, t, e, axis in sorted(points, key=lambda p: (p[2], p[1])):
        ax.loglog(t, e, "o", color=colours[axis], ms=6)
        # stack the labels of points that sit close together (same accuracy, similar time)
        near = sum(abs(math.log10(t / t2)) < 0.35 and abs(math.log10(e / e2)) < 0.08 for t2, e2 in placed)
        placed.append((t, e))
        ax.annotate(setting, (t, e), fontsize=7, xytext=(5, 2 + 12 * near),
                    textcoords="offset points", arrowprops=dict(arrowstyle="-", lw=0.4) if near else None)
    front, best = [], math.inf
    for setting, t, e, _ in sorted(points, key=lambda p: p[1]):
        if e < best:
            front.append((t, e))
            best = e
    if front:
        ax.loglog(*zip(*front), "k--", lw=0.8, label="Pareto front")
    for axis, colour in colours.items():
        ax.plot([], [], "o", color=colour, label=f"{axis} axis")
    ax.set_xlabel("wall time per design (s, median over the suite targets)")
    ax.set_ylabel("e_clean: mean distance to the true curve / S (median)")
    ax.set_title("Design accuracy against time (lower left is better)")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(True, which="major", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def run(cfg: DictConfig, root: Path) -> list[dict]:
    if cfg.quick:
        cfg = OmegaConf.merge(cfg, cfg.quick_overrides)
    torch.set_num_threads(int(cfg.threads))
    logging.getLogger("rodnet").setLevel(logging.WARNING)
    torch.set_default_dtype(torch.float64)
    unknown = [a for a in cfg.axes if a not in AXES]
    if unknown:
        raise ValueError(f"axes {unknown} unknown; expected some of {sorted(AXES)}")
    rows, t0 = [], time.perf_counter()
    for axis in cfg.axes:
        ta = time.perf_counter()
        new = AXES[axis](cfg)
        rows += new
        print(f"[{axis}] {len(new)} rows in {time.perf_counter() - ta:.1f} s", flush=True)
        for r in new:
            print(f"  {r['setting']:<44s} {r['target']:<16s} {r['time_s']:9.4f} s  {_fmt(r['error']):>10s}  "
                  f"{r['error_kind']}", flush=True)
    notes = [f"benchmark ({'quick' if cfg.quick else 'full'}): {len(rows)} rows in {time.perf_counter() - t0:.0f} s, "
             f"torch {torch.__version__}, {torch.get_num_threads()} thread(s)"] + highlights(rows)
    print("\n".join(notes))
    write(rows, Path(cfg.out_dir) if cfg.out_dir else root, notes)
    return rows


@hydra.main(config_path="../configs", config_name="benchmark", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    run(cfg, Path(HydraConfig.get().runtime.output_dir))


if __name__ == "__main__":
    main()
