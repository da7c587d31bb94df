"""What a design run writes: metrics.json, the shape CSVs, PNG figures, and a TensorBoard callback.

`write_outputs(result, target, out_dir, ...)` writes everything for a finished (or interrupted) design.
`TensorBoardCallback(log_dir, every=k)` is handed to `rodnet.design(..., callbacks=[...])`; the design loop
itself never opens a writer.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import Callback, DesignResult, IterationRecord  # noqa: E402
from .report import natural_shape, write_csv  # noqa: E402
from .targets.base import Target  # noqa: E402

METRIC_KEYS = ("e", "e_clean", "e_init", "e_theory", "e_direct", "iterations", "converged", "wall_time_s", "eta",
               "sigma", "n_points", "surrogate", "optimizer", "stop_reason", "interrupted")
FIGURES = ("deformed_shape.png", "natural_shape.png", "kappa0.png", "loss.png")


def _clean(v):
    """JSON-safe: numpy scalars to Python, non-finite floats to None."""
    if isinstance(v, (np.floating, float)):
        v = float(v)
        return v if math.isfinite(v) else None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.bool_,)):
        return bool(v)
    return v


def metrics(result: DesignResult, **extra) -> dict:
    """The run's scalar summary: METRIC_KEYS plus how it stopped, the placement and `extra`."""
    m = dict(e=result.e, e_clean=result.e_clean, e_init=result.e_init, e_theory=result.e_theory,
             e_direct=result.e_direct, iterations=result.iterations, converged=result.converged,
             wall_time_s=result.wall_time_s, eta=result.eta, sigma=result.sigma, n_points=result.n_points,
             surrogate=result.surrogate, optimizer=result.optimizer, stop_reason=result.stop_reason,
             interrupted=result.interrupted, loss=result.loss, best_iteration=result.best_iteration,
             message=result.message, placement=result.placement,
             n_parameters=result.n_parameters, stable=result.stable, reached_by_loading=result.reached,
             loading_distance=result.reach_distance, min_eigenvalue=result.min_eigenvalue, warning=result.warning,
             e_over_floor=(result.e * result.length / (math.sqrt(math.pi / 2) * result.sigma))
             if result.sigma else None,
             sigma_estimated=result.sigma_estimated, sigma_source="estimated" if result.sigma_estimated is not None
             else ("given" if result.sigma is not None else None), length=result.length,
             length_source=result.length_source, theta0=result.theta0, theta0_source=result.theta0_source,
             chosen=result.chosen, events=list(result.events))
    m.update(extra)
    return {k: _clean(v) for k, v in m.items()}


def _shapes(result: DesignResult, target: Target):
    s = result.s.numpy()
    kappa = result.kappa0.numpy()
    sol = result.solution
    deformed = np.stack((sol.x[0].cpu().numpy(), sol.y[0].cpu().numpy()), 1)
    natural = natural_shape(s, kappa, float(target.theta0), tuple(deformed[0]))
    return s, kappa, natural, deformed


def write_outputs(result: DesignResult, target: Target, out_dir: str | Path, **extra) -> dict:
    """Write metrics.json, natural_shape.csv (s, kappa0, x, y), deformed_shape.csv (s, x, y, x_measured,
    y_measured; s the points' placed arc lengths, x, y the designed positions there) and the FIGURES into
    out_dir. Returns the metrics dict."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    m = metrics(result, **extra)
    (out / "metrics.json").write_text(json.dumps(m, indent=2))
    try:
        _write_shapes(result, target, out)
    except KeyboardInterrupt:  # the metrics must not claim a complete, converged run
        m.update(interrupted=True, converged=False, missing_outputs=[f for f in (*FIGURES, "natural_shape.csv",
                                                                                   "deformed_shape.csv")
                                                                      if not (out / f).exists()])
        (out / "metrics.json").write_text(json.dumps(m, indent=2))
        raise
    return m


def _write_shapes(result: DesignResult, target: Target, out: Path) -> None:
    s, kappa, natural, deformed = _shapes(result, target)
    write_csv(out / "natural_shape.csv", {"s": s, "kappa0": kappa, "x": natural[:, 0], "y": natural[:, 1]})
    curve = result.curve.numpy()
    write_csv(out / "deformed_shape.csv", {"s": result.s_points.numpy(), "x": curve[:, 0], "y": curve[:, 1],
                                           "x_measured": target.points[:, 0], "y_measured": target.points[:, 1]})
    title = f"{target.name}: e = {result.e:.3g}" + (" (interrupted)" if result.interrupted else "")
    save_figure(shape_figure(deformed, target.points, target.clean, title), out / "deformed_shape.png")
    save_figure(natural_figure(natural, deformed), out / "natural_shape.png")
    save_figure(kappa_figure(s, kappa), out / "kappa0.png")
    save_figure(loss_figure(result.history), out / "loss.png")


def save_figure(fig, path: Path) -> None:
    fig.savefig(path, dpi=110)
    plt.close(fig)


def shape_figure(deformed: np.ndarray, measured: np.ndarray, clean: np.ndarray | None = None, title: str = ""):
    """Measured points against the designed rod's deformed shape (both (m, 2))."""
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    ax.plot(measured[:, 0], measured[:, 1], ".", color="k", ms=3, label="measured")
    if clean is not None:
        ax.plot(clean[:, 0], clean[:, 1], "-", color="0.6", lw=1, label="clean target")
    ax.plot(deformed[:, 0], deformed[:, 1], "-", color="tab:green", lw=1.5, label="designed, deformed")
    _shape_axes(ax, deformed[0])
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def natural_figure(natural: np.ndarray, deformed: np.ndarray):
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    ax.plot(natural[:, 0], natural[:, 1], "--", color="tab:blue", label="natural shape (unloaded)")
    ax.plot(deformed[:, 0], deformed[:, 1], "-", color="tab:green", alpha=0.6, label="deformed under gravity")
    _shape_axes(ax, natural[0])
    fig.tight_layout()
    return fig


