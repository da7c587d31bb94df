"""Inverse design from a Hydra config: python scripts/train.py [GROUP=OPTION ...] [KEY=VALUE ...]

    python scripts/train.py --help                             # what it does, the groups, examples
    python scripts/train.py                                    # random target, eta = 10, sigma = 0.001, seed 0
    python scripts/train.py target=circle noise.sigma=0.003 surrogate=mlp optimizer=lbfgs
    python scripts/train.py target=letter_a rod.eta=8 loads=tip_force
    python scripts/train.py method=direct                      # the direct baseline alone, scored alike
    python scripts/train.py +experiment=paper_preset           # the paper's Algorithm 1 settings
    python scripts/train.py -m hydra/launcher=joblib seed=0,1,2 rod.eta=5,10,15   # summary.csv in the sweep dir
    python scripts/train.py target=file "target.path=scans/*.txt"   # many targets: one batched design
    python scripts/train.py -m hydra/launcher=joblib target=file "target.path=scans/*.txt" \
        target.shard=0/4,1/4,2/4,3/4                                # four jobs, one results.csv in the sweep dir

`train(cfg, out_dir)` is plain code (tests call it); `main` is the thin Hydra shell. Outputs land in Hydra's run
directory: config.yaml, metrics.json, natural_shape.csv, deformed_shape.csv, PNG figures, tensorboard/.
With several files (target.path a glob, a directory or a list: scripts/many_targets.py), `train_many` designs
them in one batched call: targets/<stem>/ holds each one's outputs, results.csv and results.md a row a target.
"""

# ruff: noqa: E402 (the BLAS thread setting below must precede the numpy and torch imports)
from __future__ import annotations

import os

# one BLAS thread, set before numpy loads (as scripts/benchmark.py does): numpy's lstsq and triangular solves in
# the fits and baselines are small, and on a busy machine contending BLAS threads made a 6-file run 5x slower
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import sys


def _draws(argv: list[str]) -> bool:
    """Whether this command will draw figures: a run (not --help, --cfg, ...) without both figures=false and
    tensorboard.enabled=false among its overrides."""
    if any(a.startswith(("--help", "-h", "--hydra-help", "--cfg", "-c", "--info", "--shell-completion"))
           for a in argv):
        return False
    return not {"figures=false", "tensorboard.enabled=false"} <= {a.lower() for a in argv}


if __name__ == "__main__" and _draws(sys.argv[1:]):  # the figure worker (rodnet.figures) imports matplotlib
    # while this process imports torch; imported as a module (tests, a launcher's jobs), train draws here
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import figure_worker

    figure_worker.start()

import json
import logging
import re
import time
from dataclasses import replace
from pathlib import Path

import hydra
import numpy as np
import torch
import yaml
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).parent))
from common import cli, device_of, dtype_of, rod_length, run_job, scene_from_cfg, solver_from_cfg  # noqa: E402
from many_targets import (  # noqa: E402
    PerTarget,
    TargetsBar,
    folder_names,
    result_row,
    shard_range,
    target_files,
    write_table,
)

from rodnet import Callback, Scene, assess, design, verify_design  # noqa: E402
from rodnet.baselines import direct_inverse, theory_inverse  # noqa: E402
from rodnet.export import FORMATS as EXPORT_FORMATS  # noqa: E402
from rodnet.export import export_design  # noqa: E402
from rodnet.export_space import export_space_design, write_stl  # noqa: E402
from rodnet.inverse.settings import CONTINUATION_AUTO_INITS, Continuation  # noqa: E402
from rodnet.report import TensorBoardCallback, draw_figures, loads_record, write_outputs  # noqa: E402
from rodnet.sensitivity import eta_interval, sensitivity  # noqa: E402
from rodnet.sensitivity_space import sensitivity_space  # noqa: E402
from rodnet.surrogates import SURROGATES  # noqa: E402
from rodnet.targets import frame_of, make_target, measure  # noqa: E402
from rodnet.user_design import to_user  # noqa: E402

log = logging.getLogger(__name__)
METHODS = ("learn", "theory", "direct")
STOPS_AT_START = {"discrepancy": "discrepancy", "first_order": "first-order", "loss_threshold": "loss_threshold",
                  "paper_threshold": "paper's threshold"}
