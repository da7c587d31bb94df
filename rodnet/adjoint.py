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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torchdiffeq import odeint

from .curvature import GridCurvature
from .gradients import converged_solution, hermite_curve
from .shooting import Solution, SolverOptions, prepare

_GAUSS_U, _GAUSS_W = (torch.from_numpy(a) for a in np.polynomial.legendre.leggauss(3))


@dataclass(frozen=True)
class _Config:
    """The Function's non-tensor inputs, in one bundle so backward returns a single None for them."""

    scene: object
    options: SolverOptions | None
    init: Solution | None
    sink: dict  # forward leaves its Solution here, for warm starts and diagnostics


@dataclass
class _Saved:
    shooter: object
    model: object
    solution: Solution
    s_query: torch.Tensor


def _node_cotangents(saved: _Saved, grad_out: torch.Tensor):
    """dL/dx_j, dL/dy_j, dL/dtheta_j (B', N) from dL/dGamma(s_i) (B', n, 2) through the Hermite interpolant."""
    sol, h = saved.solution, saved.shooter.h
    reps = grad_out.shape[0] // sol.x.shape[0]
    with torch.enable_grad():
        x, y, th = (v.detach().repeat_interleave(reps, 0).requires_grad_(True) for v in (sol.x, sol.y, sol.theta))
        curve = hermite_curve(h, x, y, th, saved.s_query.repeat_interleave(reps, 0))
        return torch.autograd.grad(curve, (x, y, th), grad_out)


def _backward(saved: _Saved, grad_out: torch.Tensor) -> torch.Tensor:
    """dL/dkappa0 (B', N) for cotangents grad_out (B', n, 2); B' may be a multiple r*B (rod-major repeats)."""
    sh, model, sol = saved.shooter, saved.model, saved.solution
    b = sol.x.shape[0]
    bb = grad_out.shape[0]
    reps = bb // b
    d, k, m, n, h = sh.d, sh.k, sh.m, sh.n, sh.h
    dtype, device = grad_out.dtype, grad_out.device
    eta = sh.eta.repeat_interleave(reps)  # (B',)
    length = sh.length

    gx, gy, gth = _node_cotangents(saved, grad_out)
    # mu_j, H_j on interval j = [s_j, s_j+1]: the sums over nodes i >= j + 1
    tail = lambda v: torch.flip(torch.cumsum(torch.flip(v[:, 1:], (1,)), 1), (1,))  # noqa: E731
    mux, muy, hj = tail(gx), tail(gy), tail(gth)  # (B', N-1)
    x, y = (v.repeat_interleave(reps, 0) for v in (sol.x, sol.y))
    dx, dy = x[:, 1:] - x[:, :-1], y[:, 1:] - y[:, :-1]
    f_step = -mux * dy + muy * dx  # int over interval j of mu_j . n
    f_nodes = torch.cat((torch.flip(torch.cumsum(torch.flip(f_step, (1,)), 1), (1,)), f_step.new_zeros(bb, 1)), 1)
    e_nodes = torch.cat((hj.new_zeros(bb, 1), -eta[:, None] * h * torch.cumsum(hj, 1)), 1)  # (B', N)

    states = torch.stack((sol.theta, sol.M, sol.V, sol.T), -1)[..., :d].repeat_interleave(reps, 0)  # (B', N, d)
    state_interp = GridCurvature(states.permute(0, 2, 1).reshape(bb * d, n), length)
    theta_nodes = sol.theta.repeat_interleave(reps, 0)
    kappa_rep = model.kappa0.values.repeat_interleave(reps, 0)
    interp_kappa = GridCurvature(kappa_rep, length)

    def fields(s: torch.Tensor):
        """Forward state q, Jacobian A, and forcing F, E at positions s (M,), for all B' rods."""
        q = state_interp(s).view(bb, d, -1).permute(0, 2, 1)  # (B', M, d)
        coef = tuple(interp_kappa(s) if i == 0 else c for i, c in enumerate(model.coefficients(s)))
        _, a = model.rhs(coef, q, eta[:, None])
        sc = s.clamp(0.0, length)
        j = torch.floor(sc / h).long().clamp(0, n - 2)
        pos = hermite_curve(h, x, y, theta_nodes, sc.expand(bb, -1))
        jj = j.expand(bb, -1)
        at = lambda v, idx: torch.gather(v, 1, idx)  # noqa: E731
        f = (at(f_nodes, jj + 1) - at(mux, jj) * (at(y, jj + 1) - pos[..., 1])
             + at(muy, jj) * (at(x, jj + 1) - pos[..., 0]))
        e = at(e_nodes, jj) - eta[:, None] * at(hj, jj) * (sc - j * h)
        inside = (s <= length * (1 + 1e-12)).to(dtype)
        return q, a * inside[:, None, None], f * inside, e * inside

    # Fixed-step RK4 visits local positions i*h/3 only: evaluate the fields there in one vectorised call.
    thirds = torch.arange(3 * m + 1, dtype=dtype, device=device) * (h / 3)
    table = None
    if sh.opts.method == "rk4":
        _, a_t, f_t, e_t = fields((sh.seg_start[:, None] + thirds).reshape(-1))
        table = (a_t.unflatten(1, (k, 3 * m + 1)), f_t.unflatten(1, (k, 3 * m + 1)), e_t.unflatten(1, (k, 3 * m + 1)))

    def func(tau, state):
        i = round(float(tau.detach()) * 3 / h)
        if table is not None and abs(i * h / 3 - float(tau)) < 1e-9 * h and 0 <= i <= 3 * m:
            a, f, e = (v[:, :, i] for v in table)
        else:
            _, a, f, e = fields(sh.seg_start + tau)
        lam, psi = state[..., :d], state[..., d:].unflatten(-1, (d, d))
        at = a.transpose(-1, -2)
        shifted = lam.clone()
        shifted[..., 1] = shifted[..., 1] + e
        dlam = -(at @ shifted[..., None])[..., 0]
        dlam[..., 1] = dlam[..., 1] - eta[:, None] * f
        return torch.cat((dlam, (-(at @ psi)).flatten(-2)), -1)

    # backward in local tau over every segment: nodes and 3 Gauss points per interval
    gauss = _GAUSS_U.to(dtype=dtype, device=device)
    local = torch.cat((torch.arange(m + 1, dtype=dtype, device=device),
                       (torch.arange(m, dtype=dtype, device=device)[:, None] + (gauss + 1) / 2).flatten()))
    local, order = torch.sort(local * h, descending=True)
    eye = torch.eye(d, dtype=dtype, device=device).expand(bb, k, d, d)
    y0 = torch.cat((grad_out.new_zeros(bb, k, d), eye.flatten(-2)), -1)
    if sh.opts.method == "rk4":
        out = odeint(func, y0, local, method="rk4", options=dict(step_size=h, interp="cubic"))
    else:
        out = odeint(func, y0, local, method="dopri5", rtol=sh.opts.rtol, atol=sh.opts.atol)
    out = torch.empty_like(out).index_copy_(0, order, out)  # back to the unsorted layout
    node_out, gauss_out = out[: m + 1], out[m + 1:].unflatten(0, (m, 3))

    # multiple-shooting combination: lam = Psi nu + p on each segment; J^T xi = -p(start)
    jac = sol.newton_matrix.repeat_interleave(reps, 0)
    p_start = node_out[0, ..., :d]  # (B', K, d)
    xi = torch.linalg.solve(jac.transpose(-1, -2), -p_start.reshape(bb, k * d)).view(bb, k, d)
    end_state = states[:, -1, :]
    _, dg = model.tip_residual(end_state)
    nu = xi.clone()
    nu[:, -1] = (dg.transpose(-1, -2) @ xi[:, -1, 1:, None])[..., 0]

    def lam_at(o):  # o (..., B', K, d + d^2) -> lam (..., B', K, d)
        psi = o[..., d:].unflatten(-1, (d, d))
        return (psi @ nu[..., None])[..., 0] + o[..., :d]

    lam_g = lam_at(gauss_out)  # (m, 3, B', K, d)
    # quadrature points in s, per interval (segment k, step i, Gauss l) -> (B', K, m, 3)
    steps = torch.arange(m, dtype=dtype, device=device)[:, None]
    s_g = sh.seg_start[:, None, None] + (steps + (gauss + 1) / 2) * h
    s_flat = s_g.reshape(-1)  # (K*m*3,)
    q, _, f, e = fields(s_flat)
    lam_flat = lam_g.permute(2, 3, 0, 1, 4).reshape(bb, -1, d)  # (B', K*m*3, d)
    j = torch.floor(s_flat.clamp(0.0, length) / h).long().clamp(0, n - 2)
    big_lam_theta = lam_flat[..., 0] + f + hj[:, j]
    density = big_lam_theta
    if d == 4:  # general model: kappa0 also enters V' = ... + kappa T and T' = ... - kappa V
        density = density + lam_flat[..., 2] * q[..., 3] - lam_flat[..., 3] * q[..., 2]
    weights = (_GAUSS_W.to(dtype=dtype, device=device) * h / 2).repeat(k * m)
    valid = (s_flat <= length * (1 + 1e-12)).to(dtype)
    idx, phi = interp_kappa.stencil(s_flat)  # (M, 4)
    contrib = (density * weights * valid)[..., None] * phi  # (B', M, 4)
    grad = grad_out.new_zeros(bb, n)
    grad.index_add_(1, idx.reshape(-1), contrib.reshape(bb, -1))
    return grad


