"""What a design returns, and the one place where a design is scored against its target.

`DesignResult` is one rod's outcome; `design` on a sequence of targets returns `DesignResults`, a list of them
(indexable per target) with batch helpers. `curve_errors` computes e and e_clean for every caller: the
design, `assess` and the scripts.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..curve import hermite_curve
from ..gradients import project_feet
from ..scene import Gravity, Scene
from ..shooting import Solution, SolverOptions, solve
from ..targets.base import Target


def clean_distance(sol: Solution, eta, clean: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(b,) mean distance from clean points (b, n, 2) (mask (b, n): real points) to each rod's deformed curve,
    every point at its foot on the curve: from its nearest node, by `project_feet` (units of the solution)."""
    nodes = torch.stack((sol.x, sol.y), -1)  # (b, N, 2)
    length = float(sol.s[-1])
    start = torch.cdist(clean, nodes).argmin(-1).to(clean.dtype) * (length / (nodes.shape[1] - 1))
    feet = project_feet(sol, eta, clean, start, steps=6)
    dist = (hermite_curve(length / (nodes.shape[1] - 1), sol.x, sol.y, sol.theta, feet) - clean).norm(dim=-1)
    return (dist * mask).sum(1) / mask.sum(1)


def curve_errors(sol: Solution, points: np.ndarray, s_points: torch.Tensor, clean: np.ndarray | None,
                 length: float, eta: float, rod: int = 0) -> tuple[float, float | None, np.ndarray]:
    """e, e_clean and the curve at s_points for rod `rod` of a solution in the target's units.

    e = mean_i |Gamma(s_i) - Gamma_m,i| / S (the paper's metric); e_clean = mean distance from the clean
    points to the deformed curve / S (`clean_distance`), None without clean points.
    """
    n_nodes = sol.theta.shape[1]
    h = length / (n_nodes - 1)
    x, y, th = sol.x[rod:rod + 1], sol.y[rod:rod + 1], sol.theta[rod:rod + 1]
    s_q = torch.as_tensor(s_points, dtype=th.dtype, device=th.device).reshape(1, -1)
    curve = hermite_curve(h, x, y, th, s_q)[0].cpu().numpy()
    e = float(np.linalg.norm(curve - points, axis=1).mean() / length)
    e_clean = None
    if clean is not None:
        one = Solution(**{k: (v if k == "s" else v[rod:rod + 1]) for k, v in vars(sol).items()})
        c = torch.as_tensor(clean, dtype=th.dtype, device=th.device)[None]
        e_clean = float(clean_distance(one, eta, c, torch.ones(c.shape[:2], dtype=torch.bool))[0]) / length
    return e, e_clean, curve


@dataclass
class DesignResult:
    """The best iterate of a design and how the run went.

    kappa0 (N,) on the uniform nodes s (N,) over [0, S]; curve (n, 2) the deformed positions at the measured
    points' placed s_points (n,); solution the forward `Solution` (B = 1). e is the paper's metric against
    the measured points; e_clean the mean distance from the clean points to the deformed curve / S (None
    without clean points); e_init the initial design's e; e_theory, e_direct the baselines' own scores
    (`evaluate_e`, None when their forward solve fails). history: one list per quantity, one entry per
    iteration (0 = initial). stable, reached: `rodnet.verify_design`'s verdicts, whether the designed
    shape is a stable equilibrium and whether quasi-static loading from eta = 0 ends on it, i.e. whether the
    rod actually hangs in it (docs/physics.md §3); warning says what fails (None when both hold).
    """

    kappa0: torch.Tensor
    s: torch.Tensor
    curve: torch.Tensor
    s_points: torch.Tensor
    solution: Solution
    history: dict[str, list]
    e: float
    e_clean: float | None
    e_init: float
    e_theory: float | None
    e_direct: float | None
    loss: float
    iterations: int
    best_iteration: int
    converged: bool
    stop_reason: str
    message: str
    wall_time_s: float
    interrupted: bool
    placement: str
    reached: bool | None
    reach_distance: float | None
    stable: bool | None = None
    min_eigenvalue: float | None = None
    warning: str | None = None
    events: list[str] = field(default_factory=list)
    sigma_estimated: float | None = None  # sigma from the fit residuals, when the target gave none
    length: float = 1.0  # the rod length designed for
    length_source: str = "given"  # "given" or "estimated" from the points
    theta0: float = 0.0  # the clamp angle designed for
    theta0_source: str = "given"
    chosen: str = "iterate"  # what was returned: the best "iterate", the "initial" design, "theory" or "direct"
    surrogate: str = ""
    optimizer: str = ""
    eta: float = 0.0
    sigma: float | None = None
    n_points: int = 0
    n_parameters: int = 0
    failed: bool = False  # the rod never had a converged forward solve (its initial design failed)
    rod: int = 0  # its index in the batch




