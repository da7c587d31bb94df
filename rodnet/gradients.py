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

from .shooting import Solution, SolverOptions, prepare, solve

GRADIENTS = ("adjoint", "autograd", "odeint_adjoint", "finite_difference")


class NotConvergedError(RuntimeError):
    """A forward solve inside a differentiable call did not converge; `.solution` says which rods."""

    def __init__(self, message: str, solution: Solution):
        super().__init__(message)
        self.solution = solution


def hermite_curve(s_nodes_h: float, x, y, theta, s_query: torch.Tensor) -> torch.Tensor:
    """Positions (B, n, 2) at s_query (B, n) from node values x, y, theta (B, N) on a uniform grid."""
    n_nodes = x.shape[1]
    u_all = s_query / s_nodes_h
    j = torch.floor(u_all).long().clamp(0, n_nodes - 2)
    u = u_all - j
    h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
    h01, h11 = -2 * u**3 + 3 * u**2, u**3 - u**2

    def at(v, idx):
        return torch.gather(v, 1, idx)

    th0, th1 = at(theta, j), at(theta, j + 1)
    px = h00 * at(x, j) + h01 * at(x, j + 1) + s_nodes_h * (h10 * torch.cos(th0) + h11 * torch.cos(th1))
    py = h00 * at(y, j) + h01 * at(y, j + 1) + s_nodes_h * (h10 * torch.sin(th0) + h11 * torch.sin(th1))
    return torch.stack((px, py), dim=-1)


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


def check_query(kappa0: torch.Tensor, scene, s: torch.Tensor) -> torch.Tensor:
    """Validate kappa0 (B, N) and s ((B, n) or (n,)); return s as (B, n) in kappa0's dtype/device."""
    if not isinstance(kappa0, torch.Tensor) or kappa0.ndim != 2:
        raise ValueError(f"kappa0 must be a tensor of shape (B, N), got {getattr(kappa0, 'shape', type(kappa0))}")
    if kappa0.shape[1] < 2:
        raise ValueError(f"kappa0 grid needs at least 2 nodes, got N={kappa0.shape[1]}")
    if not torch.isfinite(kappa0).all():
        raise ValueError("kappa0 contains non-finite values (NaN or inf)")
    s = torch.as_tensor(s, dtype=kappa0.dtype, device=kappa0.device)
    b = kappa0.shape[0]
    if s.ndim == 1:
        s = s.expand(b, -1)
    if s.ndim != 2 or s.shape[0] != b:
        raise ValueError(f"s must have shape (n,) or (B={b}, n), got {tuple(s.shape)}")
    if s.shape[1] < 1:
        raise ValueError("s is empty: at least one query position is needed")
    if not torch.isfinite(s).all():
        raise ValueError("s contains non-finite values (NaN or inf)")
    length = float(scene.length)
    tol = 1e-9 * length
    if (s < -tol).any() or (s > length + tol).any():
        raise ValueError(f"s must lie in [0, S] = [0, {length}], got values in [{float(s.min())}, {float(s.max())}]")
    if scene.batch_size not in (1, b):
        raise ValueError(f"scene has batch size {scene.batch_size} but kappa0 has B={b}")
    return s.clamp(0.0, length)


def converged_solution(kappa0: torch.Tensor, scene, options: SolverOptions | None, init) -> Solution:
    sol = solve(kappa0.detach(), scene, options=options, init=init)
    if not bool(sol.converged.all()):
        bad = (~sol.converged).nonzero().flatten().tolist()
        raise NotConvergedError(f"forward solve did not converge for rods {bad} "
                                f"(residuals {sol.residual[~sol.converged].tolist()})", sol)
    return sol


def _implicit_curve(kappa0, scene, s, options, init, use_odeint_adjoint: bool):
    """Autograd through odeint, with the shooting unknowns' implicit dependence on kappa0."""
    sol = converged_solution(kappa0, scene, options, init)
    model, loads, shooter = prepare(kappa0, scene, options, cache=not use_odeint_adjoint)
    shooter.use_odeint_adjoint = use_odeint_adjoint
    rods = torch.arange(kappa0.shape[0], device=kappa0.device)
    z = sol.starts.to(kappa0)
    ev = shooter.evaluate(z, shooter.eta, rods)
    jac, residual = ev.jacobian.detach(), ev.residual
    z_implicit = z - torch.linalg.solve(jac, residual).view_as(z)
    states, x, y = shooter.profiles(shooter.evaluate(z_implicit, shooter.eta, rods))
    return hermite_curve(shooter.h, x, y, states[..., 0], s), sol


def _finite_difference_curve(kappa0, scene, s, options, init, eps: float = 1e-6):
    """Value from one solve; gradient from central differences over all N nodes, batched as 2N rods each."""
    b, n = kappa0.shape
    sol = converged_solution(kappa0, scene, options, init)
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

    Returns:
        (B, n, 2) positions (and the `Solution` when asked). Raises `NotConvergedError` when the forward solve
        does not converge, rather than return a curve that is not an equilibrium.
    """
    if gradient not in GRADIENTS:
        raise ValueError(f"gradient must be one of {GRADIENTS}, got {gradient!r}")
    s = check_query(kappa0, scene, s)
    if gradient == "adjoint":
        from .adjoint import adjoint_curve

        curve, sol = adjoint_curve(kappa0, scene, s, options, init)
    elif gradient == "finite_difference":
        curve, sol = _finite_difference_curve(kappa0, scene, s, options, init)
    else:
        curve, sol = _implicit_curve(kappa0, scene, s, options, init, gradient == "odeint_adjoint")
    return (curve, sol) if return_solution else curve


__all__ = ["GRADIENTS", "NotConvergedError", "deformed_curve", "hermite_curve", "project_feet"]