def _shape_axes(ax, clamp) -> None:
    """Clamp marker, equal axes in metres, legend."""
    ax.plot([clamp[0]], [clamp[1]], "ks", ms=6)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best", fontsize=8)


def kappa_figure(s: np.ndarray, kappa: np.ndarray):
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    ax.plot(s, kappa, color="tab:red")
    ax.set_xlabel("s (m)")
    ax.set_ylabel("natural curvature kappa0 (1/m)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def loss_figure(history: dict):
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    it = np.asarray(history["iteration"])
    if len(it):
        ax.semilogy(it, np.maximum(history["loss"], 1e-300), color="tab:purple", label="loss (MSE)")
        ax.semilogy(it, np.maximum(history["e"], 1e-300), color="tab:orange", label="e")
    ax.set_xlabel("iteration")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return fig


class TensorBoardCallback(Callback):
    """Logs to TensorBoard: scalars every iteration (loss, e, grad_norm, lr, solver residual, Newton
    iterations, placement scale), the shape figure every `every` iterations, and an hparams summary at the end.

    hparams: the run's settings to record (str/int/float/bool values).
    """

    def __init__(self, log_dir: str | Path, every: int = 10, hparams: dict | None = None):
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"every must be an integer >= 1, got {every!r}")
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(log_dir=str(log_dir))
        self.every = every
        self.hparams = dict(hparams or {})
        self.clean = None
        self._last: IterationRecord | None = None

    def on_start(self, info: dict) -> None:
        self.info = info

    def on_iteration(self, record: IterationRecord) -> None:
        w, i = self.writer, record.iteration
        for name in ("loss", "e", "grad_norm", "lr"):
            value = getattr(record, name)
            if math.isfinite(value):
                w.add_scalar(name, value, i)
        w.add_scalar("solver/residual", record.residual, i)
        w.add_scalar("solver/newton_iterations", record.newton_iterations, i)
        if i % self.every == 0:
            self._figures(record)
        self._last = record

    def _figures(self, record: IterationRecord) -> None:
        fig = shape_figure(record.curve, record.points, None, f"iteration {record.iteration}: e = {record.e:.3g}")
        self.writer.add_figure("shape/deformed", fig, record.iteration)
        self.writer.add_figure("shape/kappa0", kappa_figure(record.s_nodes, record.kappa0), record.iteration)

    def on_end(self, result: DesignResult) -> None:
        if self._last is not None and self._last.iteration % self.every:
            self._figures(self._last)
        hp = {k: (v if isinstance(v, (int, float, str, bool)) else str(v)) for k, v in self.hparams.items()}
        hp.update(surrogate=result.surrogate, optimizer=result.optimizer, eta=result.eta,
                  sigma=result.sigma if result.sigma is not None else -1.0, n_points=result.n_points)
        final = {f"hparam/{k}": v for k, v in (("e", result.e), ("e_clean", result.e_clean),
                                                ("e_init", result.e_init), ("iterations", result.iterations),
                                                ("wall_time_s", result.wall_time_s)) if v is not None}
        self.writer.add_hparams(hp, final, run_name=".")
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


__all__ = ["FIGURES", "METRIC_KEYS", "TensorBoardCallback", "metrics", "write_outputs"]
