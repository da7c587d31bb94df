"""What a run writes: metrics.json, CSV tables, PNG figures, and a TensorBoard callback.

`write_outputs(result, target, out_dir, ...)` writes everything for a finished (or interrupted) design.
`TensorBoardCallback(log_dir, every=k)` is handed to `rodnet.design(..., callbacks=[...])`; the design loop
itself never opens a writer. `plot_rod` draws one forward simulation.

Why `matplotlib.figure.Figure` and no pyplot: importing rodnet must not switch a notebook's backend, and a
figure that pyplot never registered needs no backend to be saved and no `close` to be freed.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from . import Callback, DesignResult, IterationRecord
from .figures import FLOOR, _figure, kappa_figure, loss_figure, natural_figure, save_figure, shape_figure, submit
from .targets.base import Target
from .targets.frame import Frame, frame_of
from .user_design import UserDesign, floor_factor, natural_shape, to_user

METRIC_KEYS = ("e", "e_clean", "e_init", "e_theory", "e_direct", "iterations", "converged", "wall_time_s", "eta",
               "sigma", "n_points", "surrogate", "optimizer", "stop_reason", "interrupted")
FIGURES = ("deformed_shape.png", "natural_shape.png", "kappa0.png", "loss.png")  # kappa0.png: kappa1, kappa2, tau
                                                                                 # in space
TABLES = ("natural_shape.csv", "deformed_shape.csv", "deformed_curve.csv")


# -- tables ------------------------------------------------------------------------------------------------
def write_csv(path: str | Path, columns: dict[str, np.ndarray]) -> Path:
    """One column per key, all of the same length."""
    path = Path(path)
    names = list(columns)
    data = np.column_stack([np.asarray(columns[k], dtype=float).ravel() for k in names])
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        w.writerows([[f"{v:.17g}" for v in row] for row in data])
    return path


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


def _sigma(result: DesignResult) -> float | None:
    """The sigma the run was judged against: the given one, else the estimate."""
    return result.sigma if result.sigma is not None else result.sigma_estimated


def metrics(result: DesignResult, target: Target | None = None, **extra) -> dict:
    """The run's scalar summary: METRIC_KEYS plus how it stopped, the placement and `extra`.

    Every length-like figure is in the user's frame (`rodnet.targets.Frame`, docs/physics.md §5.5): e and
    e_clean are mean distances in the user's units (the measured points to the designed curve at their placed
    stations; the clean points to it), e_relative = e / length (the paper's metric), sigma, sigma_estimated,
    length and the clamp too; `frame` records the transform. Without a target the frame is the identity.
    """
    frame = Frame() if target is None else frame_of(target)
    to_user = frame.length
    d = result.length  # internal e's are mean distances / S
    sigma = _sigma(result)
    dim = getattr(result, "dim", 2)
    floor = floor_factor(dim, getattr(result, "placement", "fixed"))
    m = dict(e=to_user(result.e * d), e_clean=to_user(None if result.e_clean is None else result.e_clean * d),
             e_init=to_user(result.e_init * d),
             e_theory=to_user(None if result.e_theory is None else result.e_theory * d),
             e_direct=to_user(None if result.e_direct is None else result.e_direct * d),
             e_relative=result.e, iterations=result.iterations, converged=result.converged,
             wall_time_s=result.wall_time_s, eta=result.eta, eta_L3=result.eta * result.length**3,
             sigma=to_user(result.sigma), n_points=result.n_points,
             surrogate=result.surrogate, optimizer=result.optimizer, stop_reason=result.stop_reason,
             interrupted=result.interrupted, loss=result.loss / frame.factor**2, best_iteration=result.best_iteration,
             message=result.message, placement=result.placement,
             n_parameters=result.n_parameters, stable=result.stable, reached_by_loading=result.reached,
             loading_distance=to_user(result.reach_distance), min_eigenvalue=result.min_eigenvalue,
             warning=result.warning,
             e_over_floor=(result.e * d / (floor * sigma)) if sigma else None, floor=floor,
             sigma_estimated=to_user(result.sigma_estimated), sigma_source="estimated"
             if result.sigma_estimated is not None else ("given" if result.sigma is not None else None),
             length=to_user(result.length), length_source=result.length_source,
             clamp=[float(v) for v in frame.origin] + ([0.0] * (3 - len(frame.origin)) if dim == 3 else []),
             clamp_source=frame.clamp_source, theta0=result.theta0, theta0_source=result.theta0_source, dim=dim,
             gravity=[float(v) for v in getattr(result, "gravity", (0.0, -1.0, 0.0))],
             chosen=result.chosen, learned_converged=getattr(result, "learned_converged", result.converged),
             **_learned(result, to_user, sigma, floor),
             strict_method=getattr(result, "strict_method", False),
             continuation_stages=getattr(result, "continuation_stages", 0),
             events=[*([target.meta["warning"]] if target is not None and target.meta.get("warning") else []),
                     *result.events],
             frame=frame.as_dict())
    trace = {} if target is None else target.meta.get("trace") or {}
    if trace:  # an image: how it was traced (the traced clamp in pixels, clamp_px, among it)
        m["trace"] = {k: v for k, v in trace.items() if isinstance(v, (int, float, str, bool, list, tuple))}
    if dim == 3:  # the spatial rod's keys (docs/physics.md §9): the clamp's frame is the design's
        m.update(clamp_frame=result.clamp_frame.tolist(), b2=float(result.b2), twist_ratio=float(result.twist_ratio),
                 clamp_tangent_source=result.theta0_source)
        m.pop("theta0")
        m.pop("theta0_source")
    m.update(extra)
    return {k: _clean(v) for k, v in m.items()}


def _learned(result: DesignResult, to_user, sigma: float | None, floor: float = FLOOR) -> dict:
    """The optimiser's own best iterate's e, e_over_floor and stop reason (`e_learned`, `e_over_floor_learned`,
    `stop_reason_learned`): the design a baseline replaced, when `chosen` is one (equal to e, e_over_floor and
    stop_reason when the iterate itself was returned; None for a baseline scored alone)."""
    e = getattr(result, "e_learned", None)
    if e is None:
        return dict(e_learned=None, e_over_floor_learned=None, stop_reason_learned=None)
    e = e * result.length
    return dict(e_learned=to_user(e), e_over_floor_learned=e / (floor * sigma) if sigma and math.isfinite(e) else None,
                stop_reason_learned=result.stop_reason)


def write_outputs(result: DesignResult, target: Target, out_dir: str | Path, figures: bool = True,
                  drawings: list | None = None, **extra) -> dict:
    """Write metrics.json, natural_shape.csv (s, kappa0, x, y, theta0: the clamp angle, the same on every row,
    so that `simulate.py natural.kind=csv` reproduces the design from this file alone), deformed_shape.csv (s,
    x, y, x_measured, y_measured; s the points' placed arc lengths, x, y the designed positions there,
    x_measured, y_measured the measured points exactly as given), deformed_curve.csv (s, x, y, theta: the
    designed rod's deformed curve, densely, for scoring it: `rodnet.score`) and the FIGURES (figures=False:
    none) into out_dir, all in the user's frame. Returns the metrics dict.

    drawings: the figures already submitted by `draw_figures` for this result (a caller with more to compute
    starts them first, so that the figure worker draws while it computes); None: submitted here."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if figures and drawings is None:
        drawings = draw_figures(result, target, out)
    m = metrics(result, target, **extra)
    (out / "metrics.json").write_text(json.dumps(m, indent=2))
    try:
        _write_tables(to_user(result, target), out)
        for d in drawings if figures else ():
            d.result()
    except KeyboardInterrupt:  # the metrics must not claim a complete, converged run
        m.update(interrupted=True, converged=False, missing_outputs=[f for f in (*(FIGURES if figures else ()), *TABLES)
                                                                      if not (out / f).exists()])
        (out / "metrics.json").write_text(json.dumps(m, indent=2))
        raise
    return m


def _write_tables(user: UserDesign, out: Path) -> None:
    """The three TABLES of a design in the user's frame (`write_outputs`)."""
    cols = ("x", "y", "z")[:user.dim]
    if user.dim == 2:
        theta0 = np.full(len(user.s), user.theta0)  # the clamp angle: the file alone is the design
        write_csv(out / "natural_shape.csv", {"s": user.s, "kappa0": user.kappa0, "x": user.natural[:, 0],
                                              "y": user.natural[:, 1], "theta0": theta0})
    else:
        d1 = user.natural_frames[:, 0]
        write_csv(out / "natural_shape.csv", {"s": user.s, **{c: user.natural[:, k] for k, c in enumerate(cols)},
                                              "kappa1": user.kappa0[:, 0], "kappa2": user.kappa0[:, 1],
                                              "tau": user.kappa0[:, 2], "d1x": d1[:, 0], "d1y": d1[:, 1],
                                              "d1z": d1[:, 2]})
    write_csv(out / "deformed_shape.csv", {"s": user.s_points, **{c: user.curve[:, k] for k, c in enumerate(cols)},
                                           **{f"{c}_measured": user.measured[:, k] for k, c in enumerate(cols)}})
    dense = {"s": user.dense[:, 0], **{c: user.dense[:, 1 + k] for k, c in enumerate(cols)}}
    if user.dense_theta is not None:
        dense["theta"] = user.dense_theta
    write_csv(out / "deformed_curve.csv", dense)


def draw_figures(result: DesignResult, target: Target, out_dir: str | Path,
                 tensorboard: TensorBoardCallback | None = None, effects=None) -> list:
    """Submit the four FIGURES of a design into out_dir (`rodnet.figures.submit`: drawn in the figure worker
    when one runs, else here and now); returns their `Drawing`s, for `write_outputs(drawings=...)` to wait on.

    tensorboard: the run's callback, made with final_figures=False: its final shape and kappa0 images are
    then these PNGs' pixels, from the same rendering. effects: the scene's loads, named with their values in
    the shape figure's title (`loads_text`)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    user = to_user(result, target)
    frame, unit = user.frame, user.unit
    history = {k: np.asarray(result.history[k], dtype=float) for k in ("iteration", "loss", "e")}
    if "level" in result.history:
        history["level"] = np.asarray(result.history["level"], dtype=float)
    keep = tensorboard is not None
    space = user.dim == 3
    drawings = [
        submit("shape3d" if space else "shape", out / "deformed_shape.png", keep=keep, deformed=user.deformed,
               measured=user.measured, clean=user.clean, title=shape_title(result, target.name, frame, effects),
               unit=unit),
        submit("natural3d" if space else "natural", out / "natural_shape.png", natural=user.natural,
               deformed=user.deformed, unit=unit),
        submit("darboux", out / "kappa0.png", keep=keep, s=user.s, u0=user.kappa0, unit=unit) if space else
        submit("kappa", out / "kappa0.png", keep=keep, s=user.s, kappa=user.kappa0, unit=unit),
        submit("loss", out / "loss.png", history=history, sigma=_sigma(result), length=result.length,
               title=_loss_title(result, frame))]
    if keep:
        tensorboard.final_images(drawings[0], drawings[2])
    return drawings


# -- figures -----------------------------------------------------------------------------------------------
TITLE_NAME_CHARS = 30  # a target name longer than this is shortened to its file's name in a figure title


def short_name(name: str) -> str:
    """A target's name for a figure title: 'file:/long/dir/scan_017.txt' -> 'scan_017.txt' (also an image's)
    when the whole would not fit on the title's line; other names as they are, cut to TITLE_NAME_CHARS."""
    kind, sep, path = name.partition(":")
    if sep and kind in ("file", "image") and len(name) > TITLE_NAME_CHARS:
        name = Path(path).name
    return name if len(name) <= TITLE_NAME_CHARS else name[:TITLE_NAME_CHARS - 3] + "..."


