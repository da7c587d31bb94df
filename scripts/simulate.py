"""Forward simulation of one rod: python scripts/simulate.py [GROUP=OPTION ...] [KEY=VALUE ...] (--help lists them)

    python scripts/simulate.py rod.eta=15 natural.kind=poly 'natural.coeffs=[0,6]'
    python scripts/simulate.py rod=rubber loads=tip_force solver.n_nodes=1001
    python scripts/simulate.py 'natural.value=[2,0.5,0.3]' rod.b2=0.5 loads=tip_force effects.1.fz=0.2
"""

from __future__ import annotations

import json
import logging
import sys
from dataclasses import replace
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig

sys.path.insert(0, str(Path(__file__).parent))
from common import cli, device_of, dtype_of, natural_from_cfg, run_job, scene_from_cfg, solver_from_cfg  # noqa: E402

import rodnet  # noqa: E402
from rodnet.figures import _figure, save_figure  # noqa: E402
from rodnet.io_kappa import read_natural_theta0  # noqa: E402
from rodnet.report import loads_record, loads_text, plot_rod, write_csv  # noqa: E402
from rodnet.stability_space import planar_frame  # noqa: E402

log = logging.getLogger(__name__)


def rod_columns(sol: rodnet.Solution) -> dict[str, np.ndarray]:
    """rod.csv's columns for the one rod of sol: s, the rest shape (kappa0, or kappa1, kappa2, tau), x, y, z, the
    frame d1, d2, d3 as nine columns (d1_x ... d3_z), the internal force n_x, n_y, n_z and moment m_x, m_y, m_z in
    space (units of rho*A*g), and for a planar rod also theta and the planar M, V, T."""
    get = lambda v: v[0].detach().cpu().double().numpy()  # noqa: E731
    cols = {"s": sol.s.detach().cpu().double().numpy()}
    if sol.model == "spatial":
        u0, frame, n, m = get(sol.kappa0), get(sol.frame), get(sol.n), get(sol.m)
        cols.update(kappa1=u0[:, 0], kappa2=u0[:, 1], tau=u0[:, 2])
    else:
        theta = get(sol.theta)
        frame = planar_frame(theta[None])[0]
        n = get(sol.V)[:, None] * frame[:, 1] + get(sol.T)[:, None] * frame[:, 2]  # V = n . d2, T = n . d3
        m = get(sol.M)[:, None] * frame[:, 0]  # the planar moment is about d1 = ez
        cols.update(kappa0=get(sol.kappa0), theta=theta, M=get(sol.M), V=get(sol.V), T=get(sol.T))
    cols.update(x=get(sol.x), y=get(sol.y), z=get(sol.z) if sol.z is not None else np.zeros_like(get(sol.x)))
    for i in range(3):
        for j, axis in enumerate("xyz"):
            cols[f"d{i + 1}_{axis}"] = frame[:, i, j]
    for name, v in (("n", n), ("m", m)):
        for j, axis in enumerate("xyz"):
            cols[f"{name}_{axis}"] = v[:, j]
    return cols


def _verdict(kappa0, scene: rodnet.Scene, sol: rodnet.Solution) -> dict:
    """verify_design's stable, reached_by_loading, min_eigenvalue (and the rest), or None values with the reason
    where the energy test does not apply (a follower force) or the solve did not converge."""
    if scene.needs_general_shooting or not bool(sol.converged[0]):
        why = "a follower force is not conservative" if scene.needs_general_shooting else "not converged"
        return dict(stable=None, reached_by_loading=None, min_eigenvalue=None, verdict_skipped=why)
    return rodnet.verify_design(kappa0, scene, sol)


