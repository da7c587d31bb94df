"""Forward simulation of one rod: python scripts/simulate.py [GROUP=OPTION ...] [KEY=VALUE ...] (--help lists them)

    python scripts/simulate.py rod.eta=15 natural.kind=poly 'natural.coeffs=[0,6]'
    python scripts/simulate.py rod=rubber loads=tip_force solver.n_nodes=1001
"""

from __future__ import annotations

import json
import logging
import sys
from dataclasses import replace
from pathlib import Path

import hydra
from omegaconf import DictConfig

sys.path.insert(0, str(Path(__file__).parent))
from common import cli, device_of, dtype_of, natural_from_cfg, run_job, scene_from_cfg, solver_from_cfg  # noqa: E402

import rodnet  # noqa: E402
from rodnet.io_kappa import read_natural_theta0  # noqa: E402
from rodnet.report import loads_record, loads_text, plot_rod, write_csv  # noqa: E402

log = logging.getLogger(__name__)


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
    cols = {k: getattr(sol, k)[0].detach().cpu().numpy() for k in ("kappa0", "theta", "M", "V", "T", "x", "y")}
    s = sol.s.cpu().numpy()
    write_csv(out_dir / "rod.csv", {"s": s, **cols})
    summary = dict(
        eta=float(scene.eta), eta_S3=float(scene.eta) * scene.length**3, length=scene.length,
        effects=[e.name for e in scene.effects], loads=loads_record(scene.effects), theta0=float(scene.theta0),
        theta0_source=theta0_source, converged=bool(sol.converged[0]),
        residual=float(sol.residual[0]), iterations=int(sol.iterations[0]), load_steps=int(sol.load_steps[0]),
        tip=[float(cols["x"][-1]), float(cols["y"][-1])],
    )
    plot_rod(out_dir / "rod.png", s, cols["kappa0"], cols["x"], cols["y"], float(scene.theta0),
             title=f"eta S^3 = {summary['eta_S3']:.3g}, {loads_text(scene.effects)}: "
             + ("converged" if summary["converged"] else "NOT converged"))
    (out_dir / "simulate.json").write_text(json.dumps(summary, indent=2))
    return summary


def _task(cfg: DictConfig, out_dir: Path) -> int:
    summary = simulate(cfg, out_dir)
    state = "converged" if summary["converged"] else "NOT CONVERGED"
    print(f"{state}: residual {summary['residual']:.2e} after {summary['iterations']} Newton iterations; "
          f"tip at ({summary['tip'][0]:.4f}, {summary['tip'][1]:.4f}); wrote rod.csv, rod.png in {out_dir}")
    return 0 if summary["converged"] else 1


@hydra.main(config_path="../configs", config_name="simulate", version_base="1.3")
def main(cfg: DictConfig) -> int:
    return run_job(_task, cfg)


if __name__ == "__main__":
    cli(main)
