"""Config -> rodnet objects. The only place that turns a DictConfig into typed arguments."""

from __future__ import annotations

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

import rodnet
from rodnet.scene import make_effect

DTYPES = {"float64": torch.float64, "float32": torch.float32}


def dtype_of(cfg: DictConfig) -> torch.dtype:
    if cfg.dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {cfg.dtype!r}")
    return DTYPES[cfg.dtype]


def device_of(cfg: DictConfig) -> torch.device:
    device = torch.device(cfg.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={cfg.device!r} was asked for, but torch sees no CUDA device")
    return device


def scene_from_cfg(cfg: DictConfig) -> rodnet.Scene:
    rod = cfg.rod
    effects = tuple(make_effect(**OmegaConf.to_container(e)) for e in cfg.effects)
    length = 1.0 if rod.get("length") is None else float(rod.length)  # train: the target sets the length
    kw = dict(length=length, theta0=float(rod.theta0), origin=tuple(rod.origin), effects=effects)
    if rod.get("si"):
        return rodnet.Scene.from_si(**{**OmegaConf.to_container(rod.si), "length": kw.pop("length")}, **kw)
    return rodnet.Scene(eta=float(rod.eta), **kw)


def solver_from_cfg(cfg: DictConfig) -> tuple[rodnet.SolverOptions, int]:
    sv = OmegaConf.to_container(cfg.solver)
    n_nodes = int(sv.pop("n_nodes"))
    return rodnet.SolverOptions(**sv), n_nodes


def natural_from_cfg(cfg: DictConfig, length: float, n_nodes: int, dtype, device) -> torch.Tensor:
    """kappa0 on the solver's n_nodes grid, shape (1, N)."""
    nat = cfg.natural
    s = np.linspace(0.0, length, n_nodes)
    if nat.kind == "constant":
        kappa = np.full_like(s, float(nat.value))
    elif nat.kind == "poly":
        kappa = np.polynomial.polynomial.polyval(s, np.asarray(list(nat.coeffs), dtype=float))
    elif nat.kind == "csv":
        kappa = rodnet.read_natural_curvature(nat.path, s)
    else:
        raise ValueError(f"natural.kind must be constant, poly or csv, got {nat.kind!r}")
    return torch.as_tensor(kappa, dtype=dtype, device=device)[None]
