"""Derivatives of a spatial rod's centre line with respect to its rest Darboux vector u0 = (kappa1, kappa2, tau).

Two routes, both the derivative of the discrete multiple-shooting solve (docs/physics.md "Rods in space: the
model", §Derivatives):

- `spatial_tangents` (tangent-linear, forward): along P directions of u0 on the nodes, each segment carries
  G' = A G + (J_r(psi)^-1 du0, 0) and the position sensitivities X' = (d d3 / d y) (Phi, G) beside the state,
  in the solve's own RK4 layout; the segment starts move by J dz = -dR/du0 (the Newton matrix, by blocks).
  RK4 applied to the variational equations with the base state is exactly the derivative of RK4 applied to the
  base state.
- `spatial_positions` (adjoint, reverse): a custom autograd.Function whose forward is the solve and whose
  backward is the discrete adjoint of the shooting equations. With the converged starts Z held as a constant
  value, the step Z* = Z (+) (-J^-1 R(Z, u0)) has value Z and derivative dZ/du0 = -J^-1 dR/du0, so reverse-mode
  through one shooting evaluation from Z* (RK4's own adjoint) and one transposed Newton solve gives
  v^T d positions / d u0 for a cotangent v, at the cost of about one forward evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torchdiffeq import odeint

from . import rotations as so3
from .blocks import solve_newton
from .curvature import GridCurvature
from .curve import NotConvergedError
from .shooting import Solution, SolverOptions, prepare, solve


def _spatial_options(options: SolverOptions | None, segments: int | None = None) -> SolverOptions:
    opts = replace(options or SolverOptions(), model="spatial")
    return opts if segments is None else replace(opts, segments=segments)


def _check_u0(u0: torch.Tensor) -> None:
    if not isinstance(u0, torch.Tensor) or u0.ndim != 3 or u0.shape[-1] != 3:
        raise ValueError(f"u0 must be a tensor (B, N, 3) of (kappa1, kappa2, tau) on the nodes, got "
                         f"{getattr(u0, 'shape', type(u0).__name__)}")


def spatial_tangents(sol: Solution, scene, directions: torch.Tensor, options: SolverOptions | None = None,
                     with_starts: bool = False):
    """d positions / d phi at the nodes, (B, N, 3, P), at a converged spatial `Solution` of B rods.

    directions: d u0 / d phi on the nodes, (N, 3, P) shared by all rods or (B, N, 3, P) per rod.
    with_starts: also return d starts / d phi (B, K, 6, P), the segment starts' first-order move in the chart
    of a Newton step (`SpatialRod.advance`), for a warm start's predictor (docs/design.md §3).
    """
    if sol.model != "spatial":
        raise ValueError("spatial_tangents needs a Solution of the spatial model (solver model 'spatial')")
    b, n_nodes = sol.kappa0.shape[:2]
    if directions.shape[-3:-1] != (n_nodes, 3) or directions.ndim not in (3, 4):
        raise ValueError(f"directions must be (N={n_nodes}, 3, P) or (B, N, 3, P), got {tuple(directions.shape)}")
    opts = _spatial_options(options, sol.starts.shape[1])
    model, _, sh = prepare(sol.kappa0, scene, opts)
    b, k = sol.starts.shape[:2]
    d, m, n, p = sh.d, sh.m, sh.n, directions.shape[-1]
    dtype, device = sol.x.dtype, sol.x.device
    rods = torch.arange(b, device=device)
    rows = 1 if directions.ndim == 3 else b
    grid = directions.reshape(rows, n, 3 * p).permute(0, 2, 1).reshape(rows * 3 * p, n).to(dtype)
    dkappa = GridCurvature(grid, sh.length)
    z = sol.starts.to(dtype)
    state0, frames = model.start(z)
    eta_col = sh.eta[:, None]
    sizes = (d, d * d, d * p, 3 * d, 3 * p)
    eye = torch.eye(d, dtype=dtype, device=device).expand(b, k, d, d)
    y0 = torch.cat((state0, model.phi_start(eye).flatten(-2), z.new_zeros(b, k, sum(sizes[2:]))), -1)

    def func(tau, y):
        q, phi, g, _, _ = torch.split(y, sizes, -1)
        phi, g = phi.unflatten(-1, (d, d)), g.unflatten(-1, (d, p))
        f, a = model.rhs(sh.coefficients(tau, rods), q, eta_col, frames)
        _, expo, jr, jri, _, _ = so3.kinematics(q[..., :3])
        rot = frames @ expo
        du0 = dkappa(sh.seg_start + tau).view(rows, 3, p, k).permute(0, 3, 1, 2)  # (B or 1, K, 3, P)
        dg = a @ g
        dg[..., :3, :] += jri @ du0
        d1, d2 = rot[..., :, 0], rot[..., :, 1]
        turn = torch.stack((-d2, d1, torch.zeros_like(d1)), -1)  # d d3 / d eps for R -> R exp(eps)
        dd3 = turn @ jr  # d d3 / d psi (B, K, 3, 3)
        xphi = dd3 @ phi[..., :3, :]
        xphi = torch.cat((xphi[..., :3] + turn @ expo.transpose(-1, -2), xphi[..., 3:]), -1)  # the start frame's turn
        return torch.cat((f, model.variational(q, a, phi).flatten(-2), dg.flatten(-2), xphi.flatten(-2),
                          (dd3 @ g[..., :3, :]).flatten(-2)), -1)

    kw = dict(method="rk4") if opts.method == "rk4" else dict(method="dopri5", rtol=opts.rtol, atol=opts.atol)
    with torch.no_grad():
        out = odeint(func, y0, sh.tau, **kw)  # (m + 1, B, K, D)
        q, phi, g, xphi, xg = torch.split(out, sizes, -1)
        g = g.unflatten(-1, (d, p))
        xphi, xg = xphi.unflatten(-1, (3, d)), xg.unflatten(-1, (3, p))
        # dR/du0: continuity rows read G at the segment ends through d(residual)/d(end state); the tip reads G at S
        _, left, _, _ = model.continuity(q[m, :, :-1], z, frames)
        _, dgrad = model.tip_residual(q[m - sh.pad, :, -1])
        tip = dgrad @ g[m - sh.pad, :, -1]  # (B, d - c, P)
        cont = left @ g[m, :, :-1]
        last = torch.cat((tip.new_zeros(b, sh.c, p), tip), 1)[:, None]
        rhs = torch.cat((cont, last), 1).reshape(b, k * d, p)
        dz = -solve_newton(sol.newton_blocks, sh.c, rhs)[0].view(b, k, d, p)
        dxyz = xphi @ dz[None] + xg  # (m + 1, B, K, 3, P)
        body = dxyz[:m].permute(1, 2, 0, 3, 4).reshape(b, k * m, 3, p)
        seg = dxyz[m, :, :-1]  # increments across whole segments
        offsets = torch.cat((seg.new_zeros(b, 1, 3, p), torch.cumsum(seg, 1)), 1).repeat_interleave(m, 1)
        offsets = torch.cat((offsets, offsets[:, -1:]), 1)[:, :n]
        out = torch.cat((body, dxyz[m, :, -1:]), 1)[:, :n] + offsets
        return (out, dz) if with_starts else out


@dataclass(frozen=True)
class _Config:
    """The Function's non-tensor inputs, bundled so backward returns one None for them."""

    scene: object
    options: SolverOptions
    init: Solution | None
    sink: dict


