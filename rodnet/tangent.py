"""Forward sensitivities of the deformed curve: d Gamma(s_i) / d phi along P directions of kappa0.

Levenberg-Marquardt needs the Jacobian of the point residuals with respect to the P surrogate parameters.
The adjoint (`rodnet.adjoint.curve_jacobian`) gets it from 3(N-1) node cotangents, O(N^2) per rod; when
P << 2n the tangent-linear model is far cheaper: one integration with P extra columns.

For a converged equilibrium with segment starts z_k, each segment's state q(tau) and its derivatives ride
along in one fixed-step RK4 pass over the solve's own shooting layout (same segments, same steps):

    q' = f(q),  Phi' = A Phi,  G' = A G + b dkappa0(s)^T,  X_Phi' = w Phi_theta,  X_G' = w G_theta,

with A = df/dq, b = df/dkappa0, w = (-sin theta, cos theta) (the position increments), Phi(0) = I and
G(0) = 0. RK4 applied to the variational equations together with the base state is exactly the
derivative of RK4 applied to the base state, so these are the derivatives of the discrete solve, not an
approximation of them. The segment-start sensitivities come from the solve's own Newton matrix:
J dZ = -dR/dkappa0 dkappa0, where dR/dkappa0 reads G at the segment ends and at the tip. Then
dq = Phi dz_k + G on every node, the position offsets accumulate over segments as in the forward, and
the Hermite interpolant (`rodnet.curve.hermite_curve`) carries the node derivatives to the query points.
"""

from __future__ import annotations

from dataclasses import replace

import torch
from torchdiffeq import odeint

from .blocks import solve_newton
from .curvature import GridCurvature
from .curve import hermite_basis
from .shooting import Solution, SolverOptions, prepare

_MAX_STATE = 1 << 25  # entries of the augmented state per pass (~256 MB in float64); rods go in chunks above it


