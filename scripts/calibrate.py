"""Calibrate a material from a Hydra config: python scripts/calibrate.py target.path=F [overrides]

    python scripts/calibrate.py --help                                   # what it does, the keys, examples
    python scripts/calibrate.py target.path=sag.csv                      # points in metres, straight rod
    python scripts/calibrate.py target.path=rod.jpg target.px_to_m=2.5e-4 rod.length=0.5
    python scripts/calibrate.py target.path=sag.csv natural.path=kappa0.csv rod.theta0=null
    python scripts/calibrate.py target=file target.path=sag.txt          # train.py's loader presets work too

`calibrate_run(cfg, out_dir)` is plain code (tests call it); `main` is the thin Hydra shell. Outputs land in
Hydra's run directory: config.yaml, metrics.json (eta, eta_stderr, eta_ci95, sigma_estimated, converged, ...),
calibration.csv (each point, its station and the fitted rod there), fitted_rod.csv, calibration.png,
tensorboard/. Config errors, used run directories and overwrite=true are handled as for train.py (scripts/common.py:
`cli`, `run_job`, `RunDirGuard`). Exit status: 0 converged, 1 bad config or a refused run directory (one
`error: ...` line), 2 not converged (outputs written), 130 interrupted.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

sys.path.insert(0, str(Path(__file__).parent))
from common import cli, dtype_of, finish_run, optional_number, run_job, solver_from_cfg  # noqa: E402

import rodnet  # noqa: E402
from rodnet.calibrate import youngs_modulus_from_eta  # noqa: E402
from rodnet.targets import make_target  # noqa: E402

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".gif", ".webp")
LOADER_KEYS = {  # what each loader takes from cfg.target; the rest of the node belongs to the other one
    "file": ("path", "units", "scale", "sigma", "name"),
    "image": ("path", "px_to_m", "clamp", "n_points", "method", "threshold", "background_px", "denoise_px",
              "smooth_px", "min_area_fraction", "ends", "marker", "units", "sigma", "name"),
}


def build_target(cfg: DictConfig):
    """The measured target from cfg.target: a points file or an image (kind auto picks by the suffix)."""
    try:
        params = OmegaConf.to_container(cfg.target, resolve=True, throw_on_missing=True)
    except OmegaConfBaseException:
        raise ValueError("target.path is required: python scripts/calibrate.py target.path=points.csv "
                         "(or a photo, target.path=rod.jpg)") from None
    kind = params.pop("kind", "auto")
    path = params.get("path")
    if path is None:
        raise ValueError("target.path is required: the measured points (x y | x y 0 | csv) or a photo")
    if kind == "auto":
        kind = "image" if Path(str(path)).suffix.lower() in IMAGE_SUFFIXES else "file"
    if kind not in LOADER_KEYS:
        raise ValueError(f"target.kind must be auto, file or image for a calibration, got {kind!r}")
    if not Path(str(path)).is_file():
        raise ValueError(f"target.path={path!r}: no such file")
    kw = {k: params[k] for k in LOADER_KEYS[kind] if params.get(k) is not None}
    theta0 = optional_number(cfg.rod.get("theta0"), "rod.theta0", positive=False)
    if theta0 is not None:
        kw["theta0"] = theta0  # known: the loader need not estimate it
    return make_target(kind, **kw), kind


def in_metres(target) -> bool:
    """Whether the target's units are metres (a physical file, or an image with px_to_m)."""
    trace = target.meta.get("trace")
    units = trace["units"] if trace else target.meta.get("units", {}).get("units")
    return units == "physical"


class TensorBoardScalars:
    """calibrate's callback: eta, rss, sigma, length and theta0 per iteration, as TensorBoard scalars."""

    def __init__(self, log_dir: Path):
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(log_dir=str(log_dir))

    def __call__(self, record: dict) -> None:
        i = int(record["iteration"])
        for name in ("eta", "rss", "length", "theta0", "lam"):
            value = float(record[name][0])
            if math.isfinite(value):
                self.writer.add_scalar(f"calibrate/{name}", value, i)

    def close(self, result) -> None:
        for name in ("eta", "eta_stderr", "sigma_estimated", "eta_L3", "length"):
            self.writer.add_scalar(f"result/{name}", float(getattr(result, name)), result.iterations)
        self.writer.add_text("result", json.dumps(result.summary(), indent=1).replace("\n", "  \n"))
        self.writer.close()


def write_outputs(result, target, out: Path, extra: dict) -> dict:
    """metrics.json, calibration.csv, fitted_rod.csv, calibration.png; returns the metrics."""
    m = {**result.summary(), **extra}
    (out / "metrics.json").write_text(json.dumps(m, indent=2))
    dist = np.linalg.norm(result.residuals, axis=1)
    np.savetxt(out / "calibration.csv",
               np.column_stack((result.s_points, result.points, result.fitted_points, dist)), delimiter=",",
               header="s,x_measured,y_measured,x_fitted,y_fitted,distance", comments="", fmt="%.17g")
    np.savetxt(out / "fitted_rod.csv", np.column_stack((result.s, result.kappa0, result.x, result.y)),
               delimiter=",", header="s,kappa0,x,y", comments="", fmt="%.17g")
    figure(result, target.name, m.get("units", "m")).savefig(out / "calibration.png", dpi=110)
    return m


