"""The Hydra shell's shared pieces: config -> rodnet objects, the CLI's error handling, and Hydra callbacks.

This is the only place that turns a DictConfig into typed arguments. `cli` and `run_job` give every app
(train, simulate, calibrate) the same exits: one clean `error: ...` line and status 1 for a bad config or one
Hydra cannot compose (no traceback, no half-written run directory), 130 on Ctrl-C. The callbacks are configured
in each app's config under hydra.callbacks: `RunDirGuard` refuses a run directory that already holds a run
(unless overwrite=true), `SweepSummary` tabulates a multirun of train.py.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException, MissingConfigException
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

import rodnet
from rodnet.scene import make_effect

DTYPES = {"float64": torch.float64, "float32": torch.float32}
CONFIG_ERRORS = (ValueError, TypeError, FileNotFoundError, OmegaConfBaseException, HydraException)
# What a run of these scripts leaves in its directory; a directory holding any of the first six holds a run.
RUN_MARKERS = (".hydra", "metrics.json", "simulate.json", "tensorboard", "multirun.yaml", "results.csv")
RUN_OUTPUTS = (*RUN_MARKERS, "config.yaml", "natural_shape.csv", "deformed_shape.csv", "deformed_curve.csv",
               "deformed_shape.png",
               "natural_shape.png", "kappa0.png", "loss.png", "rod.csv", "rod.png", "error.txt", "summary.csv",
               "summary.md", "natural_shape.dxf", "natural_shape.svg", "rod_pyelastica.npz", "build_rod.py",
               "tolerance.md", "tolerance.json", "calibration.csv", "fitted_rod.csv", "calibration.png",
               "results.md")
MANY_TARGETS = "targets"  # a many-target run's per-target folders: removed only beside its results.csv


# -- config -> rodnet ----------------------------------------------------------------------------------------
def dtype_of(cfg: DictConfig) -> torch.dtype:
    if cfg.dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {cfg.dtype!r}")
    return DTYPES[cfg.dtype]


def device_of(cfg: DictConfig) -> torch.device:
    try:
        device = torch.device(cfg.device)
    except RuntimeError:
        raise ValueError(f"device must be cpu or cuda (cuda:0, ...), got {cfg.device!r}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={cfg.device!r} was asked for, but torch sees no CUDA device")
    return device


def optional_number(value, name: str, positive: bool = True) -> float | None:
    """value as a finite float (> 0 where positive), None for None; otherwise a ValueError naming `name`."""
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v) or (positive and v <= 0):
        raise ValueError(f"{name} must be a {'number > 0' if positive else 'finite number'} or null, got {value!r}")
    return v


def rod_length(cfg: DictConfig) -> float | None:
    """cfg.rod.length as a number > 0, or None when it is not given."""
    return optional_number(cfg.rod.get("length"), "rod.length")


def scene_from_cfg(cfg: DictConfig) -> rodnet.Scene:
    rod = cfg.rod
    effects = tuple(make_effect(**OmegaConf.to_container(e)) for e in cfg.effects)
    length = rod_length(cfg) or 1.0  # train: the target sets the length
    kw = dict(length=length, theta0=float(rod.theta0), origin=tuple(rod.origin), effects=effects)
    # the rod in space (docs/physics.md "Rods in space"): absent keys keep the Scene's defaults
    for key in ("gravity", "clamp_frame"):
        if rod.get(key) is not None:
            kw[key] = tuple(tuple(v) if isinstance(v, Sequence) else v for v in OmegaConf.to_container(rod[key]))
    for key in ("b2", "poisson", "twist_ratio"):
        if rod.get(key) is not None:
            kw[key] = float(rod[key])
    if rod.get("si"):
        return rodnet.Scene.from_si(**{**OmegaConf.to_container(rod.si), "length": kw.pop("length")}, **kw)
    return rodnet.Scene(eta=float(rod.eta), **kw)


def solver_from_cfg(cfg: DictConfig) -> tuple[rodnet.SolverOptions, int]:
    sv = OmegaConf.to_container(cfg.solver)
    n_nodes = int(sv.pop("n_nodes"))
    return rodnet.SolverOptions(**sv), n_nodes


def natural_from_cfg(cfg: DictConfig, length: float, n_nodes: int, dtype, device) -> torch.Tensor:
    """The rest shape on the solver's n_nodes grid: kappa0 (1, N) for a planar rod, or u0 = (kappa1, kappa2, tau)
    (1, N, 3) when natural.value or natural.coeffs give three components or natural.path has those columns."""
    nat = cfg.natural
    s = np.linspace(0.0, length, n_nodes)
    if nat.kind == "constant":
        value = OmegaConf.to_container(nat.value) if isinstance(nat.value, ListConfig) else nat.value
        if isinstance(value, list):
            if len(value) != 3:
                raise ValueError(f"natural.value must be kappa0 or [kappa1, kappa2, tau], got {value!r}")
            kappa = np.tile(np.asarray(value, dtype=float), (n_nodes, 1))
        else:
            kappa = np.full_like(s, float(value))
    elif nat.kind == "poly":
        coeffs = OmegaConf.to_container(nat.coeffs)
        per = [c for c in coeffs if isinstance(c, list)]
        if per and (len(per) != len(coeffs) or len(per) != 3):
            raise ValueError(f"natural.coeffs must be kappa0's coefficients or three lists (kappa1, kappa2, tau), "
                             f"got {coeffs!r}")
        poly = lambda c: np.polynomial.polynomial.polyval(s, np.asarray(c, dtype=float))  # noqa: E731
        kappa = np.stack([poly(c) for c in per], -1) if per else poly(coeffs)
    elif nat.kind == "csv":
        kappa = rodnet.read_rest_shape(nat.path, s)
    else:
        raise ValueError(f"natural.kind must be constant, poly or csv, got {nat.kind!r}")
    return torch.as_tensor(kappa, dtype=dtype, device=device)[None]


# -- the CLI -------------------------------------------------------------------------------------------------
def one_line(err: BaseException) -> str:
    """An exception as one line: its message's lines joined, without Hydra's 'full_key' / 'object_type' noise,
    with the exception it was raised from (an instantiation's ImportError, say) in brackets."""
    lines = [ln.strip() for ln in str(err).replace(", set env var HYDRA_FULL_ERROR=1 to see chained exception", "")
             .splitlines() if ln.strip()]
    lines = [ln for ln in lines if not ln.startswith(("full_key:", "object_type=", "reference_type="))]
    text = ""
    for ln in lines:
        text += ln if not text else (" " if text.endswith(":") else "; ") + ln
    cause = err.__cause__
    if cause is not None and str(cause) and str(cause) not in text:
        text += f" ({type(cause).__name__}: {one_line(cause)})"
    return text or type(err).__name__


def _composition_error(err: BaseException) -> str:
    """Hydra's composition errors as one line, with the options of a missing one and old names mapped."""
    if isinstance(err, MissingConfigException):
        head = str(err).splitlines()[0].strip()
        options = f" (options: {', '.join(err.options)})" if err.options else ""
        group, _, name = (err.missing_cfg_file or "").rpartition("/")
        moved = {"scene": {"gravity": "loads=gravity", "tip_force": "loads=tip_force",
                           "tip_follower": "loads=tip_follower", "rubber_rod": "rod=rubber"}}
        hint = moved.get(group, {}).get(name)
        return head + (f": scene={name} is now {hint}" if hint else options)
    return one_line(err)


_SINGLE_RUN = False  # set by run_job once a single run (not a multirun's job) has run its task


def cli(main: Callable[[], object]) -> None:
    """Call a @hydra.main function so that a config Hydra cannot compose gives one `error: ...` line and exit 1.

    Why HYDRA_FULL_ERROR: without it Hydra prints its errors itself over several lines; with it, they reach
    us. A user who set it gets Hydra's full traceback as usual. A single run that ends, with any status, leaves
    by `leave` (an unexpected exception still ends the usual way, with its traceback).
    """
    full = os.environ.get("HYDRA_FULL_ERROR") == "1"
    os.environ["HYDRA_FULL_ERROR"] = "1"
    status: object = 0
    try:
        main()
    except (HydraException, OmegaConfBaseException) as err:
        if full:
            raise
        print(f"error: {_composition_error(err)}", file=sys.stderr)
        sys.exit(1)
    except SystemExit as stop:
        if not _SINGLE_RUN:
            raise
        status = stop.code
    if _SINGLE_RUN:
        leave(status)


def leave(status: object = 0) -> None:
    """End a finished single run now, without the interpreter's teardown (docs/architecture.md, "Leaving").

    Why: tearing down torch, SciPy and Hydra's modules takes about 0.5 s on this project's CPU, after every
    output is written (`benchmarks/bench_cli.py`'s "os._exit" rows). Before it leaves, the figure worker has
    written its last figure and exited (none is left behind), the log handlers are flushed and closed (Hydra's run log
    among them), and stdout and stderr are flushed. It steps aside (sys.exit: the interpreter ends the usual
    way) under a tracer or a profiler (a debugger, coverage, cProfile: they write at exit), with
    RODNET_FAST_EXIT=0, and when the script is not the program this interpreter was started for
    (sys.orig_argv; e.g. run by runpy from a test).
    status: sys.exit's code (None: 0; a string: printed, status 1)."""
    if (os.environ.get("RODNET_FAST_EXIT", "1") == "0" or sys.gettrace() is not None or sys.getprofile() is not None
            or sys.argv[0] not in getattr(sys, "orig_argv", ())):
        sys.exit(status)
    if isinstance(status, str):
        print(status, file=sys.stderr)
        status = 1
    figures = sys.modules.get("rodnet.figures")
    if figures is not None:
        figures.stop_worker()  # its last figures are written, and it has exited: no process is left behind
    import logging

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    os._exit(0 if status is None else int(status))


def run_job(task: Callable[[DictConfig, Path], int], cfg: DictConfig) -> int:
    """Run task(cfg, out_dir) -> exit status in Hydra's run directory, with the CLI's exits.

    A bad config (CONFIG_ERRORS) prints one `error: ...` line to stderr; a single run then removes what it and
    Hydra put in its directory (`clear_run`: the guard saw no run there before) and exits 1; a multirun job
    writes error.txt and returns 1, so the sweep goes on and `SweepSummary` reports it. A single run exits
    with the task's status; a multirun job returns it.
    """
    global _SINGLE_RUN
    hc = HydraConfig.get()
    out_dir = Path(hc.runtime.output_dir)
    multirun = hc.mode == RunMode.MULTIRUN
    _SINGLE_RUN = not multirun
    try:
        status = task(cfg, out_dir)
    except CONFIG_ERRORS as err:
        msg = f"error: {one_line(err)}"
        print(msg, file=sys.stderr)
        if multirun:
            (out_dir / "error.txt").write_text(msg + "\n")
            return 1
        _discard(out_dir, hc.job.name)
        sys.exit(1)
    except KeyboardInterrupt:
        print(f"interrupted; outputs so far in {out_dir}", file=sys.stderr)
        if multirun:
            raise
        sys.exit(130)
    if status and not multirun:
        sys.exit(status)
    return status


def finish_run(summary: str, out_dir: Path, converged: bool, why: str) -> int:
    """Print a run's summary line and where its outputs are; the exit status: 0 converged, 2 not (then stderr
    says why: the outputs are written, but the answer is not to be trusted)."""
    print(summary)
    print(f"outputs in {out_dir}")
    if not converged:
        print(f"NOT CONVERGED: {why}", file=sys.stderr)
        return 2
    return 0


def _discard(out_dir: Path, job_name: str) -> None:
    """Remove the outputs of a run that failed on its config, and the directory when nothing else is in it."""
    clear_run(out_dir, job_name)
    try:
        out_dir.rmdir()  # only when empty: anything else in it is not ours
    except OSError:
        pass


def holds_a_run(path: Path) -> list[str]:
    """The RUN_MARKERS that path holds (empty: no run there)."""
    return [m for m in RUN_MARKERS if (path / m).exists()]


def clear_run(path: Path, job_name: str) -> None:
    """Delete what a run of these scripts wrote into path (RUN_OUTPUTS and its log), and nothing else: the
    targets/ folder only where a many-target run's results.csv says it is ours."""
    ours = (MANY_TARGETS,) if (path / "results.csv").is_file() else ()
    for name in (*RUN_OUTPUTS, *ours, f"{job_name}.log"):
        p = path / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()


def _refuse(path: Path, markers: list[str], what: str) -> None:
    print(f"error: the {what} directory {path} already holds a run ({', '.join(markers)}); give "
          f"hydra.{'sweep' if what == 'sweep' else 'run'}.dir=... for a new one, or overwrite=true to replace it",
          file=sys.stderr)
    sys.exit(1)


class RunDirGuard(Callback):
    """Refuse to start in a directory that already holds a run, so two runs never interleave their logs and
    TensorBoard events. overwrite=true deletes the old run's outputs first (only the files these scripts
    write: `clear_run`), in the run directory or in each job directory of a sweep."""

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        path = Path(config.hydra.run.dir)
        markers = holds_a_run(path) if path.is_dir() else []
        if markers and not config.get("overwrite", False):
            _refuse(path, markers, "run")
        if markers:
            clear_run(path, config.hydra.job.name)

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        path = Path(config.hydra.sweep.dir)
        if not path.is_dir():
            return
        jobs = [p for p in sorted(path.iterdir()) if p.is_dir() and holds_a_run(p)]
        markers = holds_a_run(path) + [f"{p.name}/" for p in jobs]
        if markers and not config.get("overwrite", False):
            _refuse(path, markers, "sweep")
        for p in jobs:
            clear_run(p, config.hydra.job.name)
        clear_run(path, config.hydra.job.name)


SUMMARY_COLUMNS = ("job", "overrides", "status", "converged", "stop_reason", "iterations", "e", "e_over_floor",
                   "e_clean", "stable", "reached_by_loading", "wall_time_s")


def _all_of(values: list[str]) -> bool | None:
    """A many-target job's verdict from its rows' 'True'/'False'/'' cells: False if any is False, True if all
    are True, None (unknown) otherwise."""
    if "False" in values:
        return False
    return True if values and all(v == "True" for v in values) else None


def _many_target_row(path: Path) -> dict:
    """A many-target job's (a shard's) summary from its results.csv: status and converged over its targets,
    e the median over the targets designed, stable and reached_by_loading over them all (`_all_of`)."""
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    bad = sum(r["status"] != "converged" for r in rows)
    es = [float(r["e"]) for r in rows if r.get("e")]
    return dict(status="converged" if not bad else f"not converged ({bad} of {len(rows)} targets)",
                converged=not bad, e=float(np.median(es)) if es else None,
                stable=_all_of([r.get("stable", "") for r in rows]),
                reached_by_loading=_all_of([r.get("reached_by_loading", "") for r in rows]))


def _sweep_rows(sweep: Path) -> list[dict]:
    rows = []
    for job in sorted((p for p in sweep.iterdir() if (p / ".hydra" / "overrides.yaml").is_file()),
                      key=lambda p: (not p.name.isdigit(), int(p.name) if p.name.isdigit() else 0, p.name)):
        overrides = " ".join(OmegaConf.load(job / ".hydra" / "overrides.yaml"))
        row = dict(job=job.name, overrides=overrides)
        if (job / "results.csv").is_file():  # a many-target job (a shard): its verdict over its targets
            row.update(_many_target_row(job / "results.csv"))
        elif (job / "metrics.json").is_file():
            m = json.loads((job / "metrics.json").read_text())
            row.update({k: m.get(k) for k in SUMMARY_COLUMNS if k in m})
            row["status"] = ("interrupted" if m.get("interrupted") else "converged" if m.get("converged")
                             else "not converged")
        elif (job / "error.txt").is_file():
            row["status"] = (job / "error.txt").read_text().strip()
        else:
            row["status"] = "no outputs (crashed?)"
        rows.append(row)
    return rows


def _cell(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else str(v)


def gather_results(sweep: Path, jobs: list[str]) -> int:
    """The many-target jobs' (shards') results.csv, in job order, as one results.csv and results.md in the
    sweep directory (a job column first). Returns the number of rows (0: no job had a results.csv)."""
    rows, columns = [], None
    for job in jobs:
        path = sweep / job / "results.csv"
        if not path.is_file():
            continue
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            columns = columns or ["job", *reader.fieldnames]
            rows += [{"job": job, **r} for r in reader]
    if columns is None:
        return 0
    with (sweep / "results.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_short(r.get(k)) for k in columns) + " |" for r in rows]
    (sweep / "results.md").write_text("\n".join(lines) + "\n")
    return len(rows)


def _short(v: str | None) -> str:
    """A results.csv cell for the markdown table: numbers to 4 significant digits."""
    try:
        return f"{float(v):.4g}" if v not in (None, "", "True", "False") else (v or "")
    except ValueError:
        return v.replace("|", "\\|")


class SweepSummary(Callback):
    """After a multirun, write summary.csv and summary.md (one row per job: its overrides, status, stop,
    iterations, e, e/floor, e_clean, the verdicts stable and reached_by_loading, wall time) into the sweep
    directory, print the table, and exit with the worst status of the jobs (0 all converged, 1 a bad config, 2
    not converged). A job over many targets (a shard: target.shard=i/N) fills converged (all of its targets),
    e (their median), stable and reached_by_loading (all of them); the jobs' targets also gather, row by row,
    into one results.csv and results.md."""

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        sweep = Path(config.hydra.sweep.dir)
        if not sweep.is_dir():
            return
        rows = _sweep_rows(sweep)
        with (sweep / "summary.csv").open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=SUMMARY_COLUMNS, extrasaction="ignore")
            writer.writeheader()
            writer.writerows({k: r.get(k) for k in SUMMARY_COLUMNS} for r in rows)
        lines = ["| " + " | ".join(SUMMARY_COLUMNS) + " |", "|" + "---|" * len(SUMMARY_COLUMNS)]
        lines += ["| " + " | ".join(_cell(r.get(k)).replace("|", "\\|") for k in SUMMARY_COLUMNS) + " |"
                  for r in rows]
        (sweep / "summary.md").write_text("\n".join(lines) + "\n")
        print("\n".join(lines))
        print(f"summary of {len(rows)} jobs in {sweep / 'summary.csv'} and {sweep / 'summary.md'}")
        gathered = gather_results(sweep, [r["job"] for r in rows])
        if gathered:
            print(f"{gathered} targets of every job in {sweep / 'results.csv'} and {sweep / 'results.md'}")
        statuses = [r["status"] for r in rows]
        if any(s.startswith(("error", "no outputs")) for s in statuses):
            sys.exit(1)
        if any(s != "converged" for s in statuses):
            sys.exit(2)