NOT_IN_RUN_NAME = ("overwrite", "tensorboard.", "threads", "hydra.")  # overrides that do not change the design


class ProgressBar(Callback):
    """tqdm bar over iterations showing loss and e."""

    def __init__(self, total: int, enabled: bool = True):
        self.total, self.enabled, self.bar = total, enabled, None

    def on_start(self, info: dict) -> None:  # not before: the design validates its arguments first
        self.bar = tqdm(total=self.total, desc="design", disable=not self.enabled, dynamic_ncols=True)

    def on_iteration(self, record) -> None:
        if record.iteration:
            self.bar.update(1)
        self.bar.set_postfix(loss=f"{record.loss:.3e}", e=f"{record.e:.3e}")

    def on_end(self, result) -> None:
        if self.bar is not None:
            self.bar.close()


def build_target(cfg: DictConfig, path: str | None = None):
    """The measured target from cfg.target (make_target) and cfg.noise (measure, seeded by cfg.seed); path: one
    of the files of a many-target run in place of target.path."""
    params = OmegaConf.to_container(cfg.target, resolve=True)
    kind = params.pop("kind")
    params.pop("shard", None)
    if path is not None:
        params["path"] = path
    length = rod_length(cfg)
    measured = kind in ("file", "image")
    if measured and length is not None:  # the user knows the rod's length (in the user's units): no estimate
        params["length"] = length
    clean = make_target(kind, **params)
    noise = cfg.noise
    target = measure(clean, sigma=float(noise.sigma), known_sigma=bool(noise.known_sigma),
                     quantize=None if noise.quantize is None else float(noise.quantize),
                     rotate=float(noise.rotate), seed=int(cfg.seed), arc_length=str(cfg.get("arc_length", "known")))
    if not measured and length is not None:
        target = replace(target, length=length, length_known=True)
    return target


def fabrication_settings(cfg: DictConfig) -> tuple[float, tuple[str, ...]]:
    """rod.eta_uncertainty (null: 0, no interval) and export (a list from EXPORT_FORMATS), checked before solving."""
    uncertainty = cfg.rod.get("eta_uncertainty")
    uncertainty = 0.0 if uncertainty is None else float(uncertainty)
    eta_interval(1.0, uncertainty)  # ValueError naming eta_uncertainty unless in [0, 1)
    exports = cfg.get("export") or ()
    exports = (exports,) if isinstance(exports, str) else tuple(exports)
    if any(f not in (*EXPORT_FORMATS, "stl") for f in exports):
        raise ValueError(f"export must be a list from {[*EXPORT_FORMATS, 'stl']}, got {list(exports)}")
    radius = cfg.get("export_radius")
    if radius is not None and not (isinstance(radius, (int, float)) and float(radius) > 0):
        raise ValueError(f"export_radius must be the STL tube's radius > 0 (the user's units) or null, got {radius!r}")
    EXPORT_RADIUS["value"] = radius
    if "stl" in exports and export_radius(OmegaConf.to_container(cfg.rod.si) if cfg.rod.get("si") else None) is None:
        raise ValueError("export=[stl] needs the tube's radius: export_radius=R (the user's units) or rod.si.radius")
    return uncertainty, exports


