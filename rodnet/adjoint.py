"""The paper's adjoint gradient (Sec. 4.4) as a custom autograd.Function.

Forward (`eq:ODE` with `eq:clamped_BC`, `eq:free_BC`): the multiple-shooting solve, run without an autograd
graph, then the curve Gamma(s_i) at the query points by cubic Hermite interpolation of the node positions
with node tangents t = (cos theta, sin theta).

Backward (`eq:param_ode`, `eq:param_BC`, `eq:grad`): for a loss L with cotangent dL/dGamma(s_i), the
adjoint lambda of the model state q solves, backwards in s,

    lambda' = -A(s)^T lambda - (mu(s) . n(theta(s)) + sum_j c_j delta(s - s_j)) e_theta,

with A = df/dq the model Jacobian, n = (-sin theta, cos theta), and

- lambda_u(0) = 0 for the clamp unknowns u (M, and V, T in the general model): `eq:param_BC` at s = 0;
- lambda(S) orthogonal to the free-end constraints' null space (lambda_theta(S) = 0 for gravity alone): at S.

The gradient is dL/dkappa0(s) = lambda . df/dkappa0 (`eq:grad`), then projected onto the node values
through the same cubic interpolation the forward uses: dL/dkappa_j = int lambda . df/dkappa0 phi_j ds.

How the discrete MSE enters (jump conditions): the Hermite interpolant makes each Gamma(s_i) depend on
the node values x_j, y_j, theta_j, so the loss puts point loads on the nodes. The position part is the
paper's lambda_5, lambda_6: piecewise constant, mu(s) = sum_{nodes j > s} dL/dGamma_j, jumping at nodes. The
theta part c_j = dL/dtheta_j makes lambda_theta jump by c_j at node j. Jumps sit on nodes only, i.e. on
step boundaries of the integration, never inside a step.

Why the substitution below: a jump inside the right-hand side would break RK4's order, and an RK4 stage
cannot tell which side of a node it is on. So with H(s) = sum_{j > s} c_j, F(s) = int_s^S mu . n dt and
E(s) = -eta int_0^s H dt, write lambda = lam + (F + H) e_theta + E e_M. Then (using A^T e_theta = eta e_M,
true for both models since theta' = eta M + kappa0)

    lam' = -A^T (lam + E e_M) - eta F e_M,

whose forcing F, E is continuous (F is exact between nodes from the Hermite positions), with the same
homogeneous boundary conditions. lam is found by multiple shooting over the forward's segments: one batched
backward odeint of the particular solutions and the propagators Psi' = -A^T Psi, then one solve with the
transposed forward Newton matrix J^T, whose structure is exactly the segment continuity of lam.

Many cotangents at once (`curve_jacobian`): everything above is linear in the node cotangents, and Psi, A
do not depend on them, so C cotangents are C extra columns of the propagator's state. The full Jacobian
d Gamma(s_i) / d kappa0 takes the 3(N-1) unit node cotangents (O(N^2) work, independent of the number of
points n), then the Hermite interpolant's 4 non-zero node weights per point (O(n N)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torchdiffeq import odeint

from .blocks import solve_newton
from .curvature import GridCurvature
from .curve import check_query, converged_solution, hermite_basis, hermite_curve
from .shooting import Solution, SolverOptions, prepare

_GAUSS_U, _GAUSS_W = (torch.from_numpy(a) for a in np.polynomial.legendre.leggauss(3))


@dataclass(frozen=True)
class _Config:
    """The Function's non-tensor inputs, in one bundle so backward returns a single None for them."""

    scene: object
    options: SolverOptions | None
    init: Solution | None
    solution: Solution | None  # the caller's converged solve of this kappa0 (skips the forward solve)
    sink: dict  # forward leaves its Solution here, for warm starts and diagnostics


@dataclass
class _Saved:
    shooter: object
    model: object
    solution: Solution
    s_query: torch.Tensor


def _node_cotangents(saved: _Saved, grad_out: torch.Tensor):
    """dL/dx_j, dL/dy_j, dL/dtheta_j (B, N) from dL/dGamma(s_i) (B, n, 2) through the Hermite interpolant."""
    sol, h = saved.solution, saved.shooter.h
    with torch.enable_grad():
        x, y, th = (v.detach().requires_grad_(True) for v in (sol.x, sol.y, sol.theta))
        curve = hermite_curve(h, x, y, th, saved.s_query)
        # <curve, grad_out> as a scalar: a tensor grad_outputs makes torch import sympy (~0.5 s) on first use.
        return torch.autograd.grad((curve * grad_out).sum(), (x, y, th))


