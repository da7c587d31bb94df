"""The deformed curve at measured arc-length positions, differentiable in kappa0 by a chosen method.

`deformed_curve(kappa0, scene, s, gradient=...)` is the one public entry point. The methods:

- "adjoint": the paper's adjoint (Sec. 4.4), a custom autograd.Function in `rodnet.adjoint`.
- "autograd": backprop through torchdiffeq's odeint. The shooting unknowns Z depend on kappa0 implicitly
  through R(Z, kappa0) = 0; the step Z - J^{-1} R(Z, kappa0) with J held constant has value Z and exactly
  the implicit derivative -J^{-1} dR/dkappa0, so ordinary autograd sees it.
- "odeint_adjoint": the same, with torchdiffeq's own continuous adjoint for each integration.
- "finite_difference": central differences of the whole solve, node by node. For checking only.

Between nodes the curve is the cubic Hermite interpolant of the node positions with the node tangents
(cos theta, sin theta): fourth order, like the RK4 solve itself.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from .adjoint import adjoint_curve
from .blocks import solve_newton
from .curve import NotConvergedError, check_query, converged_solution, hermite_curve
from .shooting import Solution, SolverOptions, prepare, solve

GRADIENTS = ("adjoint", "autograd", "odeint_adjoint", "finite_difference")


def project_feet(sol: Solution, eta, points: torch.Tensor, s: torch.Tensor, steps: int = 4) -> torch.Tensor:
    """Arc lengths (B, n) of the feet of points (B, n, 2) on the deformed curves of `sol`, from stations s.

    Newton steps along each curve on the stationarity of |p - Gamma(s)|^2: s += t.r / (1 - kappa n.r), with
    r = p - Gamma(s), t, n the unit tangent and normal and kappa = theta' = eta M + kappa0 the curvature
    (linear between nodes). Local steps keep every point on its own stretch of a self-crossing curve; the
    stations stay in [0, S]. No gradient flows through the feet (at a foot d|r|/ds = 0).
    """
    with torch.no_grad():
        n_nodes = sol.theta.shape[1]
        length = float(sol.s[-1])
        h = length / (n_nodes - 1)
        eta = torch.as_tensor(eta, dtype=sol.theta.dtype, device=sol.theta.device).reshape(-1, 1)
        kap = eta * sol.M + sol.kappa0
        s = s.clamp(0.0, length).clone()
        for _ in range(steps):
            u = (s / h).clamp(0, n_nodes - 1 - 1e-12)
            j = u.floor().long().clamp(max=n_nodes - 2)
            w = u - j
            th = torch.gather(sol.theta, 1, j) * (1 - w) + torch.gather(sol.theta, 1, j + 1) * w
            kp = torch.gather(kap, 1, j) * (1 - w) + torch.gather(kap, 1, j + 1) * w
            r = points - hermite_curve(h, sol.x, sol.y, sol.theta, s)
            c, sn = torch.cos(th), torch.sin(th)
            tr = c * r[..., 0] + sn * r[..., 1]
            nr = -sn * r[..., 0] + c * r[..., 1]
            denom = 1.0 - kp * nr
            ok = denom > 0.3
            s = (s + torch.where(ok, tr / torch.where(ok, denom, torch.ones_like(denom)), tr)).clamp(0.0, length)
    return s


def _implicit_curve(kappa0, scene, s, options, init, use_odeint_adjoint: bool, solution=None):
    """Autograd through odeint, with the shooting unknowns' implicit dependence on kappa0."""
    sol = converged_solution(kappa0, scene, options, init, solution)
    model, loads, shooter = prepare(kappa0, scene, options, cache=not use_odeint_adjoint)
    shooter.use_odeint_adjoint = use_odeint_adjoint
    rods = torch.arange(kappa0.shape[0], device=kappa0.device)
    z = sol.starts.to(kappa0)
    ev = shooter.evaluate(z, shooter.eta, rods)
    z_implicit = z - solve_newton(ev.blocks.detach(), shooter.c, ev.residual[..., None])[0][..., 0].view_as(z)
    states, x, y = shooter.profiles(shooter.evaluate(z_implicit, shooter.eta, rods))
    return hermite_curve(shooter.h, x, y, states[..., 0], s), sol