def sensitivity_and_export(result, target, out_dir: Path, uncertainty: float, exports, effects, options,
                           material: dict | None = None) -> dict:
    """metrics.json's sensitivity over the eta interval (rodnet.sensitivity) and, with export, the natural shape's
    files and tolerance report in the run directory (rodnet.export_design; material: rod.si for pyelastica)."""
    if result.interrupted or getattr(result, "failed", False) or not bool(result.solution.converged.all()):
        return dict(sensitivity=None)
    if getattr(result, "dim", 2) == 3:
        return _sensitivity_and_export_space(result, target, out_dir, uncertainty, exports, effects, options,
                                             material)
    try:
        sens = sensitivity(result.kappa0, result.s, target.points, result.eta, uncertainty, s_points=result.s_points,
                           project=result.placement == "project", theta0=result.theta0, effects=effects,
                           options=options)
    except RuntimeError as err:  # no equilibrium near the design somewhere in the interval: say so, keep the design
        why = (f"sensitivity over eta (1 +- {uncertainty:g}) not computed: {err} (the design sits near a fold of "
               "its equilibrium branch, or eta_uncertainty is too wide)") + (
            f"; export {list(exports)} skipped: its tolerance report needs the same solves" if exports else "")
        log.warning(why)
        return dict(sensitivity=None, sensitivity_warning=why, eta_uncertainty=uncertainty, export=[])
    planar = tuple(f for f in exports if f != "stl")
    if planar:
        export_design(result, out_dir, formats=planar, eta_uncertainty=uncertainty, effects=effects, options=options,
                      material=material, frame=frame_of(target))
    if "stl" in exports:  # the planar natural shape as a printable tube too (rodnet.export_space)
        user = to_user(result, target)
        natural = np.column_stack((user.natural, np.zeros(len(user.natural))))
        write_stl(out_dir / "natural_shape.stl", natural * 1000.0, None, export_radius(material) * 1000.0)
    return dict(sensitivity=_sensitivity_in_user_frame(sens, frame_of(target)), eta_uncertainty=uncertainty,
                export=list(exports))


EXPORT_RADIUS: dict = {"value": None}  # export_radius from the config, for the STL tube (the user's units)


def export_radius(material: dict | None) -> float | None:
    """The STL tube's radius in the user's units: export_radius, else rod.si's radius (metres)."""
    if EXPORT_RADIUS["value"] is not None:
        return float(EXPORT_RADIUS["value"])
    return None if not material or material.get("radius") is None else float(material["radius"])


def _sensitivity_and_export_space(result, target, out_dir: Path, uncertainty: float, exports, effects, options,
                                  material: dict | None) -> dict:
    """`sensitivity_and_export` for a design in space: e over the eta interval (rodnet.sensitivity_space) and the
    STL tube, the 3D DXF polyline and the tolerance report (rodnet.export_space.export_space_design)."""
    frame = frame_of(target)
    clamp_frame = result.clamp_frame.numpy()
    keys = dict(clamp_frame=clamp_frame, b2=result.b2, twist_ratio=result.twist_ratio, gravity=result.gravity,
                effects=effects, options=options)
    try:
        sens = sensitivity_space(result.kappa0.numpy(), result.s.numpy(), target.points, result.eta, uncertainty,
                                 s_points=result.s_points.numpy(), project=result.placement == "project", **keys)
    except RuntimeError as err:
        why = f"sensitivity over eta (1 +- {uncertainty:g}) not computed: {err}" + (
            f"; export {list(exports)} skipped: its tolerance report needs the same solves" if exports else "")
        log.warning(why)
        return dict(sensitivity=None, sensitivity_warning=why, eta_uncertainty=uncertainty, export=[])
    if exports:
        export_space_design(to_user(result, target), out_dir, exports, eta=result.eta * frame.factor**3,
                            eta_uncertainty=uncertainty, radius=export_radius(material), b2=result.b2,
                            twist_ratio=result.twist_ratio, effects=effects, options=options)
    return dict(sensitivity=_sensitivity_in_user_frame(sens, frame), eta_uncertainty=uncertainty,
                export=list(exports))


def continuation_from_cfg(cfg: DictConfig) -> Continuation | None:
    """cfg.continuation as the design's settings: stages "auto" is on (Continuation's levels) from init=zero or
    random and off from a baseline; a number N: N levels below the problem asked (0: off)."""
    c = cfg.get("continuation") or {}
    stages, stage_iter = c.get("stages", "auto"), c.get("stage_iter")
    if stages == "auto":
        if cfg.init not in CONTINUATION_AUTO_INITS:
            return None
        stages = Continuation().stages
    if isinstance(stages, bool) or not isinstance(stages, int):
        raise ValueError(f"continuation.stages must be 'auto' or an integer >= 0, got {stages!r}")
    cont = Continuation(stages=stages, stage_iter=stage_iter, shape=bool(c.get("shape", True)))
    return cont if cont.stages else None


def run_name(overrides: list[str]) -> str:
    """A TensorBoard run name from the command line's overrides ('target=circle,rod.eta=15'), 'defaults' if none."""
    kept = [o for o in overrides if not o.lstrip("+~").startswith(NOT_IN_RUN_NAME)]
    name = re.sub(r"[^A-Za-z0-9._=,+@-]", "_", ",".join(kept))[:120]
    return name or "defaults"