def _flip_cumsum(v: torch.Tensor) -> torch.Tensor:
    """Sums over the last axis from each position to the end."""
    return torch.flip(torch.cumsum(torch.flip(v, (-1,)), -1), (-1,))


def _adjoint_nodes(saved: _Saved, gx: torch.Tensor, gy: torch.Tensor, gth: torch.Tensor) -> torch.Tensor:
    """dL/dkappa0 (B, C, N) for C node cotangents per rod: dL/dx_j, dL/dy_j, dL/dtheta_j, each (B, C, N).

    The adjoint is linear in the cotangents and its propagators Psi and the model Jacobian A are the same for
    all of them, so the C particular solutions ride along as extra columns of the propagator's state: one
    backward odeint of (B, K, d, d + C), one solve with J^T for C right-hand sides.
    """
    sh, model, sol = saved.shooter, saved.model, saved.solution
    b, c = gx.shape[:2]
    d, k, m, n, h = sh.d, sh.k, sh.m, sh.n, sh.h
    dtype, device = gx.dtype, gx.device
    eta = sh.eta  # (B,)
    eta3 = eta[:, None, None]
    length = sh.length

    # mu_j, H_j on interval j = [s_j, s_j+1]: the sums over nodes i >= j + 1
    mux, muy, hj = (_flip_cumsum(v[..., 1:]) for v in (gx, gy, gth))  # (B, C, N-1)
    x, y = sol.x, sol.y
    dx, dy = (x[:, 1:] - x[:, :-1])[:, None], (y[:, 1:] - y[:, :-1])[:, None]
    f_step = -mux * dy + muy * dx  # int over interval j of mu_j . n
    f_nodes = torch.cat((_flip_cumsum(f_step), f_step.new_zeros(b, c, 1)), -1)  # (B, C, N)
    e_nodes = torch.cat((hj.new_zeros(b, c, 1), -eta3 * h * torch.cumsum(hj, -1)), -1)  # (B, C, N)

    states = torch.stack((sol.theta, sol.M, sol.V, sol.T), -1)[..., :d]  # (B, N, d)
    state_interp = GridCurvature(states.permute(0, 2, 1).reshape(b * d, n), length)
    interp_kappa = model.kappa0

    def fields(s: torch.Tensor):
        """Forward state q (B, M, d), Jacobian A (B, M, d, d), and forcing F, E (B, C, M) at positions s (M,)."""
        q = state_interp(s).view(b, d, -1).permute(0, 2, 1)
        _, a = model.rhs(model.coefficients(s), q, eta[:, None])
        sc = s.clamp(0.0, length)
        j = torch.floor(sc / h).long().clamp(0, n - 2)
        pos = hermite_curve(h, x, y, sol.theta, sc.expand(b, -1))
        f = (f_nodes[..., j + 1] - mux[..., j] * (y[:, j + 1] - pos[..., 1])[:, None]
             + muy[..., j] * (x[:, j + 1] - pos[..., 0])[:, None])
        e = e_nodes[..., j] - eta3 * hj[..., j] * (sc - j * h)
        inside = (s <= length * (1 + 1e-12)).to(dtype)
        return q, a * inside[:, None, None], f * inside, e * inside

    # Fixed-step RK4 visits local positions i*h/3 only: evaluate the fields there in one vectorised call.
    thirds = torch.arange(3 * m + 1, dtype=dtype, device=device) * (h / 3)
    table = None
    if sh.opts.method == "rk4":
        _, a_t, f_t, e_t = fields((sh.seg_start[:, None] + thirds).reshape(-1))
        table = (a_t.unflatten(1, (k, 3 * m + 1)),  # (B, K, 3m+1, d, d)
                 f_t.unflatten(2, (k, 3 * m + 1)).permute(0, 2, 3, 1),  # (B, K, 3m+1, C)
                 e_t.unflatten(2, (k, 3 * m + 1)).permute(0, 2, 3, 1))

    def func(tau, state):  # state (B, K, d, d + C): propagator columns, then the C particular solutions
        i = round(float(tau.detach()) * 3 / h)
        if table is not None and abs(i * h / 3 - float(tau)) < 1e-9 * h and 0 <= i <= 3 * m:
            a, f, e = (v[:, :, i] for v in table)
        else:
            _, a, f, e = fields(sh.seg_start + tau)
            f, e = f.transpose(1, 2), e.transpose(1, 2)  # (B, K, C)
        shifted = state.clone()
        shifted[..., 1, d:] += e
        out = -(a.transpose(-1, -2) @ shifted)
        out[..., 1, d:] -= eta3 * f
        return out

    # backward in local tau over every segment: nodes and 3 Gauss points per interval
    gauss = _GAUSS_U.to(dtype=dtype, device=device)
    local = torch.cat((torch.arange(m + 1, dtype=dtype, device=device),
                       (torch.arange(m, dtype=dtype, device=device)[:, None] + (gauss + 1) / 2).flatten()))
    local, order = torch.sort(local * h, descending=True)
    eye = torch.eye(d, dtype=dtype, device=device).expand(b, k, d, d)
    y0 = torch.cat((eye, gx.new_zeros(b, k, d, c)), -1)
    if sh.opts.method == "rk4":
        out = odeint(func, y0, local, method="rk4", options=dict(step_size=h, interp="cubic"))
    else:
        out = odeint(func, y0, local, method="dopri5", rtol=sh.opts.rtol, atol=sh.opts.atol)
    out = torch.empty_like(out).index_copy_(0, order, out)  # back to the unsorted layout
    node_out, gauss_out = out[: m + 1], out[m + 1:].unflatten(0, (m, 3))

    # multiple-shooting combination: lam = Psi nu + p on each segment; J^T xi = -p(start)
    p_start = node_out[0, ..., d:]  # (B, K, d, C)
    xi = solve_newton(sol.newton_blocks, model.n_clamp, -p_start.reshape(b, k * d, c), transpose=True)[0]
    xi = xi.view(b, k, d, c)
    _, dg = model.tip_residual(states[:, -1, :])
    nu = xi.clone()
    nu[:, -1] = dg.transpose(-1, -2) @ xi[:, -1, 1:]

    # lam = Psi nu + p at the Gauss points: (m, 3, B, K, d, C)
    lam_g = gauss_out[..., :d] @ nu + gauss_out[..., d:]
    # quadrature points in s, per interval (segment k, step i, Gauss l) -> (B, C, K, m, 3)
    steps = torch.arange(m, dtype=dtype, device=device)[:, None]
    s_g = sh.seg_start[:, None, None] + (steps + (gauss + 1) / 2) * h
    s_flat = s_g.reshape(-1)  # (K*m*3,)
    q, _, f, _ = fields(s_flat)
    lam_flat = lam_g.permute(2, 5, 3, 0, 1, 4).reshape(b, c, -1, d)  # (B, C, K*m*3, d)
    j = torch.floor(s_flat.clamp(0.0, length) / h).long().clamp(0, n - 2)
    density = lam_flat[..., 0] + f + hj[..., j]
    if d == 4:  # general model: kappa0 also enters V' = ... + kappa T and T' = ... - kappa V
        density = density + lam_flat[..., 2] * q[:, None, :, 3] - lam_flat[..., 3] * q[:, None, :, 2]
    weights = (_GAUSS_W.to(dtype=dtype, device=device) * h / 2).repeat(k * m)
    valid = (s_flat <= length * (1 + 1e-12)).to(dtype)
    idx, phi = interp_kappa.stencil(s_flat)  # (M, 4)
    contrib = (density * weights * valid)[..., None] * phi  # (B, C, M, 4)
    grad = gx.new_zeros(b, c, n)
    grad.index_add_(2, idx.reshape(-1), contrib.reshape(b, c, -1))
    return grad