def _finite_difference_curve(kappa0, scene, s, options, init, solution=None, eps: float = 1e-6):
    """Value from one solve; gradient from central differences over all N nodes, batched as 2N rods each."""
    b, n = kappa0.shape
    sol = converged_solution(kappa0, scene, options, init, solution)
    h = float(scene.length) / (n - 1)
    base = hermite_curve(h, sol.x, sol.y, sol.theta, s)
    with torch.no_grad():
        k = kappa0.detach()
        bumps = torch.eye(n, dtype=k.dtype, device=k.device) * eps
        plus = (k[:, None, :] + bumps).reshape(b * n, n)
        minus = (k[:, None, :] - bumps).reshape(b * n, n)
        eta = torch.as_tensor(scene.eta, dtype=k.dtype).expand(b).repeat_interleave(n)
        theta0 = torch.as_tensor(scene.theta0, dtype=k.dtype).expand(b).repeat_interleave(n)
        big = replace(scene, eta=eta, theta0=theta0)
        both = solve(torch.cat((plus, minus)), replace(big, eta=torch.cat((eta, eta)),
                                                       theta0=torch.cat((theta0, theta0))), options=options)
        if not bool(both.converged.all()):
            raise NotConvergedError("finite-difference solves did not converge", both)
        sq = s.repeat_interleave(n, 0)
        curve = hermite_curve(h, both.x, both.y, both.theta, torch.cat((sq, sq)))
        jac = ((curve[: b * n] - curve[b * n:]) / (2 * eps)).view(b, n, -1, 2)  # (B, N, n, 2)
    # value of the solve, gradient jac^T: a linear term that is zero in value
    return base + torch.einsum("bjqc,bj->bqc", jac, kappa0 - k), sol


def deformed_curve(
    kappa0: torch.Tensor,
    scene,
    s: torch.Tensor,
    gradient: str = "adjoint",
    options: SolverOptions | None = None,
    init: Solution | None = None,
    return_solution: bool = False,
    solution: Solution | None = None,
):
    """Deformed centre line at arc-length positions s, differentiable with respect to kappa0.

    Args:
        kappa0: (B, N) natural curvature on the solver's N uniform nodes over [0, S].
        scene: `Scene`; batched eta/theta0 of shape (B,) allowed.
        s: (B, n) or (n,) query positions in [0, S].
        gradient: one of "adjoint", "autograd", "odeint_adjoint", "finite_difference".
        options: `SolverOptions` of the forward solve.
        init: a previous `Solution` to warm-start the forward Newton from.
        return_solution: also return the forward `Solution` (for warm starts and diagnostics).
        solution: the converged `Solution` of exactly this kappa0 and scene, when the caller has it: no forward
            solve is run, and the derivative uses its shooting layout.

    Returns:
        (B, n, 2) positions (and the `Solution` when asked). Raises `NotConvergedError` when the forward solve
        does not converge, rather than return a curve that is not an equilibrium.
    """
    if gradient not in GRADIENTS:
        raise ValueError(f"gradient must be one of {GRADIENTS}, got {gradient!r}")
    if scene.model == "spatial" or (isinstance(kappa0, torch.Tensor) and kappa0.ndim == 3):
        raise ValueError("deformed_curve is the planar curve; for a spatial rod use "
                         "rodnet.spatial_derivatives.spatial_positions / spatial_tangents")
    s = check_query(kappa0, scene, s)
    if gradient == "adjoint":
        curve, sol = adjoint_curve(kappa0, scene, s, options, init, solution)
    elif gradient == "finite_difference":
        curve, sol = _finite_difference_curve(kappa0, scene, s, options, init, solution)
    else:
        curve, sol = _implicit_curve(kappa0, scene, s, options, init, gradient == "odeint_adjoint", solution)
    return (curve, sol) if return_solution else curve


__all__ = ["GRADIENTS", "NotConvergedError", "check_query", "converged_solution", "deformed_curve", "hermite_curve",
           "project_feet"]