def _baseline(cfg: DictConfig, target, eta: float, effects, options, n_nodes: int, device, dtype):
    """The theory or direct baseline alone, scored like a design: its stability verdict, and a wall time that
    includes the baseline's own cost."""
    t0 = time.perf_counter()
    inverse = theory_inverse if cfg.method == "theory" else direct_inverse
    kappa0 = inverse(target, eta, n_nodes=n_nodes, effects=tuple(effects))
    result = assess(kappa0, target, eta, label=cfg.method, solver_options=options, effects=effects, device=device,
                    dtype=dtype)
    scene = Scene(eta=eta, length=float(target.length), theta0=float(target.theta0), effects=tuple(effects))
    events = list(result.events)
    if result.stable is None:
        verdict = verify_design(result.kappa0[None].double().cpu(), scene, result.solution)
        if verdict["warning"]:
            events.append(f"warning: {verdict['warning']}")
        result = replace(result, stable=verdict["stable"], reached=verdict["reached_by_loading"],
                         reach_distance=verdict["loading_distance"], min_eigenvalue=verdict["min_eigenvalue"],
                         warning=verdict["warning"], events=events)
    return replace(result, wall_time_s=time.perf_counter() - t0)


def train(cfg: DictConfig, out_dir: str | Path | None = None, progress: bool = True,
          name: str = "defaults") -> dict:
    """Run the design (or a baseline) that cfg describes and write every output into out_dir.

    name: the TensorBoard run name (tensorboard/<name>/). Returns the metrics dict (also in metrics.json).
    Bad config values raise ValueError before any solve.
    """
    if out_dir is None:
        out_dir = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    out_dir = Path(out_dir)
    files = many_files(cfg)
    if files is not None:
        return train_many(cfg, out_dir, files, progress=progress, name=name)
    dtype, device, options, n_nodes, eta, effects, uncertainty, exports = run_settings(cfg)
    target = build_target(cfg)
    learn = cfg.method == "learn"
    if learn:
        continuation = continuation_from_cfg(cfg)
        torch.manual_seed(int(cfg.seed))  # the MLP's initial weights
        heads = {"components": 3} if target.dim == 3 else {}  # kappa1, kappa2, tau in space
        surrogate = hydra.utils.instantiate(cfg.surrogate, length=float(target.length), **heads)
        optimizer = hydra.utils.instantiate(cfg.optimizer)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    figures = bool(cfg.get("figures", True))

    hparams = dict(method=cfg.method, target=target.name, effects="+".join(e.name for e in effects),
                   seed=int(cfg.seed), init=cfg.init if learn else cfg.method, gradient=cfg.gradient,
                   max_iter=int(cfg.max_iter), dtype=cfg.dtype, n_nodes=n_nodes,
                   continuation_stages=(continuation.stages if continuation else 0) if learn else 0,
                   strict_method=bool(cfg.get("strict_method", False)))
    tb = None
    if cfg.tensorboard.enabled:
        tb = TensorBoardCallback(out_dir / "tensorboard" / name, every=int(cfg.tensorboard.every), hparams=hparams,
                                 optimizer=getattr(optimizer, "name", None) if learn else cfg.method,
                                 frame=frame_of(target), final_figures=not figures)
    try:  # the event file is closed last: its final figures are drawn while the run writes the rest
        if learn:
            callbacks = [ProgressBar(int(cfg.max_iter), enabled=progress), *([tb] if tb else [])]
            result = design(target, eta, surrogate=surrogate, optimizer=optimizer, callbacks=callbacks,
                            **design_options(cfg, device, dtype, n_nodes, options, effects))
        elif target.dim == 3:  # a baseline in space: the direct inverse, scored by the engine without iterations
            if cfg.method == "theory":
                raise ValueError("method=theory is the paper's planar baseline; a target in space has method=direct "
                                 "or learn")
            callbacks = [*([tb] if tb else [])]
            result = design(target, eta, callbacks=callbacks, **dict(
                design_options(cfg, device, dtype, n_nodes, options, effects), init="direct", max_iter=0))
        else:
            result = _baseline(cfg, target, eta, effects, options, n_nodes, device, dtype)
            if tb is not None:
                tb.on_start(dict(optimizer=cfg.method, points=target.points))
                tb.on_end(result)
        drawings = draw_figures(result, target, out_dir, tb, effects) if figures else None  # drawn meanwhile
        material = OmegaConf.to_container(cfg.rod.si, resolve=True) if cfg.rod.get("si") else None
        fabrication = sensitivity_and_export(result, target, out_dir, uncertainty, exports, effects, options,
                                             material)
        return write_outputs(result, target, out_dir, figures=figures, drawings=drawings, method=cfg.method,
                             seed=int(cfg.seed), scene=target.name, init=cfg.init if learn else cfg.method,
                             loads=loads_record(effects), **fabrication)
    finally:
        if tb is not None:
            tb.close()