def _backward(saved: _Saved, grad_out: torch.Tensor) -> torch.Tensor:
    """dL/dkappa0 (B, N) for the cotangent grad_out = dL/dGamma(s_i) (B, n, 2)."""
    gx, gy, gth = _node_cotangents(saved, grad_out)
    return _adjoint_nodes(saved, gx[:, None], gy[:, None], gth[:, None])[:, 0]


class _AdjointCurve(torch.autograd.Function):
    """Gamma(s_i) from kappa0 nodes, with the paper's adjoint in backward. Use `adjoint_curve`."""

    @staticmethod
    def forward(ctx, kappa0: torch.Tensor, s_query: torch.Tensor, config: _Config):
        sol = converged_solution(kappa0, config.scene, config.options, config.init, config.solution)
        model, _, shooter = prepare(kappa0.detach(), config.scene, config.options)
        ctx.saved = _Saved(shooter, model, sol, s_query.detach())
        config.sink["solution"] = sol
        return hermite_curve(shooter.h, sol.x, sol.y, sol.theta, s_query)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        return _backward(ctx.saved, grad_out.contiguous()), None, None


def adjoint_curve(kappa0, scene, s, options=None, init=None, solution=None):
    """(B, n, 2) curve with adjoint gradient, and the forward Solution. Inputs already validated."""
    config = _Config(scene, options, init, solution, {})
    curve = _AdjointCurve.apply(kappa0, s, config)
    return curve, config.sink["solution"]