class DesignResults(list):
    """The `DesignResult` of every target of a batched design, in input order (a list, indexable per target)."""

    wall_time_s: float = 0.0

    @property
    def kappa0(self) -> torch.Tensor:
        """(B, N) designed kappa0 of every rod (on each rod's own nodes over [0, S_b])."""
        return torch.stack([r.kappa0 for r in self])

    @property
    def n_failed(self) -> int:
        return sum(r.failed for r in self)

    def rows(self) -> list[dict]:
        """One dict per target (for tables and CSV)."""
        keys = ("e", "e_clean", "e_init", "e_theory", "e_direct", "loss", "iterations", "converged", "failed",
                "stop_reason", "chosen", "eta", "placement", "optimizer", "surrogate")
        return [{k: getattr(r, k) for k in keys} for r in self]


def assess(kappa0: torch.Tensor, target: Target, eta: float, label: str = "given", n_nodes: int | None = None,
           solver_options: SolverOptions | None = None, effects: tuple = (Gravity(),),
           device: str | torch.device = "cpu", dtype: torch.dtype = torch.float64) -> DesignResult:
    """Score a ready kappa0 (N,) on uniform nodes over [0, S] as a `DesignResult` with no iterations, e.g.
    a baseline alone (label "theory" / "direct"). The points sit at the target's s (placement "fixed")."""
    t_start = time.perf_counter()
    if not isinstance(target, Target):
        raise ValueError(f"target must be a rodnet.targets.Target, got {type(target).__name__}")
    kw = dict(dtype=dtype, device=torch.device(device))
    kappa0 = torch.as_tensor(kappa0, **kw)
    if kappa0.ndim != 1 or kappa0.numel() < 4 or not torch.isfinite(kappa0).all():
        raise ValueError(f"kappa0 must be a finite (N,) tensor with N >= 4, got shape {tuple(kappa0.shape)}")
    if n_nodes is not None and n_nodes != kappa0.numel():
        raise ValueError(f"kappa0 has {kappa0.numel()} nodes but n_nodes={n_nodes}")
    length = float(target.length)
    n = kappa0.numel()
    scene = Scene(eta=float(eta), length=length, theta0=float(target.theta0), effects=tuple(effects))
    s_pts = torch.as_tensor(target.s, **kw).clamp(0.0, length)
    sol = solve(kappa0[None], scene, options=solver_options)
    e, e_clean, curve = curve_errors(sol, target.points, s_pts, target.clean, length, float(eta))
    loss = float(np.square(curve - target.points).sum(-1).mean())
    ok = bool(sol.converged[0])
    history = dict(iteration=[0], loss=[loss], e=[e], grad_norm=[float("nan")], lr=[0.0],
                   residual=[float(sol.residual[0])], newton_iterations=[int(sol.iterations[0])], trials=[1])
    return DesignResult(
        kappa0=kappa0.cpu(), s=torch.linspace(0.0, length, n, **kw).cpu(), curve=torch.from_numpy(curve),
        s_points=s_pts.cpu(), solution=sol, history=history, e=e, e_clean=e_clean, e_init=e,
        e_theory=e if label == "theory" else None, e_direct=e if label == "direct" else None, loss=loss,
        iterations=0, best_iteration=0, converged=ok, stop_reason=label,
        message=f"{label} kappa0 scored without optimisation", interrupted=False,
        wall_time_s=time.perf_counter() - t_start, placement="fixed", reached=ok,
        reach_distance=0.0 if ok else float("inf"), surrogate=label, optimizer="none", eta=float(eta),
        sigma=target.sigma, n_points=target.n, n_parameters=n)


__all__ = ["DesignResult", "DesignResults", "assess", "clean_distance", "curve_errors"]