def run_settings(cfg: DictConfig) -> tuple:
    """What every run checks and builds from cfg before it reads a target (one target or many): dtype, device,
    solver options, n_nodes, eta, effects, eta_uncertainty and exports. Bad values raise ValueError."""
    if cfg.method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {cfg.method!r}")
    torch.set_num_threads(int(cfg.get("threads", 1)))
    dtype, device = dtype_of(cfg), device_of(cfg)
    options, n_nodes = solver_from_cfg(cfg)
    scene = scene_from_cfg(cfg)
    return (dtype, device, options, n_nodes, float(scene.eta), scene.effects, *fabrication_settings(cfg))


def design_options(cfg: DictConfig, device, dtype, n_nodes: int, options, effects) -> dict:
    """rodnet.design's keywords from cfg, the same for one target or many (all but the targets, eta, the
    surrogate, the optimiser and the callbacks)."""
    st = cfg.stopping
    scene = scene_from_cfg(cfg)
    return dict(gravity=scene.gravity_direction, b2=scene.b2, twist_ratio=scene.effective_twist_ratio,
                init=cfg.init, gradient=cfg.gradient, max_iter=int(cfg.max_iter),
                loss_threshold=float(st.loss_threshold), rel_tol=float(st.rel_tol),
                discrepancy=None if st.discrepancy is None else float(st.discrepancy), placement=cfg.placement,
                device=device, dtype=dtype, n_nodes=n_nodes, solver_options=options, effects=effects,
                seed=int(cfg.seed), branch=cfg.branch, robust=bool(cfg.get("robust", False)),
                eta_uncertainty=float(cfg.rod.get("eta_uncertainty") or 0.0),
                continuation=continuation_from_cfg(cfg), strict_method=bool(cfg.get("strict_method", False)))


# -- many targets: one batched design over the files target.path names (scripts/many_targets.py) --------------
def many_files(cfg: DictConfig) -> list[str] | None:
    """The files of a many-target run (every file, before sharding), or None for a run on one target."""
    path = None if OmegaConf.is_missing(cfg.target, "path") else cfg.target.get("path")
    path = OmegaConf.to_container(path, resolve=True) if OmegaConf.is_config(path) else path
    return target_files(cfg.target.kind, path, cfg.target.get("shard"))


def _surrogate_by_name(cfg: DictConfig) -> tuple[str, dict]:
    """cfg.surrogate as rodnet.design's name and options: the engine then builds every rod's start as one
    target's run builds it (the same seeded draw, each regressed alone), so a rod's design does not depend on
    its batch. The single instance validates the config before any file is read."""
    single = hydra.utils.instantiate(cfg.surrogate, length=1.0)
    name = next((k for k, cls in SURROGATES.items() if type(single) is cls), None)
    if name is None:
        raise ValueError(f"many targets take surrogate=poly or surrogate=mlp, got {cfg.surrogate._target_!r}")
    params = {k: v for k, v in OmegaConf.to_container(cfg.surrogate, resolve=True).items()
              if k not in ("_target_", "batch", "length")}
    return name, params


