"""Inverse design from a Hydra config: python scripts/train.py [GROUP=OPTION ...] [KEY=VALUE ...]

    python scripts/train.py --help                             # what it does, the groups, examples
    python scripts/train.py                                    # random target, eta = 10, sigma = 0.001, seed 0
    python scripts/train.py target=circle noise.sigma=0.003 surrogate=mlp optimizer=lbfgs
    python scripts/train.py target=letter_a rod.eta=8 loads=tip_force
    python scripts/train.py method=direct                      # the direct baseline alone, scored alike
    python scripts/train.py +experiment=paper_preset           # the paper's Algorithm 1 settings
    python scripts/train.py -m hydra/launcher=joblib seed=0,1,2 rod.eta=5,10,15   # summary.csv in the sweep dir

`train(cfg, out_dir)` is plain code (tests call it); `main` is the thin Hydra shell. Outputs land in Hydra's run
directory: config.yaml, metrics.json, natural_shape.csv, deformed_shape.csv, PNG figures, tensorboard/.
"""

from __future__ import annotations

import logging
import re
import sys
import time
from dataclasses import replace
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).parent))
from common import cli, device_of, dtype_of, rod_length, run_job, scene_from_cfg, solver_from_cfg  # noqa: E402

from rodnet import Callback, Scene, assess, design, verify_design  # noqa: E402
from rodnet.baselines import direct_inverse, theory_inverse  # noqa: E402
from rodnet.export import FORMATS as EXPORT_FORMATS  # noqa: E402
from rodnet.export import export_design  # noqa: E402
from rodnet.inverse.settings import CONTINUATION_AUTO_INITS, Continuation  # noqa: E402
from rodnet.report import TensorBoardCallback, write_outputs  # noqa: E402
from rodnet.sensitivity import eta_interval, sensitivity  # noqa: E402
from rodnet.targets import make_target, measure  # noqa: E402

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


def build_target(cfg: DictConfig):
    """The measured target from cfg.target (make_target) and cfg.noise (measure, seeded by cfg.seed)."""
    params = OmegaConf.to_container(cfg.target, resolve=True)
    kind = params.pop("kind")
    clean = make_target(kind, **params)
    noise = cfg.noise
    target = measure(clean, sigma=float(noise.sigma), known_sigma=bool(noise.known_sigma),
                     quantize=None if noise.quantize is None else float(noise.quantize),
                     rotate=float(noise.rotate), seed=int(cfg.seed), arc_length=str(cfg.get("arc_length", "known")))
    length = rod_length(cfg)
    if length is not None:  # the user knows the rod's length (in the target's units): no estimate
        target = replace(target, length=length, length_known=True)
    return target


def fabrication_settings(cfg: DictConfig) -> tuple[float, tuple[str, ...]]:
    """rod.eta_uncertainty (null: 0, no interval) and export (a list from EXPORT_FORMATS), checked before solving."""
    uncertainty = cfg.rod.get("eta_uncertainty")
    uncertainty = 0.0 if uncertainty is None else float(uncertainty)
    eta_interval(1.0, uncertainty)  # ValueError naming eta_uncertainty unless in [0, 1)
    exports = cfg.get("export") or ()
    exports = (exports,) if isinstance(exports, str) else tuple(exports)
    if any(f not in EXPORT_FORMATS for f in exports):
        raise ValueError(f"export must be a list from {list(EXPORT_FORMATS)}, got {list(exports)}")
    return uncertainty, exports