def figure(result, name: str, units: str = "m"):
    """The measured points over the fitted hanging rod, and the residuals along the rod."""
    from matplotlib.figure import Figure

    from rodnet.export import natural_arcs

    fig = Figure(figsize=(10.5, 4.2))
    ax, bx = fig.subplots(1, 2, gridspec_kw=dict(width_ratios=(1.3, 1)))
    nat = natural_arcs(result.kappa0, result.s, result.theta0, mm_per_unit=1.0).sample(1) + result.origin
    ax.plot(nat[:, 0], nat[:, 1], "--", color="tab:blue", lw=1, label="natural shape (unloaded)")
    ax.plot(result.points[:, 0], result.points[:, 1], ".", color="k", ms=3, label="measured")
    ax.plot(result.x, result.y, "-", color="tab:green", lw=1.5, label="fitted rod, hanging")
    ax.plot([result.origin[0]], [result.origin[1]], "ks", ms=6)
    ax.set_aspect("equal")
    ax.set_xlabel(f"x ({units})")
    ax.set_ylabel(f"y ({units})")
    lo, hi = result.eta_ci95
    ax.set_title(f"{name}\neta = {result.eta:.5g} (95 %: {lo:.5g} to {hi:.5g}), eta L^3 = {result.eta_L3:.4g}",
                 fontsize=9)
    ax.legend(loc="best", fontsize=8)
    # signed by the side of the rod each point lies on: tangent x residual
    tx, ty = (np.interp(result.s_points, result.s, np.gradient(v, result.s)) for v in (result.x, result.y))
    signed = tx * result.residuals[:, 1] - ty * result.residuals[:, 0]
    bx.plot(result.s_points, signed, ".", color="k", ms=3)
    bx.axhline(0.0, color="0.5", lw=0.8)
    for sign in (-2, 2):
        bx.axhline(sign * result.sigma_estimated, color="tab:red", lw=0.8, ls=":")
    bx.set_xlabel(f"s ({units}), each point's station on the rod")
    bx.set_ylabel(f"signed distance, measured - fitted ({units})")
    bx.set_title(f"residuals; sigma estimated {result.sigma_estimated:.3g} (dotted: +-2 sigma)", fontsize=9)
    bx.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def calibrate_run(cfg: DictConfig, out_dir: str | Path) -> dict:
    """Run the calibration cfg describes and write every output into out_dir; returns the metrics dict.

    Bad config values raise ValueError before any solve."""
    out = Path(out_dir)
    torch.set_num_threads(int(cfg.get("threads", 1)))
    dtype_of(cfg)  # only float64 is used; the key is validated like train.py's
    options, n_nodes = solver_from_cfg(cfg)
    target, kind = build_target(cfg)
    rod = cfg.rod
    length = optional_number(rod.get("length"), "rod.length")
    theta0 = optional_number(rod.get("theta0"), "rod.theta0", positive=False)
    eta_guess = optional_number(rod.get("eta_guess"), "rod.eta_guess")
    bounds = rod.get("eta_bounds")
    bounds = None if bounds is None else tuple(float(v) for v in bounds)
    si = OmegaConf.to_container(rod.si) if rod.get("si") else None
    if si is not None:
        if not in_metres(target):
            raise ValueError("rod.si (Young's modulus) needs a target in metres: target.units=physical with "
                             "target.scale for a file, target.px_to_m for an image")
        unknown = set(si) - {"density", "radius", "area", "second_moment", "g"}
        if unknown:
            raise ValueError(f"rod.si takes density, radius | (area, second_moment), g; got {sorted(unknown)}")
        youngs_modulus_from_eta(1.0, **si)  # validate before the fit
    natural = cfg.natural.get("path")
    fit = cfg.fit
    out.mkdir(parents=True, exist_ok=True)
    tb = TensorBoardScalars(out / "tensorboard") if cfg.tensorboard.enabled else None
    result = rodnet.calibrate(target, natural=natural, length=length, theta0=theta0, fit_origin=bool(fit.origin),
                              eta_guess=eta_guess, eta_bounds=bounds, placement=str(fit.placement),
                              n_nodes=n_nodes, options=options, max_iter=int(fit.max_iter), callback=tb)
    if tb is not None:
        tb.close(result)
    (out / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    units = "m" if in_metres(target) else "unit"
    extra = dict(target=target.name, target_kind=kind, natural=natural or "straight", units=units,
                 eta_units=f"1/{units}^3")
    if si is not None:
        extra.update(result.youngs_modulus(**si))
    return write_outputs(result, target, out, extra)


def summary_line(m: dict) -> str:
    lo, hi = m["eta_ci95"]
    length = f"{m['length']:.5g} {m['units']} ({m['length_source']})"
    e = (f"; E = {m['youngs_modulus']:.4g} Pa (95 %: {m['youngs_modulus_ci95'][0]:.4g} to "
         f"{m['youngs_modulus_ci95'][1]:.4g})") if "youngs_modulus" in m else ""
    state = "converged" if m["converged"] else "NOT converged"
    return (f"{m['target']}: eta = {m['eta']:.6g} +- {m['eta_stderr']:.2g} {m['eta_units']} "
            f"(95 %: {lo:.6g} to {hi:.6g}), eta L^3 = {m['eta_L3']:.5g}, length {length}, sigma estimated "
            f"{m['sigma_estimated']:.3g}{e}; {state} ({m['stop_reason']}) after {m['iterations']} iterations in "
            f"{m['wall_time_s']:.2f} s")


def _task(cfg: DictConfig, out_dir: Path) -> int:
    """The calibration in out_dir, its summary line printed; the exit status (0 converged, 2 not)."""
    m = calibrate_run(cfg, out_dir)
    return finish_run(summary_line(m), out_dir, m["converged"], m["message"] or m["stop_reason"])


@hydra.main(config_path="../configs", config_name="calibrate", version_base="1.3")
def main(cfg: DictConfig) -> int:
    return run_job(_task, cfg)


if __name__ == "__main__":
    cli(main)