def train_many(cfg: DictConfig, out_dir: str | Path, files: list[str], progress: bool = True,
               name: str = "defaults") -> dict:
    """Design the files (target.shard's slice of them) in one batched rodnet.design call.

    Each target's outputs go to out_dir/targets/<stem>/ (write_outputs, in its file's frame; the sensitivity
    over eta only where rod.eta_uncertainty is set: it costs about a design per target, done target by target);
    results.csv and results.md in out_dir hold a row per target. A file that cannot be read is reported in its
    row and the others are designed. Returns dict(results=rows, converged=all rows converged, failed=[paths not
    converged or unreadable], interrupted=...). Bad config values raise ValueError before any file is read.
    """
    out_dir = Path(out_dir)
    dtype, device, options, n_nodes, eta, effects, uncertainty, exports = run_settings(cfg)
    learn = cfg.method == "learn"
    if learn:
        torch.manual_seed(int(cfg.seed))
        sur_name, sur_options = _surrogate_by_name(cfg)
        optimizer = hydra.utils.instantiate(cfg.optimizer)
    chosen = shard_range(len(files), cfg.target.get("shard"))
    folders = folder_names(files)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))

    bar = TargetsBar(len(chosen), enabled=progress)
    t_read = time.perf_counter()
    targets, errors, seconds = {}, {}, {}
    for k in chosen:
        t0 = time.perf_counter()
        try:
            targets[k] = build_target(cfg, files[k])
        except (ValueError, OSError) as err:  # this file alone: report it, design the others
            errors[k] = str(err)
            log.warning(f"{files[k]}: {err}")
            bar.refused(len(errors))
        else:
            bar.update(1)  # the bars count the files read: a refused one is named in the postfix and the log
        seconds[k] = time.perf_counter() - t0
    if chosen and not targets:
        bar.close()
        first = next(iter(errors))
        raise ValueError(f"none of the {len(chosen)} files of target.path could be read; {files[first]}: "
                         f"{errors[first]}")
    read_s = time.perf_counter() - t_read
    order = list(targets)
    results, interrupted, design_s = {}, False, 0.0
    tbs = {}
    quiet = logging.getLogger("rodnet.inverse")  # every target's notes are in its metrics.json (events), not
    level = quiet.level                           # a screenful per target on the console
    quiet.setLevel(logging.WARNING)
    try:
        if order:
            bar.phase("design", len(order))
            t0 = time.perf_counter()
            if learn:
                callbacks = [bar]
                if cfg.tensorboard.enabled:
                    tbs = {i: TensorBoardCallback(out_dir / "targets" / folders[k] / "tensorboard" / name,
                                                  every=int(cfg.tensorboard.every), frame=frame_of(targets[k]),
                                                  hparams=dict(method="learn", target=targets[k].name,
                                                               seed=int(cfg.seed)))
                           for i, k in enumerate(order)}
                    callbacks.append(PerTarget([tbs[i] for i in range(len(order))], bar))
                out = design([targets[k] for k in order], eta, surrogate=sur_name, surrogate_options=sur_options,
                             optimizer=optimizer, callbacks=callbacks,
                             **design_options(cfg, device, dtype, n_nodes, options, effects))
            else:
                out = []
                for k in order:
                    out.append(_baseline(cfg, targets[k], eta, effects, options, n_nodes, device, dtype))
                    bar.update(1)
            design_s = time.perf_counter() - t0
            results = dict(zip(order, out))
            interrupted = any(r.interrupted for r in out)
    finally:
        quiet.setLevel(level)
        for tb in tbs.values():
            tb.close()
    bar.phase("write", len(results))
    t_write = time.perf_counter()
    material = OmegaConf.to_container(cfg.rod.si, resolve=True) if cfg.rod.get("si") else None
    config_text = _one_target_cfg(OmegaConf.to_container(cfg, resolve=True))
    rows = []
    for k in chosen:
        m = None
        if k in results:
            t0 = time.perf_counter()
            result, target, where = results[k], targets[k], out_dir / "targets" / folders[k]
            where.mkdir(parents=True, exist_ok=True)
            (where / "config.yaml").write_text(config_text.replace(PATH_SLOT, json.dumps(files[k])))
            figures = bool(cfg.get("figures", True))
            drawings = draw_figures(result, target, where, effects=effects) if figures else None  # drawn meanwhile
            fabrication = dict(sensitivity=None)  # rod.eta_uncertainty=null skips its solves (~ a design's each)
            if uncertainty > 0 or exports:
                fabrication = sensitivity_and_export(result, target, where, uncertainty, exports, effects, options,
                                                     material)
            m = write_outputs(result, target, where, figures=figures, drawings=drawings, method=cfg.method,
                              seed=int(cfg.seed), scene=target.name, init=cfg.init if learn else cfg.method,
                              loads=loads_record(effects), **fabrication)
            seconds[k] += time.perf_counter() - t0 + design_s / len(order)
            bar.update(1)
        rows.append(result_row(files[k], folders[k], m, errors.get(k), seconds[k]))
    bar.close()
    write_table(out_dir, rows)
    failed = [r["path"] for r in rows if r["status"] != "converged"]
    return dict(results=rows, converged=not failed, failed=failed, interrupted=interrupted, n_targets=len(rows),
                shard=cfg.target.get("shard"), read_s=read_s, design_s=design_s,
                write_s=time.perf_counter() - t_write)


