"""How the hanging shape responds to the material group eta and to errors in kappa0 (docs/fabrication.md §1-2).

Three things live here, all batched over rods so that every set of eta samples is one `rodnet.solve`:

- `parameter_jacobian`: d Gamma(s_i) / d(eta, theta0, t) at a converged equilibrium, t a step along a
  direction in kappa0. Used by `rodnet.calibrate` (the least-squares Jacobian) and by `sensitivity` (the tip's
  d Gamma / d eta).
- `eta_interval`, `eta_quadrature` and `sensitivity`: the deformed shape's worst-case and mean deviation from the
  target over the interval eta (1 +- u), u the relative half-width (`rod.eta_uncertainty`). A robust design can
  reuse `eta_quadrature` for its expected loss: the same nodes and weights, one batch.
- `tolerance`: how far the hanging shape moves for a relative error in kappa0 (+-1 %, +-5 %) and over the eta
  interval, with the largest |kappa0| and the smallest bend radius a wire bender needs.

How d Gamma / d eta is found (docs/physics.md §4.4). The shooting unknowns Z solve R(Z, p) = 0, p = (eta, theta0,
kappa0). The step Z - J^{-1} R(Z, p), with the Newton matrix J held constant, has the value Z and exactly the
implicit derivative dZ/dp = -J^{-1} dR/dp, so autograd through one more integration from it gives d Gamma / dp of
the discrete (RK4) model. The few columns are then read off by double backward: with v a dummy cotangent,
g(v) = J_p^T v is linear in v, and d g_k / d v is column k.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import numpy as np
import torch

from .blocks import solve_newton
from .gradients import hermite_curve, project_feet
from .scene import Gravity, Scene
from .shooting import Solution, SolverOptions, prepare, solve

WRT = ("eta", "theta0", "kappa")
DEFAULT_ETA_UNCERTAINTY = 0.05  # relative half-width of the eta interval when none is given


def _tensor(value, b: int, dtype, device) -> torch.Tensor:
    return torch.as_tensor(value, dtype=dtype, device=device).reshape(-1).expand(b).clone()


def parameter_jacobian(kappa0: torch.Tensor, scene: Scene, s: torch.Tensor, solution: Solution,
                       direction: torch.Tensor | None = None, options: SolverOptions | None = None,
                       wrt: tuple[str, ...] = WRT) -> tuple[torch.Tensor, torch.Tensor]:
    """Positions and their derivatives with respect to eta, theta0 and a kappa0 direction, at `solution`.

    Args:
        kappa0: (B, N) natural curvature on N uniform nodes over [0, S].
        scene: the `Scene` that `solution` solved (eta, theta0 of shape (B,) or scalars).
        s: (B, n) query positions in [0, S].
        solution: the converged `Solution` of (kappa0, scene, options).
        direction: (B, N) a direction d kappa0 in which the third column differentiates (kappa0 + t direction,
            at t = 0); None: that column is zero.
        options: the `SolverOptions` the solution was found with.
        wrt: which columns to compute, a subset of ("eta", "theta0", "kappa"); the others are zero.

    Returns:
        positions (B, n, 2) and the Jacobian (B, n, 2, 3), columns d/d eta, d/d theta0, d/dt.
        Raises ValueError when `solution` is not an equilibrium of these inputs.
    """
    unknown = set(wrt) - set(WRT)
    if unknown:
        raise ValueError(f"wrt must be a subset of {WRT}, got {wrt!r}")
    b, n_nodes = kappa0.shape
    dtype, device = kappa0.dtype, kappa0.device
    # The solution's own segment count K reproduces its layout: K = ceil(I / m) segments of m steps, and asking
    # for K gives ceil(I / K) = m steps again (I grid intervals).
    opts = replace(options or SolverOptions(), segments=int(solution.starts.shape[1]))
    eta = _tensor(scene.eta, b, dtype, device).requires_grad_(True)
    theta0 = _tensor(scene.theta0, b, dtype, device).requires_grad_(True)
    t = torch.zeros(b, dtype=dtype, device=device, requires_grad=True)
    kap = kappa0.detach() + t[:, None] * (torch.zeros_like(kappa0) if direction is None else direction.detach())
    with torch.enable_grad():
        _, _, shooter = prepare(kap, replace(scene, eta=eta, theta0=theta0), opts)
        z = solution.starts.to(kappa0)
        if z.shape != (b, shooter.k, shooter.d):
            raise ValueError(f"solution has segment starts of shape {tuple(z.shape)}, but these inputs make "
                             f"{(b, shooter.k, shooter.d)}; pass the options it was solved with")
        rods = torch.arange(b, device=device)
        ev = shooter.evaluate(z, shooter.eta, rods)
        res = float(ev.residual.detach().abs().max())
        if not res <= 1e3 * shooter.tol:
            raise ValueError(f"solution is not an equilibrium of these inputs (shooting residual {res:.3g}); "
                             "pass the kappa0, scene and options it was solved with")
        z_implicit = z - solve_newton(ev.blocks.detach(), shooter.c, ev.residual[..., None])[0][..., 0].view_as(z)
        states, x, y = shooter.profiles(shooter.evaluate(z_implicit, shooter.eta, rods))
        pos = hermite_curve(shooter.h, x, y, states[..., 0], s)
        v = torch.zeros_like(pos, requires_grad=True)
        inputs = {"eta": eta, "theta0": theta0, "kappa": t}
        want = [k for k in WRT if k in wrt]
        # The vector-Jacobian product as the gradient of a scalar: a tensor grad_outputs makes torch import sympy
        # (about 0.5 s, once per process) to check its shape.
        grads = torch.autograd.grad((pos * v).sum(), [inputs[k] for k in want], create_graph=True, allow_unused=True)
        cols = dict.fromkeys(WRT)
        for k, g in zip(want, grads):
            if g is not None and g.requires_grad:
                cols[k] = torch.autograd.grad(g.sum(), v, retain_graph=True)[0]
    jac = torch.stack([torch.zeros_like(pos) if cols[k] is None else cols[k] for k in WRT], -1)
    return pos.detach(), jac.detach()


# -- the eta interval --------------------------------------------------------------------------------------

def eta_interval(eta: float, eta_uncertainty: float) -> tuple[float, float]:
    """[eta (1 - u), eta (1 + u)] for the relative half-width u in [0, 1)."""
    if not (isinstance(eta, (int, float)) and math.isfinite(eta) and eta > 0):
        raise ValueError(f"eta must be a finite number > 0, got {eta!r}")
    if not (isinstance(eta_uncertainty, (int, float)) and math.isfinite(eta_uncertainty)
            and 0 <= eta_uncertainty < 1):
        raise ValueError(f"eta_uncertainty (relative half-width of the eta interval) must be in [0, 1), "
                         f"got {eta_uncertainty!r}")
    return float(eta) * (1 - eta_uncertainty), float(eta) * (1 + eta_uncertainty)


def eta_quadrature(eta: float, eta_uncertainty: float, n: int = 5, rule: str = "lobatto"):
    """Nodes (n,) and weights (n,) (summing to 1) of the mean over eta uniform in the interval.

    rule "lobatto" (Gauss-Lobatto) includes both ends of the interval, so the worst case over the nodes sees
    them, and for odd n the nominal eta; "legendre" (Gauss-Legendre) is exact to degree 2n - 1 and leaves the
    ends out (a robust design's expected loss). With eta_uncertainty = 0 every node is eta.
    """
    lo, hi = eta_interval(eta, eta_uncertainty)
    if isinstance(n, bool) or not isinstance(n, int) or n < (3 if rule == "lobatto" else 1):
        raise ValueError(f"n must be an integer >= {3 if rule == 'lobatto' else 1} for rule {rule!r}, got {n!r}")
    if rule == "legendre":
        x, w = np.polynomial.legendre.leggauss(n)
    elif rule == "lobatto":
        # interior nodes: roots of P'_{n-1}; weights 2 / (n (n - 1) P_{n-1}(x)^2)
        p = np.polynomial.legendre.Legendre.basis(n - 1)
        x = np.concatenate(([-1.0], np.sort(p.deriv().roots().real), [1.0]))
        w = 2.0 / (n * (n - 1) * p(x) ** 2)
    else:
        raise ValueError(f"rule must be 'lobatto' or 'legendre', got {rule!r}")
    return 0.5 * (lo + hi) + 0.5 * (hi - lo) * x, w / w.sum()


def _as_nodes(kappa0, s_nodes) -> tuple[torch.Tensor, float]:
    kap = torch.as_tensor(np.asarray(kappa0, dtype=np.float64) if not isinstance(kappa0, torch.Tensor)
                          else kappa0.detach(), dtype=torch.float64).cpu()
    s = np.asarray(s_nodes.detach().cpu() if isinstance(s_nodes, torch.Tensor) else s_nodes, dtype=np.float64)
    if kap.ndim != 1 or s.ndim != 1 or kap.shape[0] != s.shape[0] or len(s) < 2:
        raise ValueError(f"kappa0 and s_nodes must both have shape (N,) with N >= 2, got {tuple(kap.shape)} and "
                         f"{s.shape}")
    if not (np.isfinite(s).all() and torch.isfinite(kap).all()):
        raise ValueError("kappa0 and s_nodes must be finite")
    length = float(s[-1] - s[0])
    if not length > 0 or not np.allclose(np.diff(s), length / (len(s) - 1), rtol=1e-4, atol=0.0):  # float32 s too
        raise ValueError("s_nodes must be uniform nodes over [0, S], increasing")
    return kap, length


def _solve_checked(kappa0, scene, options, what: str) -> Solution:
    with warnings.catch_warnings():  # the design's own solve has said so already, for this very kappa0
        warnings.filterwarnings("ignore", message="the grid is too coarse")
        sol = solve(kappa0, scene, options=options)
    if not bool(sol.converged.all()):
        bad = (~sol.converged).nonzero().flatten().tolist()
        raise RuntimeError(f"{what}: the forward solve did not converge for rods {bad}")
    return sol


def sensitivity(kappa0, s_nodes, points, eta: float, eta_uncertainty: float = DEFAULT_ETA_UNCERTAINTY, *,
                s_points=None, project: bool = True, theta0: float = 0.0, origin=(0.0, 0.0),
                effects: tuple = (Gravity(),), n_quad: int = 5, options: SolverOptions | None = None) -> dict:
    """The deformed shape's deviation from the target over the eta interval, and d Gamma / d eta at the tip.

    e(eta') = mean_i |Gamma(s_i; eta') - p_i| / S, the paper's metric (docs/physics.md §6.1), on the Gauss-Lobatto
    nodes of [eta (1 - u), eta (1 + u)] (`eta_quadrature`), all solved as one batch.

    Args:
        kappa0: (N,) natural curvature on the uniform nodes s_nodes (N,) over [0, S] (a design's kappa0, s).
        points: (n, 2) target points in the rod's frame (the clamp at `origin`), or a `Target`.
        eta: the nominal eta the design is for; eta_uncertainty: u, the relative half-width (default 0.05).
        s_points: (n,) the points' arc-length positions (a design's s_points); None: the target's s, or the chord
            length rescaled to S.
        project: True moves every point to its foot on each deformed rod (docs/physics.md §5.4), so e is the
            distance to the curve; False keeps the points at s_points (matched by index).
        theta0, origin, effects: the clamp and the loads, as the design had them.
        n_quad: Gauss-Lobatto nodes (odd, so the nominal eta is one of them).

    Returns:
        A dict of plain floats and lists: eta_interval [lo, hi], e_worst (the largest e over the nodes, the
        interval's ends included), e_mean (the quadrature mean of e over the interval), tip_deta [dx, dy]
        (d Gamma(S) / d eta at the nominal eta, target units per unit eta), and eta_nodes, e_nodes, e_nominal,
        tip_move (the tip's largest displacement over the nodes from its nominal place), eta_uncertainty.
    """
    kap, length = _as_nodes(kappa0, s_nodes)
    if hasattr(points, "points"):  # a Target
        s_points = points.s if s_points is None else s_points
        points = points.points
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 1 or not np.isfinite(pts).all():
        raise ValueError(f"points must be a finite array of shape (n, 2), got {pts.shape}")
    if s_points is None:
        chord = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))))
        s_points = chord * (length / chord[-1]) if chord[-1] > 0 else chord
    s_pts = np.clip(np.asarray(s_points, dtype=np.float64).reshape(-1), 0.0, length)
    if s_pts.shape != (len(pts),):
        raise ValueError(f"s_points must have shape ({len(pts)},) like points, got {s_pts.shape}")
    if n_quad % 2 == 0:
        raise ValueError(f"n_quad must be odd (the nominal eta is the middle node), got {n_quad!r}")
    etas, weights = eta_quadrature(float(eta), float(eta_uncertainty), n_quad, "lobatto")
    q = len(etas)
    scene = Scene(eta=torch.as_tensor(etas), length=length, theta0=float(theta0), origin=tuple(origin),
                  effects=effects)
    kb = kap[None].expand(q, -1).contiguous()
    sol = _solve_checked(kb, scene, options, "sensitivity")
    p = torch.as_tensor(pts)[None].expand(q, -1, -1)
    s_q = torch.as_tensor(s_pts)[None].expand(q, -1).contiguous()
    if project:
        s_q = project_feet(sol, scene.eta, p, s_q)
    curve = hermite_curve(length / (kap.shape[0] - 1), sol.x, sol.y, sol.theta, s_q)
    e = ((curve - p).norm(dim=-1).mean(-1) / length).numpy()
    mid = q // 2
    tip = torch.full((1, 1), length, dtype=torch.float64)
    _, jac = parameter_jacobian(kb[mid:mid + 1], replace(scene, eta=float(etas[mid])), tip,
                                _select(sol, mid), options=options, wrt=("eta",))
    tips = np.stack((sol.x[:, -1].numpy(), sol.y[:, -1].numpy()), -1)
    return dict(eta=float(eta), eta_uncertainty=float(eta_uncertainty),
                eta_interval=[float(etas[0]), float(etas[-1])], e_worst=float(e.max()),
                e_mean=float(np.dot(weights, e)), tip_deta=[float(v) for v in jac[0, 0, :, 0]],
                e_nominal=float(e[mid]), eta_nodes=[float(v) for v in etas], e_nodes=[float(v) for v in e],
                tip_move=float(np.linalg.norm(tips - tips[mid], axis=1).max()))


def _select(sol: Solution, i: int) -> Solution:
    """Rod i of a batched Solution as a batch of one."""
    b = sol.theta.shape[0]
    fields = {k: (v[i:i + 1] if isinstance(v, torch.Tensor) and v.ndim >= 1 and v.shape[0] == b and k != "s" else v)
              for k, v in vars(sol).items()}
    return Solution(**fields)


def tolerance(kappa0, s_nodes, eta: float, eta_uncertainty: float = DEFAULT_ETA_UNCERTAINTY, *,
              theta0: float = 0.0, curvature_errors=(0.01, 0.05), effects: tuple = (Gravity(),),
              options: SolverOptions | None = None) -> dict:
    """What a maker needs to know about a design's kappa0: how far the hanging shape moves when it is off.

    Solves, as one batch, the nominal rod, kappa0 (1 +- c) for every c in `curvature_errors`, and eta at both
    ends of the interval eta (1 +- eta_uncertainty). For each case it reports the largest and the mean distance
    between the perturbed and the nominal hanging shape at the same s (the N nodes), and the tip's, in the
    target's units (docs/physics.md §1.2: the shape depends on eta and kappa0 alone, so these are the whole
    story for a rod of the right length).

    Returns a dict: length, eta, eta_L3, eta_interval, kappa0_max_abs (the largest |kappa0|, 1/unit), s_at_max,
    min_bend_radius (1 / that, in the target's units; None for a straight rod), cases: a list of
    {name, kind ("kappa0" or "eta"), change (relative), max_move, mean_move, tip_move}.
    """
    kap, length = _as_nodes(kappa0, s_nodes)
    cases = tolerance_cases(eta, eta_uncertainty, curvature_errors)
    kb = torch.stack([kap * f for _, _, _, f, _ in cases])
    scene = Scene(eta=torch.tensor([e for *_, e in cases], dtype=torch.float64), length=length,
                  theta0=float(theta0), effects=effects)
    sol = _solve_checked(kb, scene, options, "tolerance")
    xy = torch.stack((sol.x, sol.y), -1)
    move = (xy - xy[:1]).norm(dim=-1)
    return tolerance_record(cases, move, kap.abs(), length, eta, eta_uncertainty)


def tolerance_cases(eta: float, eta_uncertainty: float, curvature_errors, name: str = "kappa0") -> list[tuple]:
    """The cases of a tolerance report, (name, kind, change, curvature factor, eta) each: the nominal rod, the
    natural curvature `name` off by -c and +c for every c, eta at both ends of its interval."""
    lo, hi = eta_interval(float(eta), float(eta_uncertainty))
    errs = [float(c) for c in curvature_errors]
    if any(not (math.isfinite(c) and 0 < c < 1) for c in errs):
        raise ValueError(f"curvature_errors must be relative errors in (0, 1), got {curvature_errors!r}")
    cases = [("nominal", "nominal", 0.0, 1.0, eta)]
    for c in errs:
        cases += [(f"{name} -{100 * c:g}%", "kappa0", -c, 1 - c, eta),
                  (f"{name} +{100 * c:g}%", "kappa0", c, 1 + c, eta)]
    if eta_uncertainty > 0:
        cases += [(f"eta -{100 * eta_uncertainty:g}%", "eta", -eta_uncertainty, 1.0, lo),
                  (f"eta +{100 * eta_uncertainty:g}%", "eta", eta_uncertainty, 1.0, hi)]
    return cases


def tolerance_record(cases, move: torch.Tensor, bend: torch.Tensor, length: float, eta: float,
                     eta_uncertainty: float) -> dict:
    """`tolerance`'s dict from its cases and each case's move (cases, N) from the nominal shape at the nodes;
    bend (N,) the bending curvature whose largest value sets the smallest bend radius."""
    kmax, jmax = float(bend.max()), int(bend.argmax())
    out = dict(length=length, eta=float(eta), eta_L3=float(eta) * length**3, eta_uncertainty=float(eta_uncertainty),
               eta_interval=list(eta_interval(float(eta), float(eta_uncertainty))), kappa0_max_abs=kmax,
               s_at_max=float(length * jmax / (bend.shape[0] - 1)), min_bend_radius=(1.0 / kmax) if kmax > 0 else None,
               cases=[])
    for i, (name, kind, change, _, _) in enumerate(cases[1:], start=1):
        out["cases"].append(dict(name=name, kind=kind, change=change, max_move=float(move[i].max()),
                                 mean_move=float(move[i].mean()), tip_move=float(move[i, -1])))
    return out


__all__ = ["DEFAULT_ETA_UNCERTAINTY", "eta_interval", "eta_quadrature", "parameter_jacobian", "sensitivity",
           "tolerance", "tolerance_cases", "tolerance_record"]