def curve_tangents(sol: Solution, scene, s: torch.Tensor, directions: torch.Tensor,
                   options: SolverOptions | None = None, with_starts: bool = False):
    """d Gamma(s_i) / d phi_p, shape (B, n, 2, P), at a converged `Solution` of B rods; with_starts: also the
    segment-start sensitivities d z / d phi (B, K, d, P), a first-order predictor of the next solve's start.

    Args:
        sol: the converged forward solution (its kappa0 nodes, segment starts and Newton matrix are used).
        scene: the `Scene` it was solved for.
        s: (B, n) query positions in [0, S].
        directions: d kappa0 / d phi on the N nodes, (N, P) shared by all rods or (B, N, P) per rod.
        options: the solve's `SolverOptions` (the segment count is taken from `sol`).
    """
    b, n_nodes = sol.kappa0.shape
    shared = directions.ndim == 2
    if (directions.shape[0] != n_nodes) if shared else (directions.shape[:2] != (b, n_nodes)):
        raise ValueError(f"directions must be (N={n_nodes}, P) or (B={b}, N, P), got {tuple(directions.shape)}")
    p = directions.shape[-1]
    width = 2 + 4 + 2 * p + 4 + 2 * p if not scene.needs_general_shooting else 4 + 16 + 4 * p + 8 + 2 * p
    per_rod = width * sol.starts.shape[1] * (n_nodes // max(sol.starts.shape[1], 1) + 2)
    chunk = max(1, _MAX_STATE // max(per_rod, 1))
    if b > chunk:
        parts = [_tangents(_rows(sol, slice(i, i + chunk)), _rows_scene(scene, slice(i, i + chunk), b),
                           s[i:i + chunk], directions if shared else directions[i:i + chunk], options)
                 for i in range(0, b, chunk)]
        tan, dz = torch.cat([t for t, _ in parts]), torch.cat([z for _, z in parts])
    else:
        tan, dz = _tangents(sol, scene, s, directions, options)
    return (tan, dz) if with_starts else tan


def _rows(sol: Solution, sel) -> Solution:
    return sol.rows(sel)


def _rows_scene(scene, sel, b: int):
    eta = torch.as_tensor(scene.eta, dtype=torch.float64).expand(b)[sel]
    theta0 = torch.as_tensor(scene.theta0, dtype=torch.float64).expand(b)[sel]
    return replace(scene, eta=eta, theta0=theta0)


def _tangents(sol: Solution, scene, s, directions, options) -> torch.Tensor:
    opts = replace(options or SolverOptions(), segments=sol.starts.shape[1])
    model, _, sh = prepare(sol.kappa0, scene, opts)
    if sh.k != sol.starts.shape[1]:
        raise ValueError(f"the solution has {sol.starts.shape[1]} segments but its grid gives {sh.k}")
    b, k, d = sol.starts.shape
    m, n, h = sh.m, sh.n, sh.h
    p = directions.shape[-1]
    dtype, device = sol.theta.dtype, sol.theta.device
    rods = torch.arange(b, device=device)
    # shared directions (a linear surrogate's basis) are interpolated once, not once per rod
    rows = 1 if directions.ndim == 2 else b
    dkappa = GridCurvature(directions.reshape(rows, n, p).transpose(1, 2).reshape(rows * p, n).to(dtype), sh.length)
    eta_col = sh.eta[:, None]
    sizes = (d, d * d, d * p, 2 * d, 2 * p)
    eye = torch.eye(d, dtype=dtype, device=device).expand(b, k, d, d)
    y0 = torch.cat((sol.starts.to(dtype), eye.flatten(-2), sol.starts.new_zeros(b, k, sum(sizes[2:]))), -1)

    def func(tau, y):
        q, phi, g, _, _ = torch.split(y, sizes, -1)
        phi, g = phi.unflatten(-1, (d, d)), g.unflatten(-1, (d, p))
        f, a = model.rhs(sh.coefficients(tau, rods), q, eta_col)
        dk = dkappa(sh.seg_start + tau).view(rows, p, k).transpose(1, 2)  # (B or 1, K, P)
        dg = a @ g
        dg[..., 0, :] += dk
        if d == 4:  # kappa0 also enters V' (+ kappa T) and T' (- kappa V)
            dg[..., 2, :] += q[..., 3:4] * dk
            dg[..., 3, :] -= q[..., 2:3] * dk
        w = torch.stack((-torch.sin(q[..., 0]), torch.cos(q[..., 0])), -1)[..., None]  # (B, K, 2, 1)
        return torch.cat((f, (a @ phi).flatten(-2), dg.flatten(-2), (w * phi[..., 0:1, :]).flatten(-2),
                          (w * g[..., 0:1, :]).flatten(-2)), -1)

    kw = dict(method="rk4") if opts.method == "rk4" else dict(method="dopri5", rtol=opts.rtol, atol=opts.atol)
    with torch.no_grad():
        out = odeint(func, y0, sh.tau, **kw)  # (m + 1, B, K, D)
        _, phi, g, xphi, xg = torch.split(out, sizes, -1)
        phi, g = phi.unflatten(-1, (d, d)), g.unflatten(-1, (d, p))
        xphi, xg = xphi.unflatten(-1, (2, d)), xg.unflatten(-1, (2, p))

        # segment-start sensitivities from the shooting equations: J dZ = -dR/dkappa0
        _, dgrad = model.tip_residual(out[m - sh.pad, :, -1, :d])
        tip = dgrad @ g[m - sh.pad, :, -1]  # (B, d - 1, P)
        rhs = torch.cat((g[m, :, :-1], torch.cat((tip.new_zeros(b, 1, p), tip), 1)[:, None]), 1)
        dz = -solve_newton(sol.newton_blocks, model.n_clamp, rhs.reshape(b, k * d, p))[0].view(b, k, d, p)

        # node derivatives of theta and of the positions, stitched over segments as `Shooter.profiles`
        dth = (phi[..., 0:1, :] @ dz[None]).squeeze(-2) + g[..., 0, :]  # (m + 1, B, K, P)
        dxy = xphi @ dz[None] + xg  # (m + 1, B, K, 2, P)
        body_th = dth[:m].permute(1, 2, 0, 3).reshape(b, k * m, p)
        body_xy = dxy[:m].permute(1, 2, 0, 3, 4).reshape(b, k * m, 2, p)
        th_nodes = torch.cat((body_th, dth[m, :, -1:]), 1)[:, :n]
        seg = dxy[m, :, :-1]  # (B, K - 1, 2, P) increments across whole segments
        offsets = torch.cat((seg.new_zeros(b, 1, 2, p), torch.cumsum(seg, 1)), 1).repeat_interleave(m, 1)
        offsets = torch.cat((offsets, offsets[:, -1:]), 1)[:, :n]
        xy_nodes = torch.cat((body_xy, dxy[m, :, -1:]), 1)[:, :n] + offsets  # (B, N, 2, P)

        # Hermite chaining to the query points (`hermite_curve`, differentiated in x, y, theta)
        j, h00, h10, h01, h11 = hermite_basis(s, h, n)
        th0, th1 = torch.gather(sol.theta, 1, j), torch.gather(sol.theta, 1, j + 1)
        idx = j[..., None].expand(-1, -1, p)
        a0, a1 = torch.gather(th_nodes, 1, idx), torch.gather(th_nodes, 1, idx + 1)  # (B, n, P)
        x0 = torch.gather(xy_nodes, 1, j[..., None, None].expand(-1, -1, 2, p))
        x1 = torch.gather(xy_nodes, 1, (j + 1)[..., None, None].expand(-1, -1, 2, p))
        c = lambda v: v[..., None]  # noqa: E731
        dx = (c(h00) * x0[:, :, 0] + c(h01) * x1[:, :, 0]
              - h * (c(h10 * torch.sin(th0)) * a0 + c(h11 * torch.sin(th1)) * a1))
        dy = (c(h00) * x0[:, :, 1] + c(h01) * x1[:, :, 1]
              + h * (c(h10 * torch.cos(th0)) * a0 + c(h11 * torch.cos(th1)) * a1))
    return torch.stack((dx, dy), 2), dz


__all__ = ["curve_tangents"]