PATH_SLOT = "'@target.path@'"  # where _one_target_cfg's text takes a file's path (a JSON string is YAML)


def _one_target_cfg(resolved: dict) -> str:
    """config.yaml of one target's folder: the run's (resolved) config without the shard, target.path at
    PATH_SLOT. Dumped once for the run: a dump per target costs 20-100 ms."""
    one = {**resolved, "target": {k: v for k, v in resolved["target"].items() if k != "shard"}}
    one["target"]["path"] = PATH_SLOT.strip("'")
    text = yaml.safe_dump(one, sort_keys=False)
    if text.count(PATH_SLOT) != 1:
        raise ValueError(f"cannot write the per-target config.yaml: {PATH_SLOT} is not one slot in it")
    return text


def _sensitivity_in_user_frame(sens: dict | None, frame) -> dict | None:
    """metrics.json's sensitivity with its length-like figures (e_*, tip_*) in the user's units."""
    if not sens:
        return sens
    out = dict(sens)
    for key, value in sens.items():
        if key.startswith(("e_", "tip_")) and value is not None:
            out[key] = (np.asarray(value, dtype=float) / frame.factor).tolist()
    return out


def design_points(points, eta: float, work_dir: str | Path, *overrides: str, name: str = "run") -> tuple:
    """Write points (n, 2) to work_dir/<name>.txt and design them in-process as `python scripts/train.py
    target=file target.path=... rod.eta=eta [overrides]` would (TensorBoard off), into work_dir/<name>.
    Returns (metrics, run dir, points file): for studies and tests that drive the CLI's own path."""
    import numpy as np
    from hydra import compose, initialize_config_dir

    work_dir = Path(work_dir)
    path = work_dir / f"{name}.txt"
    np.savetxt(path, np.asarray(points, dtype=float))
    with initialize_config_dir(config_dir=str(Path(__file__).resolve().parents[1] / "configs"), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["target=file", f"target.path={path}", f"rod.eta={eta}",
                                                      "tensorboard.enabled=false", *overrides])
    out = work_dir / name
    return train(cfg, out, progress=False), out, path