def loads_record(effects) -> list[dict]:
    """metrics.json's `loads`: each effect's name and values, e.g. [{name: gravity, weight: 1.0},
    {name: tip_force, fx: 0.0, fy: -0.5}] (in units of rho A g, as configured)."""
    from dataclasses import asdict

    return [dict(name=e.name, **{k: float(v) for k, v in asdict(e).items()}) for e in effects or ()]


def loads_text(effects) -> str:
    """'gravity, tip_force (fx = 0, fy = -0.5)': the loads with their values, for titles (gravity of weight 1
    is written 'gravity')."""
    parts = []
    for rec in loads_record(effects):
        name, values = rec.pop("name"), rec
        if name == "gravity" and values.get("weight") == 1.0:
            values = {}
        parts.append(name + (" (" + ", ".join(f"{k} = {v:g}" for k, v in values.items()) + ")" if values else ""))
    return ", ".join(parts)


def shape_title(result: DesignResult, name: str, frame: Frame | None = None, effects=None) -> str:
    """'name: eta = 10, sigma = 0.001 (given)\ne = ..., e/floor = ...' for the shape figure (user's units), and
    a third line with the loads and their values when they are more than gravity. A long file name is
    shortened to the file's (`short_name`), so that sigma and e are never cut off."""
    frame = frame or Frame()
    sigma = _sigma(result)
    source = "estimated" if result.sigma_estimated is not None else "given"
    sig = "unknown" if sigma is None else (f"{frame.length(sigma):.3g} ({source})" if sigma else "0 (no noise)")
    factor = floor_factor(getattr(result, "dim", 2), getattr(result, "placement", "fixed"))
    floor = f", e/floor = {result.e * result.length / (factor * sigma):.2f}" if sigma else ""
    loads = loads_text(effects)
    stopped = " (interrupted)" if result.interrupted else ""
    return (f"{short_name(name)}: eta = {result.eta:g}, sigma = {sig}\n"
            f"e = {frame.length(result.e * result.length):.3g}{floor}{stopped}"
            + (f"\nloads: {loads}" if loads and loads != "gravity" else ""))


