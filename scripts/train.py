"""Inverse design from a Hydra config: python scripts/train.py [overrides]

    python scripts/train.py                                   # random target, eta = 10, sigma = 0.001, seed 0
    python scripts/train.py rod.eta=15 noise.sigma=0.002 surrogate=mlp optimizer=lbfgs seed=3 scene=circle
    python scripts/train.py method=direct                     # the direct baseline alone, same outputs
    python scripts/train.py +experiment=paper_preset          # the paper's Algorithm 1 settings
    python scripts/train.py -m hydra/launcher=joblib seed=0,1,2 rod.eta=5,10,15

`train(cfg, out_dir)` is plain code (tests call it); `main` is the thin Hydra shell. Outputs land in Hydra's run
directory: config.yaml, metrics.json, natural_shape.csv, deformed_shape.csv, PNG figures, tensorboard/.
"""

from __future__ import annotations

import logging
import math
import sys
from dataclasses import replace
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).parent))
from common import device_of, dtype_of, scene_from_cfg, solver_from_cfg  # noqa: E402

from rodnet import Callback, assess, design  # noqa: E402
from rodnet.baselines import direct_inverse, theory_inverse  # noqa: E402
from rodnet.report import TensorBoardCallback, write_outputs  # noqa: E402
from rodnet.targets import make_target, measure  # noqa: E402

log = logging.getLogger(__name__)
METHODS = ("learn", "theory", "direct")


class ProgressBar(Callback):
    """tqdm bar over iterations showing loss and e."""

    def __init__(self, total: int, enabled: bool = True):
        self.bar = tqdm(total=total, desc="design", disable=not enabled, dynamic_ncols=True)

    def on_iteration(self, record) -> None:
        if record.iteration:
            self.bar.update(1)
        self.bar.set_postfix(loss=f"{record.loss:.3e}", e=f"{record.e:.3e}")

    def on_end(self, result) -> None:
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
    rod_length = cfg.rod.get("length")
    if rod_length is not None:  # the user knows the rod's length (in the target's units): no estimate
        rod_length = float(rod_length)
        if not (rod_length > 0 and math.isfinite(rod_length)):
            raise ValueError(f"rod.length must be a number > 0 or null, got {rod_length!r}")
        target = replace(target, length=rod_length, length_known=True)
    return target


def train(cfg: DictConfig, out_dir: str | Path | None = None, progress: bool = True) -> dict:
    """Run the design (or a baseline) that cfg describes and write every output into out_dir.

    Returns the metrics dict (also in metrics.json). Bad config values raise ValueError before any solve.
    """
    if out_dir is None:
        out_dir = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if cfg.method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {cfg.method!r}")
    torch.set_num_threads(int(cfg.get("threads", 1)))
    dtype, device = dtype_of(cfg), device_of(cfg)
    options, n_nodes = solver_from_cfg(cfg)
    scene = scene_from_cfg(cfg)
    eta, effects = float(scene.eta), scene.effects
    target = build_target(cfg)
    (out_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))

    hparams = dict(method=cfg.method, scene=target.name, seed=int(cfg.seed), init=cfg.init,
                   gradient=cfg.gradient, max_iter=int(cfg.max_iter), dtype=cfg.dtype, n_nodes=n_nodes)
    callbacks = []
    if cfg.method == "learn":
        torch.manual_seed(int(cfg.seed))  # the MLP's initial weights
        surrogate = hydra.utils.instantiate(cfg.surrogate, length=float(target.length))
        optimizer = hydra.utils.instantiate(cfg.optimizer)
        callbacks.append(ProgressBar(int(cfg.max_iter), enabled=progress))
        tb = None
        if cfg.tensorboard.enabled:
            tb = TensorBoardCallback(out_dir / "tensorboard", every=int(cfg.tensorboard.every), hparams=hparams)
            callbacks.append(tb)
        st = cfg.stopping
        try:
            result = design(target, eta, surrogate=surrogate, optimizer=optimizer, init=cfg.init,
                            gradient=cfg.gradient, max_iter=int(cfg.max_iter),
                            loss_threshold=float(st.loss_threshold), rel_tol=float(st.rel_tol),
                            discrepancy=None if st.discrepancy is None else float(st.discrepancy),
                            placement=cfg.placement, callbacks=callbacks, device=device, dtype=dtype,
                            n_nodes=n_nodes, solver_options=options, effects=effects, seed=int(cfg.seed),
                            branch=cfg.branch)
        finally:
            if tb is not None:
                tb.close()
    else:
        baseline = theory_inverse(target, eta, n_nodes=n_nodes) if cfg.method == "theory" else \
            direct_inverse(target, eta, n_nodes=n_nodes)
        result = assess(baseline, target, eta, label=cfg.method, solver_options=options, effects=effects,
                        device=device, dtype=dtype)
    metrics = write_outputs(result, target, out_dir, method=cfg.method, seed=int(cfg.seed), scene=target.name,
                            init=cfg.init if cfg.method == "learn" else cfg.method)
    return metrics


def summary_line(m: dict) -> str:
    floor = f", e/(1.2533 sigma) = {m['e_over_floor']:.2f}" if m.get("e_over_floor") else ""
    sig = m.get("sigma")
    sigma = "unknown" if sig is None else f"{sig:.3g}" + (" (estimated)" if m.get("sigma_source") == "estimated"
                                                         else "")
    rod = f", length {m['length']:.4g} ({m['length_source']})" if m.get("length") is not None else ""
    chosen = f"; returned the {m['chosen']} design" if m.get("chosen") not in (None, "iterate") else ""
    clean = f", e_clean = {m['e_clean']:.3g}" if m.get("e_clean") is not None else ""
    state = "converged" if m["converged"] else "NOT converged"
    return (f"{m['scene']} eta={m['eta']:g} sigma={sigma}{rod}: {m['method']} {m['surrogate']}/{m['optimizer']} "
            f"{state} ({m['stop_reason']}) after {m['iterations']} iterations in {m['wall_time_s']:.2f} s: "
            f"e = {m['e']:.4g}{floor}{clean}; e_init = {m['e_init']:.4g}{chosen}"
            + (" [INTERRUPTED]" if m["interrupted"] else "")
            + (f"; stable={m.get('stable')}, reached_by_loading={m.get('reached_by_loading')}"
               if m.get("stable") is not None else "")
            + (f"\nWARNING: {m['warning']}" if m.get("warning") else ""))


@hydra.main(config_path="../configs", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    out_dir = Path(hydra.core.hydra_config.HydraConfig.get().runtime.output_dir)
    try:
        m = train(cfg, out_dir)
    except KeyboardInterrupt:
        print(f"interrupted; outputs so far in {out_dir}", file=sys.stderr)
        sys.exit(130)
    print(summary_line(m))
    print(f"outputs in {out_dir}")
    if m.get("interrupted"):
        sys.exit(130)
    if not m["converged"]:  # the outputs are written; the exit status says the design is not trustworthy
        why = next((e for e in reversed(m.get("events") or []) if e.startswith("not converged")), m["message"])
        print(f"NOT CONVERGED: {why}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
