"""The run's figures (matplotlib's Figure, never pyplot), drawn in this process or in a second one.

What is drawn: `shape_figure` (measured points against the deformed design), `natural_figure`, `kappa_figure` and
`loss_figure`, and for a rod in space `shape3d_figure` (two orthogonal views and a 3D one), `natural3d_figure` and
`darboux_figure` (kappa1, kappa2, tau along s); each a function of plain arrays and numbers, so that any process
can draw it.

Why a second process (docs/architecture.md, "Figures"): a default run's figures cost about as much as its design,
importing matplotlib (about 0.5 s) and drawing its small figures (50-120 ms each), and Python threads would not
overlap that work with the design (the interpreter lock). `start_worker()`, called (through
scripts/figure_worker.py) by scripts/train.py before it imports torch, starts a second Python process that runs
this file alone (not the package, which imports torch): it imports matplotlib while the parent imports torch,
then draws whatever the run `submit`s while the run goes on. Without a worker (a library user, or the
environment variable RODNET_FIGURE_WORKER=0) `submit` draws at once, here; a worker that dies is replaced by
drawing here, with a warning. Either way the same function draws the same figure.
"""

from __future__ import annotations

import atexit
import collections
import logging
import math
import os
import pickle
import queue
import signal
import subprocess
import sys
import threading
import traceback
from pathlib import Path

import numpy as np

log = logging.getLogger("rodnet.figures")
FLOOR = math.sqrt(math.pi / 2)  # E|r| / sigma for 2-D Gaussian noise of sigma per axis (docs/physics.md §6.2)