def _loss_title(result: DesignResult, frame: Frame | None = None) -> str:
    """How the run stopped, and, when a baseline was returned, that it was (the curves are the optimiser's)."""
    if result.iterations == 0 and result.optimizer in ("", "none"):
        return f"{result.stop_reason}: scored as is, no iterations"
    if result.iterations == 0 and result.converged:
        return f"0 iterations: the initial design already meets the {result.stop_reason} stop"
    title = f"{result.iterations} iterations, stop: {result.stop_reason}"
    if result.chosen not in ("iterate", None):
        e = (frame or Frame()).length(result.e * result.length)
        title += f"\nreturned the {result.chosen} design instead (e = {e:.3g}), not the optimiser's"
    return title


def plot_rod(path: str | Path, s, kappa0, x, y, theta0: float, title: str = "", measured=None) -> Path:
    """Natural (dashed) and deformed (solid) shape, and kappa0(s), side by side (`rod_figure`), saved to path."""
    return save_figure(rod_figure(s, kappa0, x, y, theta0, title, measured), path, dpi=120)


def rod_figure(s, kappa0, x, y, theta0: float, title: str = "", measured=None):
    """simulate.py's figure: the natural and deformed shapes (the legend below them, clear of the clamp and the
    tick labels) and kappa0(s)."""
    nat = natural_shape(s, kappa0, theta0, (x[0], y[0]))
    fig = _figure((10, 4.2), constrained=True)  # simulate's one figure: its title is the caller's
    ax, bx = fig.subplots(1, 2)
    ax.plot(nat[:, 0], nat[:, 1], "--", color="tab:blue", label="natural shape")
    ax.plot(x, y, "-", color="tab:green", lw=2, label="deformed under its loads")
    if measured is not None:
        ax.plot(measured[:, 0], measured[:, 1], ".", color="k", ms=3, label="measured")
    ax.plot([x[0]], [y[0]], "ks", ms=6)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3, fontsize=8, frameon=False)  # below the axes
    ax.set_title(title)
    bx.plot(s, kappa0, color="tab:red")
    bx.set_xlabel("s (m)")
    bx.set_ylabel("natural curvature kappa0 (1/m)")
    bx.grid(alpha=0.3)
    return fig