class _SpatialPositions(torch.autograd.Function):
    """Node positions (B, N, 3) of spatial rods from u0 (B, N, 3), with the discrete adjoint in backward."""

    @staticmethod
    def forward(ctx, u0: torch.Tensor, config: _Config):
        sol = solve(u0.detach(), config.scene, options=config.options, init=config.init)
        if not bool(sol.converged.all()):
            raise NotConvergedError("the spatial forward solve did not converge", sol)
        ctx.save_for_backward(u0.detach())
        ctx.solution, ctx.config = sol, config
        config.sink["solution"] = sol
        return sol.positions.clone()

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        (u0,) = ctx.saved_tensors
        sol, config = ctx.solution, ctx.config
        opts = replace(config.options, segments=sol.starts.shape[1])
        with torch.enable_grad():
            u = u0.clone().requires_grad_(True)
            model, _, sh = prepare(u, config.scene, opts, cache=False)
            rods = torch.arange(u.shape[0], device=u.device)
            z = sol.starts.to(u)
            ev = sh.evaluate(z, sh.eta, rods)
            step = -solve_newton(ev.blocks.detach(), sh.c, ev.residual[..., None])[0][..., 0]
            z_star = model.advance(z, step.view(z.shape[0], z.shape[1], sh.d))
            _, pos = sh.node_states(sh.evaluate(z_star, sh.eta, rods))
            (grad,) = torch.autograd.grad((pos * grad_out).sum(), u)
        return grad, None


def spatial_positions(u0: torch.Tensor, scene, options: SolverOptions | None = None, init: Solution | None = None,
                      return_solution: bool = False):
    """Node positions (B, N, 3) of spatial rods with rest Darboux vector u0 (B, N, 3), differentiable in u0.

    Backward is the discrete adjoint of the shooting equations (module docstring). Raises `NotConvergedError`
    when the forward solve does not converge.
    """
    _check_u0(u0)
    config = _Config(scene, _spatial_options(options), init, {})
    pos = _SpatialPositions.apply(u0, config)
    return (pos, config.sink["solution"]) if return_solution else pos


__all__ = ["spatial_positions", "spatial_tangents"]