def curve_jacobian(kappa0: torch.Tensor, scene, s, options: SolverOptions | None = None, init=None):
    """d Gamma(s_i) / d kappa_j, shape (B, n, 2, N), and the forward Solution.

    Gamma(s_i) depends on kappa0 only through the node values x_j, y_j, theta_j that the Hermite interpolant
    reads, so one adjoint backward with the 3(N-1) node cotangents (node 0 is clamped) gives their Jacobian
    (B, 3(N-1), N); each point then combines the rows of its interval's two end nodes. Cost and memory are
    O(N^2) for the adjoint plus O(n N) for the output, whatever the number of points n.
    """
    s = check_query(kappa0, scene, s)
    sol = converged_solution(kappa0, scene, options, init)
    model, _, shooter = prepare(kappa0.detach(), scene, options)
    saved = _Saved(shooter, model, sol, s)
    b, nq = s.shape
    n, h = shooter.n, shooter.h
    dtype, device = kappa0.dtype, kappa0.device

    # node cotangents: unit dL/dx_j, dL/dy_j, dL/dtheta_j for j = 1..N-1
    unit = torch.eye(n, dtype=dtype, device=device)[1:]
    zero = torch.zeros_like(unit)
    cot = (torch.cat((unit, zero, zero)), torch.cat((zero, unit, zero)), torch.cat((zero, zero, unit)))
    nodes = _adjoint_nodes(saved, *(v.expand(b, -1, -1) for v in cot))  # (B, 3(N-1), N)
    table = nodes.new_zeros(b, 3, n, n)  # rows x_j, y_j, theta_j of all nodes; node 0 is fixed by the clamp
    table[:, :, 1:] = nodes.view(b, 3, n - 1, n)
    table = table.view(b, 3 * n, n)

    # chain with the Hermite interpolant (`hermite_curve`): point i reads nodes j_i and j_i + 1
    j, h00, h10, h01, h11 = hermite_basis(s, h, n)
    th0, th1 = torch.gather(sol.theta, 1, j), torch.gather(sol.theta, 1, j + 1)
    ht0, ht1 = h * h10, h * h11
    weights = torch.stack((torch.stack((h00, h01, -ht0 * torch.sin(th0), -ht1 * torch.sin(th1)), -1),
                           torch.stack((h00, h01, ht0 * torch.cos(th0), ht1 * torch.cos(th1)), -1)), -2)
    rows = torch.stack((torch.stack((j, j + 1, 2 * n + j, 2 * n + j + 1), -1),
                        torch.stack((n + j, n + j + 1, 2 * n + j, 2 * n + j + 1), -1)), -2)  # (B, n, 2, 4)
    out = nodes.new_empty(b, nq, 2, n)
    rod = torch.arange(b, device=device)[:, None, None, None]
    chunk = max(1, (1 << 20) // (8 * b * n))  # points per pass: the gathered rows stay ~8 MB (float64)
    for lo in range(0, nq, chunk):
        sel = slice(lo, min(lo + chunk, nq))
        gathered = table[rod, rows[:, sel]]  # (B, c, 2, 4, N)
        out[:, sel] = (weights[:, sel, :, None, :] @ gathered)[..., 0, :]
    return out, sol