# -- TensorBoard -------------------------------------------------------------------------------------------
class TensorBoardCallback(Callback):
    """Logs to TensorBoard what changes during a design, one step per iteration:

    - `loss`, `e`, `grad_norm`, and against the noise floor where sigma is known (docs/physics.md §6.2):
      `floor/e_over_floor` = e / (1.2533 sigma) and `floor/loss_over_floor` = loss / (2 sigma^2), the loss of a
      fit equal to the clean curve;
    - `optimizer/damping` (Levenberg-Marquardt's lambda) and `optimizer/accepted_step_ratio` (1 / trial steps
      of the iteration, when the record carries `trials`) for gauss_newton, `optimizer/step_size` for the
      others (the scheduled learning rate of Adam, the accepted line-search step of L-BFGS), from iteration 1;
    - `solver/newton_iterations` of the warm-started forward solve, and `solver/residual` only where it is
      not zero;
    - `continuation/level`: the continuation's level t of each iteration (load and shape factor; 1: the problem
      asked), from the first level below 1 on;
    - the shape and kappa0 figures every `every` iterations (k, 2k, ...; not iteration 0, whose figure would
      only delay the first step) and at the end, in the user's frame (`frame`), and an hparams summary. With
      final_figures=False the final two are the run's PNGs, handed over by `draw_figures` (one rendering for
      both; docs/architecture.md, "Figures"), and drawn here at close only if they never come.

    A run with no iterations (a baseline scored alone) gets its final scalars and figures at step 0.
    hparams: the run's settings to record (str/int/float/bool values); optimizer: its name, when the design
    does not say it in `on_start`.
    """

    def __init__(self, log_dir: str | Path, every: int = 10, hparams: dict | None = None,
                 optimizer: str | None = None, frame: Frame | None = None, final_figures: bool = True):
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"every must be an integer >= 1, got {every!r}")
        self.log_dir = Path(log_dir)
        self._writer = None
        self.every = every
        self.hparams = dict(hparams or {})
        self.optimizer = optimizer
        self.frame = frame or Frame()  # the shapes are drawn in the user's frame
        self.points: np.ndarray | None = None
        self._last: IterationRecord | None = None
        self._sigma: tuple[float, float] | None = None  # (sigma, S) of the run, for the floor scalars
        self._continued = False  # whether the run walks continuation levels (docs/design.md §8)
        self._drawings: list = []  # (tag, step, rodnet.figures.Drawing) submitted and not yet written
        # the final figures: drawn at on_end (final_figures), or given by `final_images` (the run's PNGs) and
        # drawn by close() only when they were not
        self.final_figures = final_figures
        self._final: tuple | None = None  # the final figures' arguments, while they are owed

    @property
    def writer(self):
        """The SummaryWriter, opened on first use: a run refused before it starts leaves no event file."""
        if self._writer is None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(log_dir=str(self.log_dir))
        return self._writer

    def on_start(self, info: dict) -> None:
        self.optimizer = info.get("optimizer") or self.optimizer
        if info.get("points") is not None:
            self.points = np.asarray(info["points"])
        if info.get("sigma") and info.get("length"):
            self._sigma = float(info["sigma"]), float(info["length"])

    def on_iteration(self, record: IterationRecord) -> None:
        w, i = self.writer, record.iteration
        scalars = {"loss": record.loss, "e": record.e, "grad_norm": record.grad_norm}
        if self._sigma:
            sigma, length = self._sigma
            scalars["floor/e_over_floor"] = record.e * length / (FLOOR * sigma)
            scalars["floor/loss_over_floor"] = record.loss / (2.0 * sigma**2)
        if self.optimizer == "gauss_newton":
            scalars["optimizer/damping"] = record.lr
            trials = getattr(record, "trials", None)
            if trials:
                scalars["optimizer/accepted_step_ratio"] = 1.0 / trials
        elif i:  # iteration 0 took no step
            scalars["optimizer/step_size"] = record.lr
        if record.residual:
            scalars["solver/residual"] = record.residual
        if self._continued or getattr(record, "load", 1.0) < 1.0:  # the continuation's level, 1: the problem asked
            self._continued = True
            scalars["continuation/level"] = record.load
        scalars["solver/newton_iterations"] = record.newton_iterations
        for name, value in scalars.items():
            if value is not None and math.isfinite(value):
                w.add_scalar(name, value, i)
        if i and i % self.every == 0:  # not at iteration 0: a run that stops there is drawn once, by on_end
            self._figures(record.iteration, record.curve, record.points, record.s_nodes, record.kappa0, record.e)
        self._last = record

    def _figures(self, step: int, curve, points, s_nodes, kappa0, e: float) -> None:
        """Submit the step's two figures (rodnet.figures: drawn in the figure worker when one runs); each is
        written once drawn, and close() waits for the last."""
        f = self.frame
        space = np.asarray(curve).shape[-1] == 3
        kappa = dict(u0=np.asarray(kappa0) * f.factor) if space else dict(kappa=np.asarray(kappa0) * f.factor)
        self._drawings += [
            ("shape/deformed", step, submit("shape3d" if space else "shape", deformed=f.to_user(np.asarray(curve)),
                                            measured=f.to_user(np.asarray(points)), clean=None,
                                            title=f"iteration {step}: e = {e:.3g}", unit=f.unit)),
            ("shape/kappa0", step, submit("darboux" if space else "kappa", s=np.asarray(s_nodes) / f.factor,
                                          unit=f.unit, **kappa))]
        self._write_images(wait=False)

    def _write_images(self, wait: bool) -> None:
        """Add the drawn figures to the event file, in order; wait: every one (else those drawn so far)."""
        while self._drawings and (wait or self._drawings[0][2].done):
            tag, step, drawing = self._drawings[0]
            self.writer.add_image(tag, drawing.result(), step, dataformats="HWC")
            self._drawings.pop(0)  # only once written: a Ctrl-C inside add_image leaves it for close() to write

    def on_end(self, result: DesignResult) -> None:
        last = self._last
        if last is None:  # nothing iterated: the result is step 0
            self.writer.add_scalar("loss", result.loss, 0)
            self.writer.add_scalar("e", result.e, 0)
            if self.points is not None:
                self._final = (0, result.curve.numpy(), self.points, result.s.numpy(), result.kappa0.numpy(),
                               result.e)
        elif last.iteration == 0 or last.iteration % self.every:
            self._final = (last.iteration, last.curve, last.points, last.s_nodes, last.kappa0, last.e)
        if self.final_figures and self._final is not None:
            self._figures(*self._final)
            self._final = None
        hp = {k: (v if isinstance(v, (int, float, str, bool)) else str(v)) for k, v in self.hparams.items()}
        hp.update(surrogate=result.surrogate, optimizer=result.optimizer, eta=result.eta,
                  sigma=result.sigma if result.sigma is not None else -1.0, n_points=result.n_points)
        sigma = _sigma(result)
        final = dict(e=result.e, e_clean=result.e_clean, e_init=result.e_init, iterations=result.iterations,
                     wall_time_s=result.wall_time_s, converged=float(result.converged),
                     e_over_floor=result.e * result.length / (FLOOR * sigma) if sigma else None,
                     stable=None if result.stable is None else float(result.stable))
        self.writer.add_hparams(hp, {f"hparam/{k}": v for k, v in final.items() if v is not None}, run_name=".")
        self.writer.flush()

    def final_images(self, shape, kappa) -> None:
        """The final shape and kappa0 images are these `Drawing`s' pixels (`draw_figures`), if still owed."""
        if self._final is not None:
            self._drawings += [("shape/deformed", self._final[0], shape), ("shape/kappa0", self._final[0], kappa)]
            self._final = None

    def close(self) -> None:
        """Write the figures still being drawn (the final ones too, when no `final_images` came), then close the
        event file."""
        try:
            if self._final is not None:
                self._figures(*self._final)
                self._final = None
            self._write_images(wait=True)
        finally:
            if self._writer is not None:
                self._writer.close()


__all__ = ["FIGURES", "FLOOR", "METRIC_KEYS", "TensorBoardCallback", "draw_figures", "kappa_figure", "loads_record",
           "loads_text", "loss_figure", "metrics", "natural_figure", "natural_shape", "plot_rod", "rod_figure",
           "save_figure", "shape_figure", "write_csv", "write_outputs"]