def _plot_space(path: Path, cols: dict, title: str) -> Path:
    """The deformed rod in space, seen along z (x-y) and along y (x-z), saved to path."""
    fig = _figure((10, 4.2), constrained=True)
    for ax, (a, b) in zip(fig.subplots(1, 2), (("x", "y"), ("x", "z"))):
        ax.plot(cols[a], cols[b], "-", color="tab:green", lw=2, label="deformed under its loads")
        ax.plot([cols[a][0]], [cols[b][0]], "ks", ms=6)
        ax.set_aspect("equal")
        ax.set_xlabel(f"{a} (m)")
        ax.set_ylabel(f"{b} (m)")
        ax.set_title(title if b == "y" else "seen along y")
    return save_figure(fig, path, dpi=120)


def simulate(cfg: DictConfig, out_dir: Path) -> dict:
    """Solve the rod cfg describes and write rod.csv, rod.png and simulate.json into out_dir; the summary dict.

    natural.kind=csv with a file that has a theta0 column (train.py's natural_shape.csv) takes the clamp angle
    from the file, so that the file alone reproduces the design; simulate.json records it and the loads' values.
    """
    scene = scene_from_cfg(cfg)
    theta0_source = "rod.theta0"
    if cfg.natural.kind == "csv" and cfg.natural.path is not None:
        theta0 = read_natural_theta0(cfg.natural.path)
        if theta0 is not None:
            if float(cfg.rod.theta0) not in (0.0, theta0):
                log.warning(f"rod.theta0={float(cfg.rod.theta0):g} ignored: {cfg.natural.path} gives the design's "
                            f"clamp angle theta0 = {theta0:.6g}")
            scene, theta0_source = replace(scene, theta0=theta0), "natural.path"
    options, n_nodes = solver_from_cfg(cfg)
    kappa0 = natural_from_cfg(cfg, scene.length, n_nodes, dtype_of(cfg), device_of(cfg))
    sol = rodnet.solve(kappa0, scene, options=options)
    log.info("model: %s (scene: %s)", sol.model, scene.model)
    cols = rod_columns(sol)
    write_csv(out_dir / "rod.csv", cols)
    verdict = _verdict(kappa0, scene, sol)
    spatial = sol.model == "spatial"
    summary = dict(
        dim=3 if spatial else 2, model=sol.model, eta=float(scene.eta), eta_S3=float(scene.eta) * scene.length**3,
        length=scene.length, b2=float(scene.b2), twist_ratio=scene.effective_twist_ratio,
        effects=[e.name for e in scene.effects], loads=loads_record(scene.effects), theta0=float(scene.theta0),
        theta0_source=theta0_source, converged=bool(sol.converged[0]),
        residual=float(sol.residual[0]), iterations=int(sol.iterations[0]), load_steps=int(sol.load_steps[0]),
        **verdict, tip=[float(cols[k][-1]) for k in ("x", "y", "z")],
    )
    state = "converged" if summary["converged"] else "NOT converged"
    title = f"eta S^3 = {summary['eta_S3']:.3g}, {loads_text(scene.effects)}: {state}"
    if spatial:
        _plot_space(out_dir / "rod.png", cols, title)
    else:
        plot_rod(out_dir / "rod.png", cols["s"], cols["kappa0"], cols["x"], cols["y"],
                 float(scene.planar_theta0(1, sol.s.dtype, "cpu")[0]), title=title)
    (out_dir / "simulate.json").write_text(json.dumps(summary, indent=2))
    return summary


def _task(cfg: DictConfig, out_dir: Path) -> int:
    summary = simulate(cfg, out_dir)
    state = "converged" if summary["converged"] else "NOT CONVERGED"
    tip = ", ".join(f"{v:.4f}" for v in summary["tip"])
    print(f"{state} ({summary['model']} model): residual {summary['residual']:.2e} after {summary['iterations']} "
          f"Newton iterations; tip at ({tip}); stable={summary['stable']}, reached_by_loading="
          f"{summary['reached_by_loading']}; wrote rod.csv, rod.png in {out_dir}")
    if summary.get("warning"):
        print(f"warning: {summary['warning']}")
    return 0 if summary["converged"] else 1


@hydra.main(config_path="../configs", config_name="simulate", version_base="1.3")
def main(cfg: DictConfig) -> int:
    return run_job(_task, cfg)


if __name__ == "__main__":
    cli(main)