def sensitivity_and_export(result, target, out_dir: Path, uncertainty: float, exports, effects, options) -> dict:
    """metrics.json's sensitivity over the eta interval (rodnet.sensitivity) and, with export, the natural shape's
    files and tolerance report in the run directory (rodnet.export_design)."""
    if result.interrupted or getattr(result, "failed", False) or not bool(result.solution.converged.all()):
        return dict(sensitivity=None)
    sens = sensitivity(result.kappa0, result.s, target.points, result.eta, uncertainty, s_points=result.s_points,
                       project=result.placement == "project", theta0=result.theta0, effects=effects, options=options)
    if exports:
        export_design(result, out_dir, formats=exports, eta_uncertainty=uncertainty, effects=effects, options=options)
    return dict(sensitivity=sens, eta_uncertainty=uncertainty, export=list(exports))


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
    if result.stable is None and not scene.needs_general_shooting:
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
    if cfg.method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {cfg.method!r}")
    torch.set_num_threads(int(cfg.get("threads", 1)))
    dtype, device = dtype_of(cfg), device_of(cfg)
    options, n_nodes = solver_from_cfg(cfg)
    scene = scene_from_cfg(cfg)
    eta, effects = float(scene.eta), scene.effects
    target = build_target(cfg)
    uncertainty, exports = fabrication_settings(cfg)
    learn = cfg.method == "learn"
    if learn:
        continuation = continuation_from_cfg(cfg)
        torch.manual_seed(int(cfg.seed))  # the MLP's initial weights
        surrogate = hydra.utils.instantiate(cfg.surrogate, length=float(target.length))
        optimizer = hydra.utils.instantiate(cfg.optimizer)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))

    hparams = dict(method=cfg.method, target=target.name, effects="+".join(e.name for e in effects),
                   seed=int(cfg.seed), init=cfg.init if learn else cfg.method, gradient=cfg.gradient,
                   max_iter=int(cfg.max_iter), dtype=cfg.dtype, n_nodes=n_nodes,
                   continuation_stages=(continuation.stages if continuation else 0) if learn else 0,
                   strict_method=bool(cfg.get("strict_method", False)))
    tb = None
    if cfg.tensorboard.enabled:
        tb = TensorBoardCallback(out_dir / "tensorboard" / name, every=int(cfg.tensorboard.every), hparams=hparams,
                                 optimizer=getattr(optimizer, "name", None) if learn else cfg.method)
    try:
        if learn:
            callbacks = [ProgressBar(int(cfg.max_iter), enabled=progress), *([tb] if tb else [])]
            st = cfg.stopping
            result = design(target, eta, surrogate=surrogate, optimizer=optimizer, init=cfg.init,
                            gradient=cfg.gradient, max_iter=int(cfg.max_iter),
                            loss_threshold=float(st.loss_threshold), rel_tol=float(st.rel_tol),
                            discrepancy=None if st.discrepancy is None else float(st.discrepancy),
                            placement=cfg.placement, callbacks=callbacks, device=device, dtype=dtype,
                            n_nodes=n_nodes, solver_options=options, effects=effects, seed=int(cfg.seed),
                            branch=cfg.branch, robust=bool(cfg.get("robust", False)),
                            eta_uncertainty=float(cfg.rod.get("eta_uncertainty") or 0.0),
                            continuation=continuation, strict_method=bool(cfg.get("strict_method", False)))
        else:
            result = _baseline(cfg, target, eta, effects, options, n_nodes, device, dtype)
            if tb is not None:
                tb.on_start(dict(optimizer=cfg.method, points=target.points))
                tb.on_end(result)
    finally:
        if tb is not None:
            tb.close()
    fabrication = sensitivity_and_export(result, target, out_dir, uncertainty, exports, effects, options)
    return write_outputs(result, target, out_dir, method=cfg.method, seed=int(cfg.seed), scene=target.name,
                         init=cfg.init if learn else cfg.method, **fabrication)


def summary_line(m: dict) -> str:
    """The run at a glance: target, eta, sigma, what ran, how it stopped, e against the noise floor, verdict."""
    floor = f", e/(1.2533 sigma) = {m['e_over_floor']:.2f}" if m.get("e_over_floor") else ""
    sig = m.get("sigma")
    sigma = "unknown" if sig is None else f"{sig:.3g}" + (" (estimated)" if m.get("sigma_source") == "estimated"
                                                         else "")
    rod = f", length {m['length']:.4g} ({m['length_source']})" if m.get("length") is not None else ""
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
        how = (f"learn {m['surrogate']}/{m['optimizer']} {learned} ({m['stop_reason']}) after {m['iterations']} "
               f"iterations{walked} {took}; returned the {m['chosen']} design instead ({state})")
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
    print(summary_line(m))
    print(f"outputs in {out_dir}")
    if m.get("interrupted"):
        return 130
    if not m["converged"]:  # the outputs are written; the exit status says the design is not trustworthy
        why = next((e for e in reversed(m.get("events") or []) if e.startswith("not converged")), m["message"])
        print(f"NOT CONVERGED: {why}", file=sys.stderr)
        return 2
    return 0


@hydra.main(config_path="../configs", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> int:
    return run_job(_task, cfg)


if __name__ == "__main__":
    cli(main)