# -- the figures -------------------------------------------------------------------------------------------
def _figure(size, top: float = 0.15, left: float = 0.8, bottom: float = 0.55, right: float = 0.15,
            constrained: bool = False):
    """A Figure of `size` (w, h) inches whose axes area has fixed margins (inches) for tick labels, axis labels
    and a title of `top`. Why fixed: a layout engine measures every text by drawing it once more, which doubles
    the cost of a small figure; these figures have known texts, so their margins are known too."""
    from matplotlib.figure import Figure

    if constrained:
        return Figure(figsize=size, layout="constrained")
    w, h = size
    fig = Figure(figsize=size)
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h)
    return fig


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Save `fig` to path; a PNG is compressed fast (zlib level 1 against 6: 1.2x the bytes in 0.6x the time)."""
    png = str(path).lower().endswith(".png")
    fig.savefig(path, dpi=dpi, **(dict(pil_kwargs={"compress_level": 1}) if png else {}))
    return Path(path)


def pixels(fig, dpi: int = 80) -> np.ndarray:
    """The figure drawn to an (H, W, 3) uint8 array, without pyplot (TensorBoard's add_figure needs pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig.set_dpi(dpi)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


LEGEND_IN = 0.3  # inches below the axes' x label for a one-row legend (outside the axes: it never hides the rod)
TITLE_LINE_IN = 0.17  # inches per line of a 9-point title


def _title_top(title: str) -> float:
    """The top margin (inches) of a title of that many lines."""
    return 0.15 + TITLE_LINE_IN * (title.count("\n") + 1) if title else 0.15


def _labels(unit: str) -> tuple[str, str]:
    """('(m)', '(1/m)'), ('(px)', '(1/px)') or ('(file units)', '(1/file unit)'): a length's and a curvature's
    axis units, for the user's unit (`rodnet.targets.Frame.unit`): metres only when the lengths are metres."""
    one = {"m": "m", "px": "px", "file units": "file unit"}.get(unit, unit)
    return f"({unit})", f"(1/{one})"


def shape_figure(deformed: np.ndarray, measured: np.ndarray, clean: np.ndarray | None = None, title: str = "",
                 unit: str = "m"):
    """Measured points against the designed rod's deformed shape (both (m, 2)), axes in `unit`.

    clean: the noise-free points (n, 2) when they are known and differ from the measured ones (a generated
    target, or points before the noise a run added); otherwise no clean curve is drawn. The legend sits below
    the axes, where it cannot cover the clamp or the ends (a U's ends are at its top).
    """
    fig = _figure((5.5, 4.8 + LEGEND_IN), top=_title_top(title), bottom=0.55 + LEGEND_IN)
    ax = fig.subplots()
    ax.plot(measured[:, 0], measured[:, 1], ".", color="k", ms=3, label="measured")
    if clean is not None and not (clean.shape == measured.shape and np.array_equal(clean, measured)):
        ax.plot(clean[:, 0], clean[:, 1], "-", color="0.6", lw=1, label="clean target (before noise)")
    ax.plot(deformed[:, 0], deformed[:, 1], "-", color="tab:green", lw=1.5, label="designed, deformed")
    _shape_axes(ax, deformed[0], unit)
    ax.set_title(title, fontsize=9)
    return fig


def natural_figure(natural: np.ndarray, deformed: np.ndarray, unit: str = "m"):
    fig = _figure((5.5, 4.5 + LEGEND_IN), bottom=0.55 + LEGEND_IN)
    ax = fig.subplots()
    ax.plot(natural[:, 0], natural[:, 1], "--", color="tab:blue", label="natural shape (unloaded)")
    ax.plot(deformed[:, 0], deformed[:, 1], "-", color="tab:green", alpha=0.6, label="deformed under its loads")
    _shape_axes(ax, natural[0], unit)
    return fig


def outside_legend(ax, fontsize: int = 8):
    """The axes' legend in one row at the figure's foot, below the x label (in the LEGEND_IN the figure keeps
    for it): outside the axes, so that it covers none of the data, whatever the shape."""
    n = len(ax.get_legend_handles_labels()[1])
    return ax.legend(loc="lower center", bbox_to_anchor=(0.5, 0.0), bbox_transform=ax.figure.transFigure,
                     ncol=max(n, 1), fontsize=fontsize, frameon=False, borderaxespad=0.2, handlelength=1.6,
                     columnspacing=1.2)


def _shape_axes(ax, clamp, unit: str = "m") -> None:
    """Clamp marker, equal axes in the user's unit, the legend below them."""
    ax.plot([clamp[0]], [clamp[1]], "ks", ms=6)
    ax.set_aspect("equal")
    length, _ = _labels(unit)
    ax.set_xlabel(f"x {length}")
    ax.set_ylabel(f"y {length}")
    outside_legend(ax)


def kappa_figure(s: np.ndarray, kappa: np.ndarray, unit: str = "m"):
    fig = _figure((5.5, 3.5))
    ax = fig.subplots()
    ax.plot(s, kappa, color="tab:red")
    length, curvature = _labels(unit)
    ax.set_xlabel(f"s {length}")
    ax.set_ylabel(f"natural curvature kappa0 {curvature}")
    ax.grid(alpha=0.3)
    return fig


def loss_figure(history: dict, sigma: float | None = None, length: float = 1.0, title: str = ""):
    """loss (mean |r_i|^2) and e (mean |r_i| / S) per iteration on a log axis, with their noise floors.

    The floors are what the true curve scores on points with Gaussian noise of sigma per axis at their
    true arc length: 2 sigma^2 for the loss and 1.2533 sigma / S for e (docs/physics.md §6.2). A run of few
    iterations (0 included) is drawn with markers, so one point still shows. history["level"], when given (one
    continuation level t per entry, 1: the problem asked; docs/design.md §8): a grey line where each level
    starts, labelled with its t, which explains the sawtooth (each level's loss is against its own shape).
    """
    from matplotlib.ticker import LogFormatter, MaxNLocator

    fig = _figure((5.5, 3.6), top=_title_top(title))
    ax = fig.subplots()
    it = np.asarray(history["iteration"], dtype=float)
    style = dict(marker="o", ms=4) if len(it) <= 30 else {}
    if len(it):
        ax.semilogy(it, np.maximum(history["loss"], 1e-300), color="tab:purple", label="loss", **style)
        ax.semilogy(it, np.maximum(history["e"], 1e-300), color="tab:orange", label="e", **style)
    if sigma:
        ax.axhline(2 * sigma**2, color="tab:purple", ls=":", lw=1, label=f"loss floor 2 sigma^2 = {2 * sigma**2:.2g}")
        e_floor = FLOOR * sigma / length
        ax.axhline(e_floor, color="tab:orange", ls="--", lw=1, label=f"e floor 1.2533 sigma / S = {e_floor:.2g}")
    _mark_levels(ax, it, history.get("level"))
    if len(it) <= 1:
        ax.set_xlim(-1.0, 1.0)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    # Plain '1e-06' tick labels: the default (mathtext 10^-6) parses TeX, ~0.2 s more for the first figure.
    ax.yaxis.set_major_formatter(LogFormatter(labelOnlyBase=True))
    ax.yaxis.set_minor_formatter(LogFormatter(labelOnlyBase=False))
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss = mean |r|^2,  e = mean |r| / S")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return fig



# -- rods in space -----------------------------------------------------------------------------------------------
def _xyz(name: str, a, rows: int | None = None) -> np.ndarray:
    """a as a finite (n, 3) float array (n >= 1, or n = rows), else ValueError naming it."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) < 1 or (rows is not None and len(arr) != rows):
        want = "(n, 3)" if rows is None else f"({rows}, 3)"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite")
    return arr


VIEWS = ((0, 1, "front (x-y)"), (2, 1, "side (z-y)"))  # the two orthogonal views: (horizontal, vertical, name)


def _space_panels(fig, title: str, width_3d: bool = True):
    """The axes of a figure in space: the front and side views and, with width_3d, a 3D view, in one row."""
    grid = fig.add_gridspec(1, 3 if width_3d else 2, wspace=0.35)
    axes = [fig.add_subplot(grid[0, k]) for k in range(2)]
    if width_3d:
        axes.append(fig.add_subplot(grid[0, 2], projection="3d"))
    if title:
        fig.suptitle(title, fontsize=9)
    return axes


def _view_axes(ax, h: int, v: int, name: str, clamp, unit: str, box) -> None:
    """One orthogonal view: the clamp marked, equal aspect over the common box (lo (3,), hi (3,))."""
    ax.plot([clamp[h]], [clamp[v]], "ks", ms=6)
    ax.set_aspect("equal", adjustable="box")
    lo, hi = box
    pad = 0.05 * float((hi - lo).max() or 1.0)
    ax.set_xlim(lo[h] - pad, hi[h] + pad)
    ax.set_ylim(lo[v] - pad, hi[v] + pad)
    length, _ = _labels(unit)
    ax.set_xlabel(f"{'xyz'[h]} {length}")
    ax.set_ylabel(f"{'xyz'[v]} {length}")
    ax.set_title(name, fontsize=8)


def _axes_3d(ax, clamp, unit: str, box) -> None:
    """The 3D view: the clamp marked, equal aspect (a box as long as the data on each axis)."""
    ax.plot([clamp[0]], [clamp[1]], [clamp[2]], "ks", ms=5)
    lo, hi = box
    ax.set_box_aspect(np.maximum(hi - lo, 1e-3 * float((hi - lo).max() or 1.0)))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    length, _ = _labels(unit)
    for axis, name in zip((ax.set_xlabel, ax.set_ylabel, ax.set_zlabel), "xyz"):
        axis(f"{name} {length}", fontsize=7, labelpad=-2)
    ax.tick_params(labelsize=6, pad=0)
    ax.view_init(elev=20, azim=-60, vertical_axis="y")  # y up, as in the two views (a hanging rod hangs down)
    ax.set_title("3D", fontsize=8)


def _box(*arrays) -> tuple[np.ndarray, np.ndarray]:
    pts = np.concatenate(arrays, 0)
    return pts.min(0), pts.max(0)


def shape3d_figure(deformed: np.ndarray, measured: np.ndarray, clean: np.ndarray | None = None, title: str = "",
                   unit: str = "m"):
    """Measured points (n, 3) against the designed rod's deformed shape (N, 3), in a front (x-y) and a side (z-y)
    view at equal aspect and in 3D, axes in `unit`.

    clean: the noise-free points (n, 3), drawn as a grey curve when known and unlike the measured ones (as in
    `shape_figure`). The legend sits below the panels.
    """
    deformed, measured = _xyz("deformed", deformed), _xyz("measured", measured)
    clean = None if clean is None else _xyz("clean", clean)
    if clean is not None and clean.shape == measured.shape and np.array_equal(clean, measured):
        clean = None
    fig = _figure((13.0, 4.4 + LEGEND_IN), top=_title_top(title) + 0.25, bottom=0.55 + LEGEND_IN, left=0.7,
                  right=0.3)
    axes = _space_panels(fig, title)
    box = _box(deformed, measured, *(() if clean is None else (clean,)))
    for ax, (h, v, name) in zip(axes[:2], VIEWS):
        ax.plot(measured[:, h], measured[:, v], ".", color="k", ms=3, label="measured")
        if clean is not None:
            ax.plot(clean[:, h], clean[:, v], "-", color="0.6", lw=1, label="clean target (before noise)")
        ax.plot(deformed[:, h], deformed[:, v], "-", color="tab:green", lw=1.5, label="designed, deformed")
        _view_axes(ax, h, v, name, deformed[0], unit, box)
    ax3 = axes[2]
    ax3.plot(measured[:, 0], measured[:, 1], measured[:, 2], ".", color="k", ms=2)
    if clean is not None:
        ax3.plot(clean[:, 0], clean[:, 1], clean[:, 2], "-", color="0.6", lw=1)
    ax3.plot(deformed[:, 0], deformed[:, 1], deformed[:, 2], "-", color="tab:green", lw=1.5)
    _axes_3d(ax3, deformed[0], unit, box)
    outside_legend(axes[0])
    return fig


def natural3d_figure(natural: np.ndarray, deformed: np.ndarray, unit: str = "m"):
    """The natural shape (N, 3) and the deformed one (M, 3), as `natural_figure`, in the front (x-y) and the side
    (z-y) views at equal aspect."""
    natural, deformed = _xyz("natural", natural), _xyz("deformed", deformed)
    fig = _figure((9.0, 4.3 + LEGEND_IN), top=0.35, bottom=0.55 + LEGEND_IN)
    axes = _space_panels(fig, "", width_3d=False)
    box = _box(natural, deformed)
    for ax, (h, v, name) in zip(axes, VIEWS):
        ax.plot(natural[:, h], natural[:, v], "--", color="tab:blue", label="natural shape (unloaded)")
        ax.plot(deformed[:, h], deformed[:, v], "-", color="tab:green", alpha=0.6, label="deformed under its loads")
        _view_axes(ax, h, v, name, natural[0], unit, box)
    outside_legend(axes[0])
    return fig


def darboux_figure(s: np.ndarray, u0: np.ndarray, unit: str = "m"):
    """The rest Darboux vector u0 (N, 3) = (kappa1, kappa2, tau) along s (N,), in 1/unit."""
    s = np.asarray(s, dtype=np.float64)
    if s.ndim != 1 or len(s) < 1:
        raise ValueError(f"s must have shape (N,), got {s.shape}")
    u0 = _xyz("u0", u0, rows=len(s))
    fig = _figure((5.5, 3.5 + LEGEND_IN), bottom=0.55 + LEGEND_IN)
    ax = fig.subplots()
    for k, (name, color) in enumerate((("kappa1", "tab:red"), ("kappa2", "tab:blue"), ("tau", "tab:purple"))):
        ax.plot(s, u0[:, k], color=color, label=name)
    length, curvature = _labels(unit)
    ax.set_xlabel(f"s {length}")
    ax.set_ylabel(f"rest Darboux vector u0 {curvature}")
    ax.grid(alpha=0.3)
    outside_legend(ax)
    return fig


def _mark_levels(ax, iteration: np.ndarray, level) -> None:
    """A vertical line at the first iteration of each continuation level after the first, labelled t = level."""
    if level is None or len(level) != len(iteration) or len(iteration) < 2:
        return
    level = np.asarray(level, dtype=float)
    starts = [k for k in range(len(level)) if k == 0 or level[k] != level[k - 1]]
    if len(starts) < 2:  # one level: no continuation to mark
        return
    if starts[1] == 1:  # the initial design's one entry, scored on the problem asked before the walk began
        starts = starts[1:]
    for k in starts:
        if k:
            ax.axvline(iteration[k], color="0.6", ls="-", lw=0.6, zorder=0)
        ax.text(iteration[k], 1.0, f" t={level[k]:.2g}", transform=ax.get_xaxis_transform(), rotation=90,
                va="top", ha="left", fontsize=6, color="0.4")


# -- drawing here or in the worker -------------------------------------------------------------------------
KINDS = {"shape": shape_figure, "natural": natural_figure, "kappa": kappa_figure, "loss": loss_figure,
         "shape3d": shape3d_figure, "natural3d": natural3d_figure, "darboux": darboux_figure}


def draw(kind: str, kwargs: dict, path: str | None = None, dpi: int | None = None, keep: bool = False):
    """Draw figure `kind` (a key of KINDS) with kwargs: saved to path as a PNG at dpi (default 110; returns None,
    or with keep the pixels it saved, so that one rendering serves a file and TensorBoard), or, without a path,
    its pixels (H, W, 3) uint8 at dpi (default 80)."""
    fig = KINDS[kind](**kwargs)
    if path is None:
        return pixels(fig, dpi or 80)
    if not str(path).lower().endswith(".png"):
        save_figure(fig, path, dpi or 110)
        return None
    rgb = pixels(fig, dpi or 110)
    from PIL import Image  # matplotlib's own PNG writer (Pillow), here without drawing the figure again

    Image.fromarray(rgb).save(path, format="png", compress_level=1, dpi=(dpi or 110,) * 2)
    return rgb if keep else None


class Drawing:
    """One submitted figure; result() waits for it and returns draw's value (the pixels, or None once saved)."""

    def __init__(self, job: tuple, worker: FigureWorker | None = None):
        self.job, self._value, self._lost = job, None, False
        self._ready = threading.Event()
        if worker is None:
            self._value = draw(*job)
            self._ready.set()

    @property
    def done(self) -> bool:
        """True once the answer is here (or the worker died, so that result() draws it here)."""
        return self._ready.is_set()

    def result(self):
        self._ready.wait()
        if self._lost:  # the worker died before it answered: drawn here, in the caller's thread
            self._value, self._lost = _here(self.job), False
        if isinstance(self._value, BaseException):
            raise self._value
        return self._value

    def _set(self, value, lost: bool = False) -> None:
        self._value, self._lost = value, lost
        self._ready.set()


# The worker runs this file, loaded by its path: importing the package `rodnet` would import torch, the very
# import the worker is there to run beside; this file needs only numpy and matplotlib.
BOOT = ("import importlib.util, sys; spec = importlib.util.spec_from_file_location('rodnet_figure_worker', "
        "sys.argv[1]); module = importlib.util.module_from_spec(spec); spec.loader.exec_module(module); "
        "module.serve()")


class FigureWorker:
    """This file's `serve` in a second Python process, behind two pipes: jobs go in as pickles, and the answers
    come back in order.

    Why two threads here (docs/architecture.md, "Figures"): a pipe holds about 64 kB, and one TensorBoard image
    is about 0.5 MB. If this process wrote its jobs and read the answers only when it wanted one, the worker
    would block writing an answer nobody reads, stop reading jobs, and the next job's write would block this
    process: each waiting for the other (issue 32 §0). So a receiving thread reads every answer as soon as it
    comes, and a sending thread writes the jobs, pickled at submit time (the caller may change its arrays
    afterwards); neither the run nor the worker ever blocks on the other. Both threads only move bytes; every
    figure is drawn in the worker, or, if it dies, here by `Drawing.result` in the caller's thread.
    """

    def __init__(self):
        self._proc = subprocess.Popen([sys.executable, "-c", BOOT, str(Path(__file__).resolve())],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self._lock = threading.Lock()
        self._pending: collections.deque[Drawing] = collections.deque()  # submitted, not yet answered, in order
        self._jobs: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self.alive, self._closing = True, False
        self._threads = [threading.Thread(target=f, name=f"rodnet-figures-{f.__name__.strip('_')}", daemon=True)
                         for f in (self._send, self._receive)]
        for t in self._threads:
            t.start()

    def submit(self, job: tuple) -> Drawing:
        try:
            data = pickle.dumps(job)
        except (pickle.PicklingError, TypeError, AttributeError) as err:
            log.warning(f"a figure job could not be sent to the figure worker ({err}); drawing it here")
            return Drawing(job)
        d = Drawing(job, self)
        with self._lock:
            if not self.alive:
                d._set(None, lost=True)
                return d
            self._pending.append(d)
        self._jobs.put(data)
        return d

    def _send(self) -> None:
        """The sending thread: write each job to the worker's stdin; None closes it (the worker then exits)."""
        stdin = self._proc.stdin
        while True:
            data = self._jobs.get()
            try:
                if data is None:
                    stdin.close()
                    return
                stdin.write(data)
                stdin.flush()
            except (OSError, ValueError) as err:
                self._fail(err)
                return

    def _receive(self) -> None:
        """The receiving thread: read every answer as it comes and hand it to its drawing, in order."""
        stdout = self._proc.stdout
        while True:
            try:
                status, value = pickle.load(stdout)
            except (OSError, EOFError, ValueError, pickle.UnpicklingError) as err:
                self._fail(err)
                return
            with self._lock:
                d = self._pending.popleft() if self._pending else None
            if d is None:  # an answer to nothing: the stream is out of step, so nothing more can be trusted
                self._fail(RuntimeError("an answer came for no submitted figure"))
                return
            d._set(value if status == "ok" else RuntimeError(f"drawing the {d.job[0]} figure failed in the "
                                                             f"figure worker:\n{value}"))

    def _fail(self, err: BaseException) -> None:
        """The worker is gone (or out of step): every unanswered figure is drawn here when asked for."""
        global _WORKER
        with self._lock:
            was_alive, self.alive = self.alive, False
            lost, self._pending = list(self._pending), collections.deque()
        if (was_alive and not self._closing) or lost:
            log.warning(f"the figure worker stopped ({type(err).__name__}: {err}); drawing in this process")
        for d in lost:
            d._set(None, lost=True)
        if _WORKER is self:
            _WORKER = None

    def close(self, timeout: float = 10.0) -> None:
        """Wait for every submitted figure, then end the worker: its stdin closes, it exits at once
        (`serve`), and this waits for that exit, so that no process is left behind (issue 32 §7)."""
        with self._lock:
            last = self._pending[-1] if self._pending else None
        if last is not None:
            last._ready.wait()
        self._closing = True
        self._jobs.put(None)
        try:
            self._proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        for t in self._threads:
            t.join(timeout=1.0)


def _here(job: tuple):
    """draw(*job) in this process; its exception is the drawing's value, raised by result()."""
    try:
        return draw(*job)
    except Exception as err:  # noqa: BLE001 (re-raised by Drawing.result)
        return err


_WORKER: FigureWorker | None = None


def start_worker() -> FigureWorker | None:
    """Start the figure worker of this process (once); None when RODNET_FIGURE_WORKER=0 or it cannot start."""
    global _WORKER
    if _WORKER is None and os.environ.get("RODNET_FIGURE_WORKER", "1") != "0":
        try:
            _WORKER = FigureWorker()
            atexit.register(stop_worker)
        except OSError as err:
            log.warning(f"no figure worker ({err}); figures are drawn in this process")
    return _WORKER


def stop_worker() -> None:
    """Wait for the worker's figures and end it (a no-op without one); see `FigureWorker.close`."""
    global _WORKER
    if _WORKER is not None:
        worker, _WORKER = _WORKER, None
        worker.close()


def submit(kind: str, path: str | Path | None = None, dpi: int | None = None, keep: bool = False,
           **kwargs) -> Drawing:
    """Draw figure `kind` (see `draw`) in the worker when one runs, else here and now; returns its `Drawing`."""
    job = (kind, kwargs, None if path is None else str(Path(path).absolute()), dpi, keep)  # the worker's cwd may differ
    worker = _WORKER
    return worker.submit(job) if worker is not None and worker.alive else Drawing(job)


def serve() -> None:
    """The worker's loop: import matplotlib and draw one small figure (fonts) at once, then answer each job
    from stdin on stdout until stdin closes. Ctrl-C is the parent's to handle: the worker ignores it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    inp, out = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # a stray print must not corrupt the answers
    draw("kappa", dict(s=[0.0, 1.0], kappa=[0.0, 1.0]), dpi=10)
    while True:
        try:
            job = pickle.load(inp)
        except EOFError:
            break
        try:
            answer = ("ok", draw(*job))
        except Exception:  # noqa: BLE001 (sent to the parent, which raises it)
            answer = ("error", traceback.format_exc())
        try:
            pickle.dump(answer, out)
            out.flush()
        except OSError:  # the parent is gone
            break
    # Every answer is written and flushed: leave without the interpreter's teardown (matplotlib's, ~0.1 s), so
    # that the parent, which waits for this exit, is not held up (`FigureWorker.close`).
    os._exit(0)