class _AdjointCurve(torch.autograd.Function):
    """Gamma(s_i) from kappa0 nodes, with the paper's adjoint in backward. Use `adjoint_curve`."""

    @staticmethod
    def forward(ctx, kappa0: torch.Tensor, s_query: torch.Tensor, config: _Config):
        sol = converged_solution(kappa0, config.scene, config.options, config.init)
        model, _, shooter = prepare(kappa0.detach(), config.scene, config.options)
        ctx.saved = _Saved(shooter, model, sol, s_query.detach())
        config.sink["solution"] = sol
        return hermite_curve(shooter.h, sol.x, sol.y, sol.theta, s_query)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        return _backward(ctx.saved, grad_out.contiguous()), None, None


def adjoint_curve(kappa0, scene, s, options=None, init=None):
    """(B, n, 2) curve with adjoint gradient, and the forward Solution. Inputs already validated."""
    config = _Config(scene, options, init, {})
    curve = _AdjointCurve.apply(kappa0, s, config)
    return curve, config.sink["solution"]


def curve_jacobian(kappa0: torch.Tensor, scene, s, options: SolverOptions | None = None, init=None):
    """d Gamma(s_i) / d kappa_j, shape (B, n, 2, N), by one adjoint backward with all 2n cotangents at once."""
    from .gradients import check_query

    s = check_query(kappa0, scene, s)
    sol = converged_solution(kappa0, scene, options, init)
    model, _, shooter = prepare(kappa0.detach(), scene, options)
    saved = _Saved(shooter, model, sol, s)
    b, nq = s.shape
    basis = torch.eye(2 * nq, dtype=kappa0.dtype, device=kappa0.device).view(2 * nq, nq, 2)
    grads = _backward(saved, basis.repeat(b, 1, 1))  # (B*2n, N), rod-major
    return grads.view(b, nq, 2, -1), sol
