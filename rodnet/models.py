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

- `SpatialRod` (a rod in space under dead loads, docs/physics.md "Rods in space: the model"): the internal
  force n(s) = F_tip + (S - s) q is closed form, so each segment carries its frame as a rotation update psi on
  the segment's start frame and the moment m; the unknowns at the clamp are m(0) alone.

Each model returns the right-hand side f and its Jacobian A = df/dstate, which the shooting integrates as
the variational equation Phi' = A Phi. It also gives the shooting its clamp conditions, its continuity
conditions between segments, the position increments it integrates, and how a Newton step moves its segment
starts (`Shooter` in rodnet/shooting.py calls these and nothing planar or spatial of its own).
"""

from __future__ import annotations

import torch

from . import rotations as so3


class _PlanarShooting:
    """The planar models' part of the shooting: the start states are the unknowns themselves."""

    n_clamp = 1  # theta(0) = theta0
    n_pos = 2  # x' = cos theta, y' = sin theta
    dim = "planar"

    @property
    def n_coord(self) -> int:
        return self.n_state

    def start(self, z: torch.Tensor):
        """ODE start states (R, K, d) and the per-segment data the right-hand side needs (none here)."""
        return z, None

    def position_rate(self, state: torch.Tensor, ctx) -> torch.Tensor:
        """(..., 2) = (cos theta, sin theta)."""
        theta = state[..., 0]
        return torch.cat((torch.cos(theta)[..., None], torch.sin(theta)[..., None]), -1)

    def continuity(self, end: torch.Tensor, z: torch.Tensor, ctx):
        """Residual Y_k(end) - Z_{k+1} (R, K-1, d); None, None, None: d/dY is I, d/dZ_{k+1} is -I and Z_k enters
        through Y_k alone."""
        return end - z[:, 1:], None, None, None

    def phi_start(self, eye: torch.Tensor) -> torch.Tensor:
        """Phi at a segment's start: the start state is the unknown itself."""
        return eye

    def variational(self, state: torch.Tensor, a: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
        """Phi' = A Phi."""
        return a @ phi

    def clamp(self, z: torch.Tensor, rods: torch.Tensor):
        """theta(0) - theta0 (R, 1) and its gradient (R, 1, d) in the first segment's start state."""
        grad = z.new_zeros(z.shape[0], 1, self.n_state)
        grad[:, 0, 0] = 1.0
        return (z[:, 0, 0] - self.theta0[rods])[:, None], grad

    def advance(self, z: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        return z + step

    def displacement(self, z: torch.Tensor, z_from: torch.Tensor) -> torch.Tensor:
        return z - z_from

    def turn(self, z: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        """(R,) the largest angle between z's segment starts and the reference's."""
        return (z[..., 0] - reference[..., 0]).abs().amax(-1)


class ReducedRod(_PlanarShooting):
    n_state = 2

    def __init__(self, loads: dict[str, torch.Tensor], length: float, kappa0):
        self.q, self.tip, self.length, self.kappa0 = loads["q"], loads["tip"], length, kappa0
        self.theta0 = loads["theta0"]

    def hanging_force(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Nx, Ny at positions s (M,): the external force on the part [s, S]."""
        rest = (self.length - s).clamp(min=0.0)
        return self.q[0] * rest + self.tip[0], self.q[1] * rest + self.tip[1]

    def coefficients(self, s: torch.Tensor):
        """What the right-hand side needs from s (M,): kappa0 (B, M) and the hanging force (M,), (M,)."""
        return (self.kappa0(s), *self.hanging_force(s))

    def rhs(self, coef, state: torch.Tensor, eta: torch.Tensor, ctx=None):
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


class GeneralRod(_PlanarShooting):
    n_state = 4

    def __init__(self, loads: dict[str, torch.Tensor], length: float, kappa0):
        self.q, self.tip, self.follower = loads["q"], loads["tip"], loads["follower"]
        self.length, self.kappa0 = length, kappa0
        self.theta0 = loads["theta0"]

    def coefficients(self, s: torch.Tensor):
        """What the right-hand side needs from s (M,): kappa0 (B, M)."""
        return (self.kappa0(s),)

    def rhs(self, coef, state: torch.Tensor, eta: torch.Tensor, ctx=None):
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


class SpatialRod:
    """A spatial Kirchhoff rod under dead loads (docs/physics.md "Rods in space: the model").

    Unknowns of segment k, z_k (12,): its start frame F_k (3, 3; columns d1, d2, d3) flattened, and the moment
    m_k (3,) in space. Along the segment the state is y = (psi, m) (6,), with the frame F_k exp([psi]x):

        psi' = J_r(psi)^-1 u,   u = u0 + eta (m . d1, m . d2 / b2, m . d3 / c),   m' = -d3 x n,

    psi(0) = 0 and n(s) = F_tip + (S - s) q in closed form. Why a rotation update on each segment's own start
    frame: psi stays small over a segment (no singularity, no drift off the rotations: F_k exp(psi) is a
    rotation whatever psi is), and in the plane psi = (alpha, 0, 0) with psi' = u1 exactly, the planar model's
    theta' = eta M + kappa0. A Newton step delta (6,) moves a start to F_k exp([delta_psi]x), m_k + delta_m.
    """

    n_state = 6
    n_coord = 12
    n_clamp = 3  # the clamp frame
    n_pos = 3  # r' = d3
    dim = "spatial"

    def __init__(self, loads: dict[str, torch.Tensor], length: float, kappa0):
        self.q, self.tip, self.length, self.kappa0 = loads["q3"], loads["tip3"], length, kappa0
        self.clamp_frame = loads["frame"].transpose(-1, -2)  # (B, 3, 3): columns d1, d2, d3
        one = torch.ones((), dtype=self.q.dtype, device=self.q.device)
        self.stiffness = torch.stack((one, loads["b2"], loads["twist_ratio"]))  # (1, b2, c)
        self.theta0 = loads["theta0"]

    def hanging_force(self, s: torch.Tensor) -> torch.Tensor:
        """n(s) (M, 3): the external force on the part [s, S]."""
        rest = (self.length - s).clamp(min=0.0)
        return self.q * rest[:, None] + self.tip

    def coefficients(self, s: torch.Tensor):
        """u0 components (B or 1, M) each and the hanging force components (M,) each, at positions s (M,)."""
        u0 = self.kappa0(s)
        return (*u0.unbind(-1), *self.hanging_force(s).unbind(-1))

    def rhs(self, coef, state: torch.Tensor, eta: torch.Tensor, ctx=None):
        """coef from `coefficients`, state (R, K, 6), eta (R, 1), ctx the frames (R, K, 3, 3) -> f (R, K, 6),
        A (R, K, 6, 6).

        With R = F exp(psi), w = R^T m and u = u0 + eta K^-1 w (K = diag(1, b2, c)), using
        dR = R [J_r d psi]x: dw = [w]x J_r d psi + R^T dm and d d3 = -R [e3]x J_r d psi, so
        A_psi,psi = J_r^-1 eta K^-1 [w]x J_r + d(J_r^-1 u)/d psi, A_psi,m = J_r^-1 eta K^-1 R^T,
        A_m,psi = -[n]x R [e3]x J_r, A_m,m = 0 (checked by finite differences in tests/test_spatial.py).
        """
        u1, u2, u3, nx, ny, nz = coef
        psi, m = state[..., :3], state[..., 3:]
        k_psi, expo, jr, jri, dd, ee = so3.kinematics(psi)
        rot = ctx @ expo
        d1, d2, d3 = rot.unbind(-1)
        w = torch.stack(((d1 * m).sum(-1), (d2 * m).sum(-1), (d3 * m).sum(-1)), -1)  # R^T m
        k = self.stiffness
        u = torch.stack((u1 + eta * w[..., 0] / k[0], u2 + eta * w[..., 1] / k[1], u3 + eta * w[..., 2] / k[2]), -1)
        n = torch.stack(torch.broadcast_tensors(nx, ny, nz), -1)
        # J_r^-1 u written with cross products: exact (psi' = u) when u is parallel to psi, i.e. in the plane
        pu = so3.cross(psi, u)
        ppu = so3.cross(psi, pu)
        f = torch.cat((u + 0.5 * pu + dd[..., None] * ppu, so3.cross(n, d3)), -1)
        outer = lambda x, y: x[..., :, None] * y[..., None, :]  # noqa: E731
        dot = (psi * u).sum(-1)[..., None, None]
        eye = torch.eye(3, dtype=state.dtype, device=state.device)
        grad_u = (-0.5 * so3.hat(u) + ee[..., None, None] * outer(ppu, psi)
                  + dd[..., None, None] * (dot * eye + outer(psi, u) - 2 * outer(u, psi)))
        scale = (eta[..., None] / k)[..., :, None]  # (R, K or 1, 3, 1): eta K^-1 on rows
        # f's derivative in a turn eps of the frame on the body side, R -> R exp(eps): p_top (psi rows), p_bot (m rows);
        # -[n]x R [e3]x = -[n]x (d2, -d1, 0) column by column
        p_top = jri @ (scale * so3.hat(w))
        p_bot = torch.stack((so3.cross(d2, n), so3.cross(n, d1), torch.zeros_like(d1)), -1)
        a_pp = p_top @ jr + grad_u
        a_pm = jri @ (scale * rot.transpose(-1, -2))
        a_mp = p_bot @ jr
        a = torch.cat((torch.cat((a_pp, a_pm), -1), torch.cat((a_mp, torch.zeros_like(a_mp)), -1)), -2)
        self._rate = (state, d3)
        # a turn delta of the segment's start frame, F -> F exp(delta), turns R by exp(psi)^T delta on the body side
        self._forcing = (state, torch.cat((p_top, p_bot), -2) @ expo.transpose(-1, -2))
        return f, a

    def phi_start(self, eye: torch.Tensor) -> torch.Tensor:
        """Phi at a segment's start for the unknowns (delta psi, delta m): psi(0) stays 0 (a step turns the frame F_k
        instead), m(0) moves with delta m.

        Why: a step moves F_k to F_k exp(delta), and RK4 is not invariant under moving that turn into psi(0), so the
        Newton matrix is the exact derivative of the discrete map only in the chart the step uses.
        """
        out = eye.clone()
        out[..., :3, :3] = 0.0
        return out

    def variational(self, state: torch.Tensor, a: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
        """Phi' = A Phi + (df/d delta, 0): the start frame's turn delta is a parameter of the segment's ODE."""
        out = a @ phi
        forcing = self._forcing[1] if self._forcing[0] is state else None
        if forcing is None:
            raise RuntimeError("SpatialRod.variational must follow rhs on the same state")
        return torch.cat((out[..., :3] + forcing, out[..., 3:]), -1)

    def frames(self, z: torch.Tensor) -> torch.Tensor:
        """The segment start frames (R, K, 3, 3) of unknowns z (R, K, 12)."""
        return z[..., :9].unflatten(-1, (3, 3))

    def start(self, z: torch.Tensor):
        return torch.cat((torch.zeros_like(z[..., 9:]), z[..., 9:]), -1), self.frames(z)

    def position_rate(self, state: torch.Tensor, ctx) -> torch.Tensor:
        """d3 (..., 3); the one `rhs` just computed for this very state is reused."""
        last = getattr(self, "_rate", None)
        if last is not None and last[0] is state:
            return last[1]
        return (ctx @ so3.exp(state[..., :3]))[..., :, 2]

    def continuity(self, end: torch.Tensor, z: torch.Tensor, ctx):
        """Frame and moment continuity between segments.

        rho = log(F_{k+1}^T F_k exp(psi_end)) and m_end - m_{k+1} (R, K-1, 6); d/dY_end (R, K-1, 6, 6),
        d/dZ_{k+1} (R, K-1, 6, 6) (Z_{k+1} moved by F exp(delta), so d rho = -J_l(rho)^-1 delta) and the direct
        d/dZ_k (R, K-1, 6, 6) through F_k in rel (beside the one through Y_end).
        """
        frames = self.frames(z)
        psi = end[..., :3]
        rel = frames[:, 1:].transpose(-1, -2) @ frames[:, :-1] @ so3.exp(psi)
        rho = so3.log(rel)
        res = torch.cat((rho, end[..., 3:] - z[:, 1:, 9:]), -1)
        eye = torch.eye(3, dtype=z.dtype, device=z.device).expand(*rho.shape[:-1], 3, 3)
        zero = torch.zeros_like(eye)
        jri = so3.right_jacobian_inv(rho)
        left = torch.cat((torch.cat((jri @ so3.right_jacobian(psi), zero), -1), torch.cat((zero, eye), -1)), -2)
        right = -torch.cat((torch.cat((so3.right_jacobian_inv(-rho), zero), -1), torch.cat((zero, eye), -1)), -2)
        # F_k itself enters rel: F_k exp(delta) exp(psi) = F_k exp(psi) exp(exp(psi)^T delta)
        direct = torch.cat((torch.cat((jri @ so3.exp(psi).transpose(-1, -2), zero), -1),
                            torch.cat((zero, zero), -1)), -2)
        return res, left, right, direct

    def clamp(self, z: torch.Tensor, rods: torch.Tensor):
        """log(F_clamp^T F_0) (R, 3) and its gradient (R, 3, 6)."""
        rho = so3.log(self.clamp_frame[rods].transpose(-1, -2) @ self.frames(z[:, 0]))
        grad = z.new_zeros(z.shape[0], 3, 6)
        grad[..., :3] = so3.right_jacobian_inv(rho)
        return rho, grad

    def tip_residual(self, end: torch.Tensor):
        """m(S) = 0: g (R, 3), dg/dstate (R, 3, 6)."""
        grad = end.new_zeros(end.shape[0], 3, 6)
        grad[:, :, 3:] = torch.eye(3, dtype=end.dtype, device=end.device)
        return end[:, 3:], grad

    def advance(self, z: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        frames = self.frames(z) @ so3.exp(step[..., :3])
        return torch.cat((frames.flatten(-2), z[..., 9:] + step[..., 3:]), -1)

    def displacement(self, z: torch.Tensor, z_from: torch.Tensor) -> torch.Tensor:
        rho = so3.log(self.frames(z_from).transpose(-1, -2) @ self.frames(z))
        return torch.cat((rho, z[..., 9:] - z_from[..., 9:]), -1)

    def turn(self, z: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        return so3.angle(self.frames(reference).transpose(-1, -2) @ self.frames(z)).amax(-1)

    def initial(self, batch: int) -> torch.Tensor:
        """Unknowns (B, K=1, 12) at the clamp frame with zero moment (expanded over segments by the caller)."""
        frame = self.clamp_frame.expand(batch, 3, 3)
        return torch.cat((frame.flatten(-2), frame.new_zeros(batch, 3)), -1)[:, None]


def choose_model(scene, spatial_rest: bool, requested: str = "auto") -> str:
    """"planar" or "spatial": what the scene and the rest shape call for, or what `requested` forces.

    spatial_rest: the natural curvature has kappa2 or tau somewhere non-zero. A planar request on a scene that
    leaves the plane is refused (the planar model would give a wrong answer, not an approximate one).
    """
    need = "spatial" if spatial_rest or scene.model == "spatial" else "planar"
    if requested == "auto":
        return need
    if requested == "planar" and need == "spatial":
        raise ValueError("solver model 'planar' was asked for, but the scene leaves the x-y plane (its gravity, tip "
                         "force, clamp_frame or a kappa2/tau rest curvature): use model 'auto' or 'spatial'")
    if requested == "spatial" and scene.needs_general_shooting:
        raise ValueError("solver model 'spatial' does not take a follower tip force (supported in the plane only)")
    return requested


def build_model(scene, loads: dict[str, torch.Tensor], kappa0, model: str = "planar"):
    """The model with only the unknowns the scene's effects create; model "spatial" gives `SpatialRod`."""
    if model == "spatial":
        return SpatialRod(loads, float(scene.length), kappa0)
    cls = GeneralRod if scene.needs_general_shooting else ReducedRod
    return cls(loads, float(scene.length), kappa0)
