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
- batch: cold forward solves of B rods at once; time per rod (no error: each rod is the same solve).
Writes results.csv, results.md and pareto.png under out_dir. Timings are wall-clock, best of `repeats`.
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
import torch
from omegaconf import DictConfig, OmegaConf

import rodnet
from rodnet.gradients import deformed_curve, hermite_curve
from rodnet.surrogates import legendre_features
from rodnet.targets import make_target, measure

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
                time_per_rod_s=extra.get("time_per_rod_s"))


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
        from rodnet.batch_design import design_batch

        fast = (("design_batch (direct init, auto fit, poly 14, N=201)", dict(n_nodes=201, degree=14)),
                ("design_batch (direct init, fit degree 14, poly 14, N=201)",
                 dict(n_nodes=201, degree=14, fit_degree=14)),
                ("design_batch (direct init, fit degree 12, poly 10, N=51)",
                 dict(n_nodes=51, degree=10, fit_degree=12)))
        rnd = [(n, t) for n, t in suite if n.startswith("random")]
        for name, target in suite:  # one target per call: the time is that target's own
            for label, kw in fast:
                res = design_batch([target], [eta], rel_tol=1e-6, jacobian="forward", **kw)
                rows.append(_row("optimizer", label, res.wall_time_s, res.e[0], "design e", target=name,
                                 e_clean=res.e_clean[0], iterations=res.iterations[0], converged=res.converged[0]))
        label, kw = fast[1]
        res = design_batch([t for _, t in rnd], [eta] * len(rnd), rel_tol=1e-6, jacobian="forward", **kw)
        for i, (name, _) in enumerate(rnd):  # amortised: the batch's wall time / B
            rows.append(_row("optimizer", label.replace("design_batch", f"design_batch B={len(rnd)} per case"),
                             res.wall_time_s / len(rnd), res.e[i], "design e", target=name, e_clean=res.e_clean[i],
                             iterations=res.iterations[i], converged=res.converged[i]))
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


AXES = {"solver": solver_axis, "gradient": gradient_axis, "optimizer": optimizer_axis, "surrogate": surrogate_axis,
        "batch": batch_axis}


def _fmt(v):
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:.4g}"
    return "-" if v is None else str(v)


def highlights(rows) -> list[str]:
    """The paper preset's e and time per target, and the cheapest design reaching that e."""
    out = []
    for p in [r for r in rows if r["axis"] == "optimizer" and r["setting"].startswith("paper")]:
        same = [r for r in rows if r["target"] == p["target"] and r["error_kind"] == "design e"
                and r is not p and r["error"] <= p["error"]]
        if not same:
            out.append(f"{p['target']}: paper preset e = {p['error']:.4g} in {p['time_s']:.2f} s; nothing else "
                       f"reached it")
            continue
        best = min(same, key=lambda r: r["time_s"])
        out.append(f"{p['target']}: paper preset e = {p['error']:.4g} in {p['time_s']:.2f} s; cheapest at least "
                   f"as accurate: {best['setting']} e = {best['error']:.4g} in {best['time_s']:.3f} s "
                   f"({p['time_s'] / best['time_s']:.0f}x faster)")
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

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in dict.fromkeys(r["error_kind"] for r in rows) if k != "none" and not k.startswith("failed")]
    fig, axes = plt.subplots(1, max(1, len(kinds)), figsize=(5.5 * max(1, len(kinds)), 4.5), squeeze=False)
    for ax, kind in zip(axes[0], kinds):
        rs = [r for r in rows if r["error_kind"] == kind and r["error"] > 0 and math.isfinite(r["error"])]
        for setting in dict.fromkeys(r["setting"] for r in rs):
            pts = [r for r in rs if r["setting"] == setting]
            ax.loglog([r["time_s"] for r in pts], [r["error"] for r in pts], "o", ms=5, label=setting)
        front, best = [], math.inf  # the Pareto front: no other point is both faster and more accurate
        for r in sorted(rs, key=lambda r: r["time_s"]):
            if r["error"] < best:
                front.append(r)
                best = r["error"]
        ax.loglog([r["time_s"] for r in front], [r["error"] for r in front], "k-", lw=0.8)
        ax.set_xlabel("wall time (s)")
        ax.set_ylabel(kind)
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out / "pareto.png", dpi=120)
    plt.close(fig)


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
    write(rows, root / cfg.out_dir, notes)
    return rows


@hydra.main(config_path="../configs", config_name="benchmark", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run(cfg, Path(hydra.utils.get_original_cwd()))


if __name__ == "__main__":
    main()
