"""The rod's equilibrium ODEs, one class per set of unknowns a scene needs.

Both models share the paper's constitutive law theta' = eta*M + kappa0 (`eq:constitituve_law`) and
M' = V (`eq:moment_balance`). They differ in how the internal force (V, T) is found:

- `ReducedRod` (dead loads only, docs/physics.md §2): the force on the hanging part [s, S] is
  N(s) = q (S - s) + P, so V = Nx sin(theta) - Ny cos(theta) and T = Nx cos(theta) + Ny sin(theta) are closed
  form. State (theta, M); one unknown at the clamp, M(0). For gravity alone, q = (0, -1) and P = 0 give the
  paper's V = (S - s) cos(theta), T = (s - S) sin(theta).
- `GeneralRod` (some load turns with the rod): the paper's `eq:ODE` with a distributed dead load q,
  V' = q.n + theta' T, T' = -q.t - theta' V, with t = (cos, sin) and n = (-sin, cos). State
  (theta, M, V, T); three unknowns at the clamp, M(0), V(0), T(0), and the tip conditions `eq:free_BC`
  carry the tip loads.

Each model returns the right-hand side f and its Jacobian A = df/dstate, which the shooting integrates as
the variational equation Phi' = A Phi.
"""

from __future__ import annotations

import torch


class ReducedRod:
    n_state = 2

    def __init__(self, loads: dict[str, torch.Tensor], length: float, kappa0):
        self.q, self.tip, self.length, self.kappa0 = loads["q"], loads["tip"], length, kappa0

    def hanging_force(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Nx, Ny at positions s (M,): the external force on the part [s, S]."""
        rest = (self.length - s).clamp(min=0.0)
        return self.q[0] * rest + self.tip[0], self.q[1] * rest + self.tip[1]

    def coefficients(self, s: torch.Tensor):
        """What the right-hand side needs from s (M,): kappa0 (B, M) and the hanging force (M,), (M,)."""
        return (self.kappa0(s), *self.hanging_force(s))

    def rhs(self, coef, state: torch.Tensor, eta: torch.Tensor):
        """coef from `coefficients`, state (B, M, 2), eta (B, 1) -> f (B, M, 2), A (B, M, 2, 2)."""
        kappa0, nx, ny = coef
        theta, moment = state[..., 0], state[..., 1]
        sin, cos = torch.sin(theta), torch.cos(theta)
        shear = nx * sin - ny * cos
        tension = nx * cos + ny * sin
        f = torch.stack((eta * moment + kappa0, shear), dim=-1)
        zero = torch.zeros_like(theta)
        a = torch.stack((zero, eta.expand_as(theta), tension, zero), dim=-1)
        return f, a.unflatten(-1, (2, 2))

    def tip_residual(self, end: torch.Tensor):
        """Free-end conditions at s = S: M(S) = 0. end (B, 2) -> g (B, 1), dg/dstate (B, 1, 2)."""
        g = end[:, 1:2]
        grad = torch.zeros(end.shape[0], 1, 2, dtype=end.dtype, device=end.device)
        grad[:, 0, 1] = 1.0
        return g, grad

    def forces(self, s: torch.Tensor, theta: torch.Tensor, state: torch.Tensor):
        """V and T along the rod (B, N), from the closed form."""
        nx, ny = self.hanging_force(s)
        sin, cos = torch.sin(theta), torch.cos(theta)
        return nx * sin - ny * cos, nx * cos + ny * sin


class GeneralRod:
    n_state = 4

    def __init__(self, loads: dict[str, torch.Tensor], length: float, kappa0):
        self.q, self.tip, self.follower = loads["q"], loads["tip"], loads["follower"]
        self.length, self.kappa0 = length, kappa0

    def coefficients(self, s: torch.Tensor):
        """What the right-hand side needs from s (M,): kappa0 (B, M)."""
        return (self.kappa0(s),)

    def rhs(self, coef, state: torch.Tensor, eta: torch.Tensor):
        """coef from `coefficients`, state (B, M, 4), eta (B, 1) -> f (B, M, 4), A (B, M, 4, 4)."""
        (kappa0,) = coef
        theta, moment, shear, tension = state.unbind(-1)
        qx, qy = self.q[0], self.q[1]
        sin, cos = torch.sin(theta), torch.cos(theta)
        bend = eta * moment + kappa0
        f = torch.stack((bend, shear, -qx * sin + qy * cos + bend * tension,
                         -qx * cos - qy * sin - bend * shear), dim=-1)
        zero, one = torch.zeros_like(theta), torch.ones_like(theta)
        etab = eta.expand_as(theta)
        a = torch.stack((
            zero, etab, zero, zero,
            zero, zero, one, zero,
            -qx * cos - qy * sin, etab * tension, zero, bend,
            qx * sin - qy * cos, -etab * shear, -bend, zero,
        ), dim=-1)
        return f, a.unflatten(-1, (4, 4))

    def tip_residual(self, end: torch.Tensor):
        """`eq:free_BC` with tip loads: M = 0, V = -P.n, T = P.t + F. end (B, 4) -> g (B, 3), dg (B, 3, 4)."""
        theta = end[:, 0]
        sin, cos = torch.sin(theta), torch.cos(theta)
        px, py = self.tip[0], self.tip[1]
        v_tip = px * sin - py * cos
        t_tip = px * cos + py * sin + self.follower
        g = torch.stack((end[:, 1], end[:, 2] - v_tip, end[:, 3] - t_tip), dim=-1)
        grad = torch.zeros(end.shape[0], 3, 4, dtype=end.dtype, device=end.device)
        grad[:, 0, 1] = 1.0
        grad[:, 1, 2] = 1.0
        grad[:, 2, 3] = 1.0
        grad[:, 1, 0] = -(px * cos + py * sin)
        grad[:, 2, 0] = -(-px * sin + py * cos)
        return g, grad

    def forces(self, s: torch.Tensor, theta: torch.Tensor, state: torch.Tensor):
        return state[..., 2], state[..., 3]


def build_model(scene, loads: dict[str, torch.Tensor], kappa0):
    """The model with only the unknowns the scene's effects create."""
    cls = GeneralRod if scene.needs_general_shooting else ReducedRod
    return cls(loads, float(scene.length), kappa0)
