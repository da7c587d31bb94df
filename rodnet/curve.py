"""The deformed curve between the solver's nodes, and the checks every differentiable call shares.

Between nodes the curve is the cubic Hermite interpolant of the node positions with the node tangents
(cos theta, sin theta): fourth order, like the RK4 solve itself. `rodnet.gradients` (the methods) and
`rodnet.adjoint` / `rodnet.tangent` (the derivatives) all build on this module, and it imports none of them.
"""

from __future__ import annotations

import torch

from .shooting import Solution, SolverOptions, solve


class NotConvergedError(RuntimeError):
    """A forward solve inside a differentiable call did not converge; `.solution` says which rods."""

    def __init__(self, message: str, solution: Solution):
        super().__init__(message)
        self.solution = solution


def hermite_basis(s_query: torch.Tensor, h: float, n_nodes: int):
    """Interval j (B, n) of each query and the cubic Hermite weights h00, h10, h01, h11 (B, n) there."""
    u_all = s_query / h
    j = torch.floor(u_all).long().clamp(0, n_nodes - 2)
    u = u_all - j
    return j, 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2


def hermite_curve(s_nodes_h: float, x, y, theta, s_query: torch.Tensor) -> torch.Tensor:
    """Positions (B, n, 2) at s_query (B, n) from node values x, y, theta (B, N) on a uniform grid."""
    j, h00, h10, h01, h11 = hermite_basis(s_query, s_nodes_h, x.shape[1])

    def at(v, idx):
        return torch.gather(v, 1, idx)

    th0, th1 = at(theta, j), at(theta, j + 1)
    px = h00 * at(x, j) + h01 * at(x, j + 1) + s_nodes_h * (h10 * torch.cos(th0) + h11 * torch.cos(th1))
    py = h00 * at(y, j) + h01 * at(y, j + 1) + s_nodes_h * (h10 * torch.sin(th0) + h11 * torch.sin(th1))
    return torch.stack((px, py), dim=-1)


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


def converged_solution(kappa0: torch.Tensor, scene, options: SolverOptions | None, init,
                       solution: Solution | None = None) -> Solution:
    """The converged forward solve of kappa0 (warm-started from init), or `solution` when the caller already
    holds the converged solve of exactly this kappa0 and scene (no second solve, the same shooting layout)."""
    if solution is not None:
        if tuple(solution.kappa0.shape) != tuple(kappa0.shape):
            raise ValueError(f"solution holds {tuple(solution.kappa0.shape)} rods x nodes, kappa0 is "
                             f"{tuple(kappa0.shape)}")
        sol = solution
    else:
        sol = solve(kappa0.detach(), scene, options=options, init=init)
    if not bool(sol.converged.all()):
        bad = (~sol.converged).nonzero().flatten().tolist()
        raise NotConvergedError(f"forward solve did not converge for rods {bad} "
                                f"(residuals {sol.residual[~sol.converged].tolist()})", sol)
    return sol


__all__ = ["NotConvergedError", "check_query", "converged_solution", "hermite_basis", "hermite_curve"]
