"""Tolerances of a design in space over eta and over its rest Darboux vector (the spatial twins of
`rodnet.sensitivity.sensitivity` and `tolerance`, docs/fabrication.md §4).

Every case is one spatial solve of the same batch: the nominal rod, u0 (1 +- c) for every relative error c,
and eta over its interval eta (1 +- u). `tolerance_space` reports how far the hanging shape moves from the
nominal one (at the same s, over the nodes), `sensitivity_space` the paper's metric e(eta') against the measured
points on the interval's Gauss-Lobatto nodes, each point at its foot (placement "project") or at its s.
"""

from __future__ import annotations

import numpy as np
import torch

from . import curve_space
from .scene import Scene
from .sensitivity import eta_interval, eta_quadrature, tolerance_cases, tolerance_record
from .shooting import SolverOptions, solve


def _scene(eta, length: float, clamp_frame, b2: float, twist_ratio: float, gravity, effects) -> Scene:
    return Scene(eta=torch.as_tensor(eta, dtype=torch.float64), length=float(length),
                 clamp_frame=torch.as_tensor(np.asarray(clamp_frame), dtype=torch.float64), b2=float(b2),
                 twist_ratio=float(twist_ratio), gravity=tuple(float(v) for v in gravity), effects=tuple(effects))


def _solve(u0: torch.Tensor, scene: Scene, options: SolverOptions | None, what: str):
    opts = SolverOptions(model="spatial") if options is None else options
    from dataclasses import replace

    sol = solve(u0, scene, options=replace(opts, model="spatial", segments=None))
    if not bool(sol.converged.all()):
        bad = (~sol.converged).nonzero().flatten().tolist()
        raise RuntimeError(f"{what}: no converged equilibrium for cases {bad} (the design sits near a fold of its "
                           "equilibrium branch, or the interval is too wide)")
    return sol


def _nodes(u0, s) -> tuple[torch.Tensor, float]:
    u = torch.as_tensor(np.asarray(u0, dtype=np.float64))
    s = np.asarray(s, dtype=np.float64)
    if u.ndim != 2 or u.shape[1] != 3 or u.shape[0] != s.shape[0] or u.shape[0] < 4 or not torch.isfinite(u).all():
        raise ValueError(f"u0 must be finite (N, 3) on the N >= 4 nodes s, got {tuple(u.shape)} and {s.shape}")
    return u, float(s[-1] - s[0])


def tolerance_space(u0, s_nodes, eta: float, eta_uncertainty: float, *, clamp_frame, b2: float = 1.0,
                    twist_ratio: float = 2.0 / 3.0, gravity=(0.0, -1.0, 0.0), effects=(), curvature_errors=(0.01, 0.05),
                    options: SolverOptions | None = None) -> dict:
    """The keys of `rodnet.sensitivity.tolerance` for a design in space: kappa0_max_abs is the largest bending
    curvature |(kappa1, kappa2)|, and the cases change u0 = (kappa1, kappa2, tau) as a whole."""
    u, length = _nodes(u0, s_nodes)
    cases = tolerance_cases(eta, eta_uncertainty, curvature_errors, name="u0")
    batch = torch.stack([u * f for _, _, _, f, _ in cases])
    scene = _scene([e for *_, e in cases], length, np.tile(clamp_frame, (len(cases), 1, 1)), b2,
                   twist_ratio, gravity, effects)
    sol = _solve(batch, scene, options, "tolerance")
    move = (sol.positions - sol.positions[:1]).norm(dim=-1)
    return tolerance_record(cases, move, u[:, :2].norm(dim=-1), length, eta, eta_uncertainty)


def sensitivity_space(u0, s_nodes, points, eta: float, eta_uncertainty: float, *, s_points, project: bool,
                      clamp_frame, b2: float = 1.0, twist_ratio: float = 2.0 / 3.0, gravity=(0.0, -1.0, 0.0),
                      effects=(), n_quad: int = 5, options: SolverOptions | None = None) -> dict:
    """The keys of `rodnet.sensitivity.sensitivity` for a design in space (points (n, 3) in the design's frame,
    the clamp at the origin): e over the eta interval's Gauss-Lobatto nodes, e_worst, e_mean, tip_deta (3,)
    and tip_move."""
    u, length = _nodes(u0, s_nodes)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.isfinite(pts).all():
        raise ValueError(f"points must be finite (n, 3), got {pts.shape}")
    lo, hi = eta_interval(float(eta), float(eta_uncertainty))
    nodes, weights = eta_quadrature(float(eta), float(eta_uncertainty), n_quad)
    etas = list(nodes)
    step = 1e-6 * max(float(eta), 1.0)
    etas += [float(eta) - step, float(eta) + step]
    k = len(etas)
    scene = _scene(etas, length, np.tile(clamp_frame, (k, 1, 1)), b2, twist_ratio, gravity, effects)
    sol = _solve(u.expand(k, -1, -1).contiguous(), scene, options, "sensitivity")
    h = length / (u.shape[0] - 1)
    p = torch.as_tensor(pts).expand(k, -1, -1)
    st = torch.as_tensor(np.asarray(s_points, dtype=np.float64)).clamp(0.0, length).expand(k, -1).clone()
    if project:
        st = curve_space.project_feet(sol.positions, p, st, h)
    e = ((curve_space.space_curve(sol.positions, st, h) - p).norm(dim=-1).mean(1) / length).tolist()
    n = len(nodes)
    nominal = int(np.argmin(np.abs(np.asarray(nodes) - float(eta))))
    tips = sol.positions[:, -1]
    return dict(eta_interval=[lo, hi], eta_uncertainty=float(eta_uncertainty), eta_nodes=[float(v) for v in nodes],
                e_nodes=e[:n], e_nominal=e[nominal], e_worst=max(e[:n]),
                e_mean=float(np.dot(np.asarray(weights), np.asarray(e[:n]))),
                tip_deta=((tips[n + 1] - tips[n]) / (2 * step)).tolist(),
                tip_move=float((tips[:n] - tips[nominal]).norm(dim=-1).max()))


__all__ = ["sensitivity_space", "tolerance_space"]