def summary_line(m: dict) -> str:
    """The run at a glance: target, eta, sigma, what ran, how it stopped, e against the noise floor, verdict."""
    floor = f", e/(1.2533 sigma) = {m['e_over_floor']:.2f}" if m.get("e_over_floor") else ""
    sig = m.get("sigma")
    unit = (m.get("frame") or {}).get("unit", "m")
    unit = "" if unit == "m" else f" {unit}"  # a file's own units, or pixels, are named; metres go unsaid
    sigma = "unknown" if sig is None else f"{sig:.3g}{unit}" + (" (estimated)" if m.get("sigma_source") ==
                                                                "estimated" else "")
    rod = f", length {m['length']:.4g}{unit} ({m['length_source']})" if m.get("length") is not None else ""
    baseline = m.get("chosen") not in (None, "iterate")
    chosen = (f"; chosen: {m['chosen']} (the optimiser's own design scored worse), learned_converged: "
              f"{str(bool(m.get('learned_converged'))).lower()}" if baseline else "")
    clean = f", e_clean = {m['e_clean']:.3g}" if m.get("e_clean") is not None else ""
    state = "converged" if m["converged"] else "NOT converged"
    walked = f" ({m['continuation_stages']} continuation levels)" if m.get("continuation_stages") else ""
    took = f"in {m['wall_time_s']:.2f} s"
    if m["method"] != "learn":
        how = f"{m['method']} baseline scored as is ({state}, no iterations) {took}"
    elif m["iterations"] == 0 and m["converged"] and m["stop_reason"] in STOPS_AT_START:
        how = (f"{m['surrogate']}/{m['optimizer']}: the initial ({m.get('init')}) design already meets the "
               f"{STOPS_AT_START[m['stop_reason']]} stop; no iterations needed {took}")
    elif baseline:
        learned = "converged" if m.get("learned_converged") else "NOT converged"
        own = (f", e_learned = {m['e_learned']:.4g}" if m.get("e_learned") is not None else "") + (
            f", e_over_floor_learned = {m['e_over_floor_learned']:.2f}" if m.get("e_over_floor_learned") else "")
        how = (f"learn {m['surrogate']}/{m['optimizer']} {learned} "
               f"(stop_reason_learned: {m.get('stop_reason_learned') or m['stop_reason']}{own}) after "
               f"{m['iterations']} iterations{walked} {took}; returned the {m['chosen']} design instead ({state})")
    else:
        how = (f"learn {m['surrogate']}/{m['optimizer']} {state} ({m['stop_reason']}) after {m['iterations']} "
               f"iterations{walked} {took}")
    return (f"{m['scene']} eta={m['eta']:g} sigma={sigma}{rod}: {how}: "
            f"e = {m['e']:.4g}{floor}{clean}; e_init = {m['e_init']:.4g}{chosen}"
            + (" [INTERRUPTED]" if m["interrupted"] else "")
            + (f"; stable={m.get('stable')}, reached_by_loading={m.get('reached_by_loading')}"
               if m.get("stable") is not None else "")
            + (f"\nWARNING: {m['warning']}" if m.get("warning") else ""))


def _task(cfg: DictConfig, out_dir: Path) -> int:
    """One run from the command line: train, print the summary, return the exit status."""
    hc = hydra.core.hydra_config.HydraConfig.get()
    old = hc.runtime.choices.get("scene")
    if old:
        log.warning(f"scene={old} is the old name of target={old} (the scene group was split into target, loads "
                    f"and noise)")
    m = train(cfg, out_dir, name=run_name(list(hc.overrides.task)))
    if "results" in m:
        return _many_status(m, out_dir)
    line = summary_line(m)
    print(line)
    _to_log_file(line)
    print(f"outputs in {out_dir}")
    if m.get("interrupted"):
        return 130
    if not m["converged"]:  # the outputs are written; the exit status says the design is not trustworthy
        why = next((e for e in reversed(m.get("events") or []) if e.startswith("not converged")), m["message"])
        print(f"NOT CONVERGED: {why}", file=sys.stderr)
        return 2
    return 0


def _to_log_file(text: str) -> None:
    """text into the run's train.log alone (the root logger's file handlers): the summary line, with its WARNING,
    is printed once on the console and kept in the log, where the design recorded its warning only at DEBUG."""
    record = logging.LogRecord(__name__, logging.INFO, __file__, 0, text, None, None)
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.FileHandler):
            handler.handle(record)


def _many_status(m: dict, out_dir: Path) -> int:
    """A many-target run's summary and exit status: 0 all converged, 2 naming the targets that did not (an
    unreadable file with its reason), 130 interrupted."""
    rows = m["results"]
    done = sum(r["status"] == "converged" for r in rows)
    shard = f" (shard {m['shard']})" if m.get("shard") is not None else ""
    print(f"{len(rows)} targets{shard}: {done} converged, {len(rows) - done} not; read and fitted in "
          f"{m['read_s']:.2f} s, one batched design in {m['design_s']:.2f} s, outputs in {m['write_s']:.2f} s")
    print(f"outputs in {out_dir}: results.csv, results.md, targets/<name>/")
    if m.get("interrupted"):
        return 130
    if m["failed"]:
        print(f"NOT CONVERGED: {len(m['failed'])} of {len(rows)} targets:", file=sys.stderr)
        for r in rows:
            if r["status"] != "converged":
                print(f"  {r['path']}: {r['status']}", file=sys.stderr)
        return 2
    return 0


@hydra.main(config_path="../configs", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> int:
    return run_job(_task, cfg)


if __name__ == "__main__":
    cli(main)
