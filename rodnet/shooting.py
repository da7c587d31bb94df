"""Batched multiple shooting for the clamped-free rod, with damped Newton and load continuation.

Why multiple shooting: on soft rods the map from the clamp unknowns to the tip residual is violently steep
(docs/physics.md §4; it grows like exp(c sqrt(eta S^3))). Splitting [0, S] into K segments keeps each segment's
sensitivity Phi_k moderate. The unknowns are the start states Z_k of all segments; the equations are
continuity Y_k(end) = Z_{k+1}, the clamp angle and the free-end conditions. All segments of all B rods are
integrated in one batched `torchdiffeq.odeint` call per Newton evaluation, with the variational equation
Phi' = A Phi alongside, so the Newton matrix is exact.

Why continuation: a soft rod has several equilibria. The one a real rod hangs in is reached by switching
gravity on quasi-statically, so when a full-load Newton stalls, or would jump far from its starting shape,
the load factor lambda (eta_eff = lambda * eta) is stepped up from 0 along the branch that starts at the
natural shape.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field

import torch
from torchdiffeq import odeint, odeint_adjoint

from . import blocks as shooting_blocks
from . import rotations as so3
from .curvature import CallableCurvature, DarbouxCurvature, GridCurvature, is_spatial_rest
from .models import build_model, choose_model
from .scene import Scene

METHODS = ("rk4", "dopri5")
MODEL_CHOICES = ("auto", "planar", "spatial")
log = logging.getLogger("rodnet.shooting")
_LOGGED: set = set()  # the model choices already logged in this process (a design loop solves thousands of times)


@dataclass(frozen=True)
class SolverOptions:
    """Numerical settings of the forward solve."""

    method: str = "rk4"  # "rk4": one fixed step per grid interval; "dopri5": adaptive, rtol/atol below
    rtol: float = 1e-9  # dopri5 relative tolerance
    atol: float = 1e-11  # dopri5 absolute tolerance
    segments: int | None = None  # shooting segments K; None picks K from eta*S^3
    tol: float | None = None  # max-abs residual for `converged`; None: see `default_tol`
    max_newton: int = 30  # Newton iterations per load step
    max_turn: float = 1.0  # rad: a load step whose answer turns further from its predictor is refused
    min_load_step: float = 1e-4  # smallest load-factor step before a rod is declared not converged
    max_load_steps: int = 400  # cap on continuation steps
    model: str = "auto"  # "auto": what the scene and rest shape call for; "planar" or "spatial" forces one

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.model not in MODEL_CHOICES:
            raise ValueError(f"model must be one of {MODEL_CHOICES}, got {self.model!r}")
        if self.segments is not None and self.segments < 1:
            raise ValueError(f"segments must be >= 1, got {self.segments!r}")
        for name in ("rtol", "atol", "max_turn", "min_load_step"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")


@dataclass
class Solution:
    """Equilibria of B rods on N nodes. Profiles have shape (B, N); s has shape (N,).

    A spatial rod (docs/physics.md "Rods in space: the model") also has z (B, N), frame (B, N, 3, 3) (rows d1,
    d2, d3 at each node, as `Scene.clamp_frame`), m and n (B, N, 3) (moment and internal force in space); its
    theta is the angle of d3 in the x-y plane (unwrapped), M = m . d1, V = n . d2, T = n . d3, which are the
    planar fields when the rod stays in its plane, and kappa0 is u0 (B, N, 3). A planar rod has them None
    (z is z0 when the scene's origin has three components).
    """

    s: torch.Tensor
    theta: torch.Tensor
    M: torch.Tensor
    V: torch.Tensor
    T: torch.Tensor
    x: torch.Tensor
    y: torch.Tensor
    residual: torch.Tensor  # (B,) max-abs shooting residual
    iterations: torch.Tensor  # (B,) Newton iterations, continuation included
    converged: torch.Tensor  # (B,) bool
    load_steps: torch.Tensor  # (B,) accepted continuation steps (0: warm start held)
    kappa0: torch.Tensor  # (B, N) natural curvature on the nodes
    starts: torch.Tensor = field(repr=False)  # (B, K, d) segment start states, for warm starts
    newton_blocks: torch.Tensor = field(repr=False)  # (B, K, d, 2d) shooting Jacobian at the answer (rodnet/blocks.py)
    z: torch.Tensor | None = None
    frame: torch.Tensor | None = field(default=None, repr=False)
    m: torch.Tensor | None = field(default=None, repr=False)
    n: torch.Tensor | None = field(default=None, repr=False)

    @property
    def positions(self) -> torch.Tensor:
        """(B, N, 2) centre-line points of a planar rod, (B, N, 3) of a spatial one (or a planar one given z0)."""
        return torch.stack((self.x, self.y) if self.z is None else (self.x, self.y, self.z), dim=-1)

    @property
    def newton_matrix(self) -> torch.Tensor:
        """The shooting Jacobian at the answer as a dense (B, Kd, Kd) matrix (`newton_blocks` is what is kept)."""
        return shooting_blocks.dense(self.newton_blocks)

    @property
    def model(self) -> str:
        """"spatial" when the spatial model solved it, else "planar"."""
        return "planar" if self.frame is None else "spatial"

    def rows(self, idx) -> Solution:
        """The rods idx of a batched Solution (s is shared; absent fields stay absent)."""
        return Solution(**{k: (v if k == "s" or v is None else v[idx]) for k, v in vars(self).items()})


@dataclass
class _Evaluation:
    residual: torch.Tensor  # (B, K*d)
    blocks: torch.Tensor  # (B, K, d, 2d) the Newton matrix in block form (rodnet/blocks.py)
    out: torch.Tensor  # (m+1, B, K, D) odeint output


def default_tol(opts: SolverOptions, dtype: torch.dtype) -> float:
    """Residual tolerance for `converged`.

    Why dopri5 gets a looser one: its step sizes change with the unknowns, so the residual is only a
    smooth function of them down to about the integration tolerance; Newton cannot go below that.
    """
    base = 1e-10 if dtype == torch.float64 else 1e-6
    return max(base, 10 * opts.rtol) if opts.method == "dopri5" else base


def default_segments(eta_max: float, length: float, n_intervals: int, batch: int = 1, method: str = "rk4") -> int:
    """K from the rod's softness, the grid and the batch size.

    Conditioning needs segment sensitivity ~ exp(sqrt(eta S^3) / K) to stay O(e). Speed: a Newton evaluation
    runs the RK4 steps of one segment in series (Python overhead per step), then factors a dense matrix of
    dK rows per rod. Few rods are overhead-bound and want short segments (2 steps); many rods are
    compute-bound and want a smaller matrix (5 steps). Measured with benchmarks/bench_forward.py. dopri5 keeps
    5-step segments: its continuity residual only reaches ~rtol, and each segment seam adds that much.
    """
    softness = math.ceil(1.5 * math.sqrt(max(eta_max, 0.0) * length**3))
    steps = 5 if method != "rk4" else (2 if batch <= 4 else (3 if batch <= 64 else 5))
    speed = min(math.ceil(n_intervals / steps), 64)
    return min(max(4, softness, speed), n_intervals)


class Shooter:
    """Multiple shooting for a batch of rods sharing one grid, one model and one set of options."""

    def __init__(self, model, loads, length: float, n_nodes: int, opts: SolverOptions, dtype, device,
                 cache: bool = True):
        self.model, self.opts, self.length = model, opts, length
        self.d = model.n_state
        self.c, self.p = model.n_clamp, model.n_pos  # clamp conditions, position components
        self.width = self.d + self.d * self.d + self.p  # ODE state: model state, Phi, position increments
        self.n = n_nodes
        self.h = length / (n_nodes - 1)
        intervals = n_nodes - 1
        k = opts.segments or default_segments(float(loads["eta"].max()), length, intervals, loads["eta"].shape[0],
                                                opts.method)
        k = min(k, intervals)
        self.m = math.ceil(intervals / k)  # steps per segment
        self.k = math.ceil(intervals / self.m)
        self.pad = self.k * self.m - intervals  # extra steps the last segment runs past S
        kw = dict(dtype=dtype, device=device)
        self.tau = torch.arange(self.m + 1, **kw) * self.h
        self.seg_start = torch.arange(self.k, **kw) * (self.m * self.h)
        self.theta0, self.eta = loads["theta0"], loads["eta"]
        self.origin = loads["origin3"] if model.dim == "spatial" else loads["origin"]
        self.dtype, self.device = dtype, device
        self._cache = {} if cache else None
        self.use_odeint_adjoint = False  # integrate with torchdiffeq's adjoint (for gradient="odeint_adjoint")
        self.batch = loads["eta"].shape[0]
        self.tol = opts.tol if opts.tol is not None else default_tol(opts, dtype)

    def coefficients(self, tau: torch.Tensor, rods: torch.Tensor):
        """The model's s-dependent terms at local position tau in every segment, for rods (R,).

        Why a cache: kappa0 and the loads do not change between Newton evaluations, and fixed-step RK4
        visits the same 3m+1 local positions every time, so each is computed once per solve. Terms that
        differ per rod are (B, K); shared ones are (K,).
        """
        key = float(tau.detach())
        coef = None if self._cache is None else self._cache.get(key)
        if coef is None:
            coef = tuple(c.expand(self.batch, -1) if c.ndim == 2 else c
                         for c in self.model.coefficients(self.seg_start + tau))
            if self._cache is not None and len(self._cache) < 4 * self.m + 8:
                self._cache[key] = coef
        return tuple(c[rods] if c.ndim == 2 else c for c in coef)

    # -- one Newton evaluation -------------------------------------------------------------------
    def evaluate(self, z: torch.Tensor, eta: torch.Tensor, rods: torch.Tensor) -> _Evaluation:
        """Integrate all segments of rods (R,) from starts z (R, K, d) at eta (R,).

        Returns the residual and the exact Jacobian of the multiple-shooting equations.
        """
        b, k = z.shape[:2]
        d, c, model = self.d, self.c, self.model
        state0, ctx = model.start(z)
        eye = torch.eye(d, dtype=z.dtype, device=z.device).expand(b, k, d, d)
        y0 = torch.cat((state0, model.phi_start(eye).flatten(-2), z.new_zeros(b, k, self.p)), dim=-1)
        eta_col = eta[:, None]

        def func(tau, y):
            state = y[..., :d]
            f, a = model.rhs(self.coefficients(tau, rods), state, eta_col, ctx)
            phi = y[..., d:d + d * d].unflatten(-1, (d, d))
            return torch.cat((f, model.variational(state, a, phi).flatten(-2), model.position_rate(state, ctx)),
                             dim=-1)

        kw = dict(method="rk4") if self.opts.method == "rk4" else dict(
            method="dopri5", rtol=self.opts.rtol, atol=self.opts.atol)
        if self.use_odeint_adjoint:
            params = tuple(p for p in (getattr(self.model.kappa0, "values", None),) if p is not None)
            out = odeint_adjoint(_Field(func), y0, self.tau, adjoint_params=params, **kw)
        else:
            out = odeint(func, y0, self.tau, **kw)

        end = out[self.m, :, :-1]  # (R, K-1, D) ends of all but the last segment
        last = out[self.m - self.pad, :, -1]  # (R, D) the last segment at s = S
        g, dg = model.tip_residual(last[:, :d])
        clamp, dclamp = model.clamp(z, rods)
        cont, left, right, direct = model.continuity(end[..., :d], z, ctx)
        residual = torch.cat((cont, torch.cat((clamp, g), -1)[:, None]), 1)

        blocks = z.new_zeros(b, k, d, 2 * d)  # row k < K-1: [d cont / d z_k | d cont / d z_k+1]; last: clamp, tip
        phi_end = end[..., d:d + d * d].unflatten(-1, (d, d))
        blocks[:, :-1, :, :d] = phi_end if left is None else left @ phi_end
        if direct is not None:
            blocks[:, :-1, :, :d] += direct
        blocks[:, :-1, :, d:] = -torch.eye(d, dtype=z.dtype, device=z.device) if right is None else right
        blocks[:, -1, :c, :d] = dclamp
        blocks[:, -1, c:, d:] = dg @ last[:, d:d + d * d].unflatten(-1, (d, d))
        return _Evaluation(residual.flatten(1), blocks, out)

    # -- damped Newton ---------------------------------------------------------------------------
    def newton(self, z, eta, active, reference=None):
        """Damped Newton on the rods where `active` (B,) is true; only those rods are integrated.

        eta (B,) is the load each rod is solved at. Returns z, evaluation (rows of inactive rods are
        zero), converged (B,), iterations (B,). With a `reference` (B, K, d), an iterate whose angles leave
        it by more than `max_turn` is stopped as not converged: it is heading for another branch.
        """
        b, k = z.shape[:2]
        d = self.d
        z = z.clone()
        ev = _Evaluation(z.new_zeros(b, k * d), z.new_zeros(b, k, d, 2 * d),
                         z.new_zeros(self.m + 1, b, k, self.width))
        iters = torch.zeros(b, dtype=torch.long, device=z.device)
        failed = ~active
        rods = active.nonzero().squeeze(-1)
        if len(rods):
            _put(ev, rods, self.evaluate(z[rods], eta[rods], rods))
        for _ in range(self.opts.max_newton):
            rnorm = ev.residual.abs().amax(-1)
            done = (rnorm <= self.tol) & torch.isfinite(rnorm)
            rods = (~done & ~failed).nonzero().squeeze(-1)
            if not len(rods):
                break
            res = ev.residual[rods]
            step, ok = shooting_blocks.solve_newton(ev.blocks[rods], self.c, -res[..., None])
            step = step[..., 0]
            bad = ~ok | ~torch.isfinite(step).all(-1)
            failed[rods[bad]] = True
            rods, res, step = rods[~bad], res[~bad], step[~bad].view(-1, k, d)
            iters[rods] += 1
            merit = res.square().sum(-1)
            alpha = torch.ones(len(rods), dtype=z.dtype, device=z.device)
            for _ in range(12):
                if not len(rods):
                    break
                trial = self.model.advance(z[rods], alpha[:, None, None] * step)
                ev_t = self.evaluate(trial, eta[rods], rods)
                merit_t = ev_t.residual.square().sum(-1)
                ok = torch.isfinite(merit_t) & (merit_t <= (1 - 1e-4 * alpha) * merit)
                z[rods[ok]] = trial[ok]
                _put(ev, rods[ok], _take(ev_t, ok))
                keep = ~ok
                rods, step, merit, alpha = rods[keep], step[keep], merit[keep], alpha[keep] * 0.5
            failed[rods] = True  # no decrease along the Newton direction: stalled
            if reference is not None:
                turn = self.model.turn(z, reference)
                failed = failed | (active & (turn > self.opts.max_turn))
        rnorm = ev.residual.abs().amax(-1)
        converged = (rnorm <= self.tol) & torch.isfinite(rnorm) & ~failed
        return z, ev, converged, iters

    # -- continuation ----------------------------------------------------------------------------
    def continuation(self, z, rods: torch.Tensor):
        """Follow the branch from lambda = 0 (natural shape) to 1 for the rods where `rods` (B,) is true."""
        b = z.shape[0]
        zero = torch.zeros_like(self.eta)
        z, ev, conv, iters = self.newton(z, zero, rods)
        lam = torch.where(rods & conv, 0.0, 1.0).to(self.dtype)
        failed = rods & ~conv
        # First load step from linear theory: a straight cantilever's clamp-to-tip turn is eta S^3 / 6.
        step = (self.opts.max_turn / (self.eta * self.length**3 / 6).clamp(min=1e-12)).clamp(max=1.0)
        z_prev, lam_prev = z.clone(), lam.clone()
        n_steps = torch.zeros(b, dtype=torch.long, device=z.device)
        for _ in range(self.opts.max_load_steps):
            active = (lam < 1.0) & ~failed
            if not active.any():
                break
            target = torch.where(active, torch.clamp(lam + step, max=1.0), lam)
            gap = (lam - lam_prev).clamp(min=1e-300)
            slope = torch.where((lam > lam_prev)[:, None, None],
                                self.model.displacement(z, z_prev) / gap[:, None, None], 0.0)
            pred = torch.where(active[:, None, None], self.model.advance(z, slope * (target - lam)[:, None, None]), z)
            z_new, ev_new, ok, it = self.newton(pred, target * self.eta, active, reference=pred)
            iters += it
            ok = ok & active
            z_prev = torch.where(ok[:, None, None], z, z_prev)
            lam_prev = torch.where(ok, lam, lam_prev)
            z = torch.where(ok[:, None, None], z_new, z)
            ev = _merge(ok, ev_new, ev)
            lam = torch.where(ok, target, lam)
            n_steps += ok.long()
            grow = ok & (it <= 4)
            step = torch.where(grow, torch.clamp(step * 2, max=1.0), step)
            refused = active & ~ok
            step = torch.where(refused, step * 0.5, step)
            failed = failed | (refused & (step < self.opts.min_load_step))
        failed = failed | (rods & (lam < 1.0))
        if failed.any():  # report the residual of the full problem, not of a lighter load it did solve
            rods = failed.nonzero().squeeze(-1)
            _put(ev, rods, self.evaluate(z[rods], self.eta[rods], rods))
        return z, ev, ~failed, iters, n_steps

    def guess_starts(self, theta: torch.Tensor) -> torch.Tensor:
        """Segment start states of a guessed shape theta (B, N) on the grid: M, V, T from its statics.

        M(s) = int_s^S (Gamma(t) - Gamma(s)) x q dt + (Gamma(S) - Gamma(s)) x P, by trapezoids, with P the dead
        tip force plus a follower's along the guess's own tip tangent (the closed form along a given shape,
        docs/physics.md §2.2): a guess for Newton that starts it on the guessed shape's branch.
        """
        if self.model.dim == "spatial":
            raise ValueError("init as a shape guess theta (B, N) is planar; a spatial rod takes a Solution as init")
        q, h = self.model.q, self.h
        follower = getattr(self.model, "follower", None)
        tip = [self.model.tip[0] + (0.0 if follower is None else follower * torch.cos(theta[:, -1:])),
               self.model.tip[1] + (0.0 if follower is None else follower * torch.sin(theta[:, -1:]))]
        cum = lambda v: torch.cat((v.new_zeros(v.shape[0], 1), torch.cumulative_trapezoid(v, dx=h, dim=-1)), -1)  # noqa: E731
        x, y = cum(torch.cos(theta)), cum(torch.sin(theta))
        rest = self.length - torch.arange(self.n, dtype=self.dtype, device=self.device) * h
        tail = lambda v: v[:, -1:] - v  # noqa: E731  int_s^S of the integrand whose cumulative integral is v
        ix, iy = tail(cum(x)) - x * rest, tail(cum(y)) - y * rest  # int_s^S (x(t) - x(s)) dt, same for y
        dx, dy = x[:, -1:] - x, y[:, -1:] - y
        moment = ix * q[1] - iy * q[0] + dx * tip[1] - dy * tip[0]
        states = [theta, moment]
        if self.d == 4:
            nx, ny = q[0] * rest + tip[0], q[1] * rest + tip[1]
            states += [nx * torch.sin(theta) - ny * torch.cos(theta), nx * torch.cos(theta) + ny * torch.sin(theta)]
        z = torch.stack(states, -1)[:, :: self.m][:, : self.k]
        z[..., 0] = z[..., 0] - z[:, :1, 0] + self.theta0[:, None]
        return z

    # -- results ---------------------------------------------------------------------------------
    def natural_starts(self, kappa0, batch: int) -> torch.Tensor:
        """Segment start states of the unloaded rod: theta = theta0 + int kappa0, forces zero.

        Spatial: the frames chained over the segments, F_{k+1} = F_k exp(psi_k), where psi_k is the segment's
        rotation at eta = 0 (it does not depend on the frame it starts from), and m = 0.
        """
        if self.model.dim == "spatial":
            return self._natural_frames(batch)
        s = torch.arange(self.n, dtype=self.dtype, device=self.device) * self.h
        kap = kappa0(s).expand(batch, self.n)
        theta = self.theta0[:, None] + torch.cat(
            (kap.new_zeros(batch, 1), torch.cumulative_trapezoid(kap, dx=self.h, dim=-1)), -1)
        z = kap.new_zeros(batch, self.k, self.d)
        z[..., 0] = theta[:, :: self.m][:, : self.k]
        return z

    def _natural_frames(self, batch: int) -> torch.Tensor:
        z = self.model.initial(batch).expand(batch, self.k, -1).clone()
        rods = torch.arange(batch, device=self.device)
        ev = self.evaluate(z, torch.zeros(batch, dtype=self.dtype, device=self.device), rods)
        turns = so3.exp(ev.out[self.m, :, :, :3])  # (B, K, 3, 3)
        frames = [self.model.frames(z[:, 0])]
        for j in range(1, self.k):
            frames.append(frames[-1] @ turns[:, j - 1])
        z[..., :9] = torch.stack(frames, 1).flatten(-2)
        return z

    def node_states(self, ev: _Evaluation):
        """(B, N, d) states at the nodes and (B, N, P) positions, stitched from the segments."""
        out = ev.out
        b, p = out.shape[1], self.p
        body = out[: self.m].permute(1, 2, 0, 3).reshape(b, self.k * self.m, -1)
        full = torch.cat((body, out[self.m, :, -1:]), 1)[:, : self.n]
        seg_dx = out[self.m, :, :-1, -p:]  # (B, K-1, P) increments across whole segments
        offsets = torch.cat((seg_dx.new_zeros(b, 1, p), torch.cumsum(seg_dx, 1)), 1)  # (B, K, P)
        offsets = offsets.repeat_interleave(self.m, dim=1)
        offsets = torch.cat((offsets, offsets[:, -1:]), 1)[:, : self.n]
        pos = full[..., -p:] + offsets + self.origin
        return full[..., : self.d], pos

    def profiles(self, ev: _Evaluation):
        """(B, N, D) states at the nodes and (B, N) x, y, stitched from the segments."""
        states, pos = self.node_states(ev)
        return states, pos[..., 0], pos[..., 1]

    def node_frames(self, z: torch.Tensor, states: torch.Tensor) -> torch.Tensor:
        """Spatial: the frames (B, N, 3, 3) (columns d1, d2, d3) at the nodes, F_k exp(psi) on each node's segment."""
        seg = (torch.arange(self.n, device=z.device) // self.m).clamp(max=self.k - 1)
        return self.model.frames(z)[:, seg] @ so3.exp(states[..., :3])


class _Field(torch.nn.Module):
    """torchdiffeq's odeint_adjoint wants the vector field as a Module."""

    def __init__(self, fn):
        super().__init__()
        self.fn = fn

    def forward(self, t, y):
        return self.fn(t, y)


def _take(ev: _Evaluation, sel) -> _Evaluation:
    return _Evaluation(ev.residual[sel], ev.blocks[sel], ev.out[:, sel])


def _put(ev: _Evaluation, rods: torch.Tensor, sub: _Evaluation) -> None:
    """Write the rows `rods` of ev in place from the evaluation `sub` of those rods."""
    ev.residual[rods] = sub.residual
    ev.blocks[rods] = sub.blocks
    ev.out[:, rods] = sub.out


def _merge(mask, new: _Evaluation, old: _Evaluation) -> _Evaluation:
    return _Evaluation(
        torch.where(mask[:, None], new.residual, old.residual),
        torch.where(mask[:, None, None, None], new.blocks, old.blocks),
        torch.where(mask[None, :, None, None], new.out, old.out),
    )


def _as_curvature(kappa0, scene: Scene, n_nodes: int | None, dtype, device):
    """The curvature object, N, and whether the rest shape leaves the plane (kappa2 or tau non-zero)."""
    length = float(scene.length)
    if isinstance(kappa0, torch.Tensor):
        values = kappa0.to(device=device)
        if values.ndim == 1:
            values = values[None]
        if values.ndim == 3 and values.shape[-1] == 3:
            if n_nodes is not None and values.shape[1] != n_nodes:
                raise ValueError(f"the rest curvature has N={values.shape[1]} nodes but n_nodes={n_nodes}")
            if not torch.isfinite(values).all():
                raise ValueError("the rest curvature (kappa1, kappa2, tau) contains non-finite values (NaN or inf)")
            return DarbouxCurvature(values, length), values.shape[1], is_spatial_rest(values)
        if values.ndim != 2:
            raise ValueError(f"kappa0 must have shape (B, N) or (N,), or (B, N, 3) for (kappa1, kappa2, tau), got "
                             f"{tuple(kappa0.shape)}")
        if n_nodes is not None and values.shape[1] != n_nodes:
            raise ValueError(f"kappa0 has N={values.shape[1]} nodes but n_nodes={n_nodes}")
        return GridCurvature(values, length), values.shape[1], False
    if callable(kappa0):
        n = 101 if n_nodes is None else n_nodes
        if n < 2:
            raise ValueError(f"n_nodes must be >= 2, got {n}")
        nodes = torch.linspace(0.0, length, n, dtype=dtype, device=device)
        with torch.no_grad():
            sample = torch.as_tensor(kappa0(nodes))
        if sample.ndim in (2, 3) and sample.shape[-2:] == (n, 3) and n != 3:
            curv = DarbouxCurvature(kappa0, length, nodes)
            return curv, n, is_spatial_rest(curv(nodes))
        return CallableCurvature(kappa0, length, nodes), n, False
    raise ValueError(f"kappa0 must be a tensor of shape (B, N) or a callable of s, got {type(kappa0).__name__}")


def _planar_part(curvature, length: float, nodes: torch.Tensor):
    """The kappa1 component of an in-plane rest Darboux vector, as the planar models' curvature."""
    if not isinstance(curvature, DarbouxCurvature):
        return curvature
    if curvature.values is not None:
        return GridCurvature(curvature.values[..., 0], length)
    return CallableCurvature(lambda s: curvature(s)[..., 0], length, nodes)


DTYPES = (torch.float64, torch.float32)
MAX_TURN_PER_STEP = 2.0  # rad: the most kappa0 may turn over one RK4 grid interval (see `check_resolution`)


def _check_dtype(dtype: torch.dtype, what: str) -> None:
    if dtype not in DTYPES:
        raise ValueError(f"{what} is {dtype}; the solver works in torch.float64 or torch.float32 (its Newton "
                         f"steps factor matrices, which {dtype} does not support accurately or at all): convert "
                         f"with .double() or .float()")


def _check_device(device) -> torch.device:
    """torch.device(device), or a ValueError naming it when it is malformed or not available here."""
    try:
        device = torch.device(device)
    except (RuntimeError, TypeError) as err:
        raise ValueError(f"device {device!r} is not a torch device ({err})") from None
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if (device.index or 0) >= count:
            raise ValueError(f"device {str(device)!r} is not available: torch sees {count} CUDA device(s)"
                             + ("" if torch.backends.cuda.is_built() else " (this torch build has no CUDA)"))
    elif device.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"device {str(device)!r} is not available: torch.backends.mps.is_available() is False")
    return device


def check_resolution(kappa_max: float, length: float, n_nodes: int, method: str) -> str | None:
    """A warning when the RK4 grid is too coarse for the natural curvature, else None.

    Why h * max|kappa0| <= 2 rad: against N = 8001 (constant kappa0 = 10 ... 1000 on S = 1, eta = 10) the
    node positions are off by about 5e-4 x (h kappa0)^4 of the smallest radius 1 / max|kappa0|: 5e-4 of it at
    1 rad per interval, about 1 % at 2 rad, 3 % at 3 rad, and the whole coil at kappa0 = 1e3 on N = 101
    (10 rad: an error of 2e-3 on a radius of 1e-3), although Newton converges there. dopri5 adapts its own
    steps, and is not checked.
    """
    turn = kappa_max * length / (n_nodes - 1)
    if method != "rk4" or not turn > MAX_TURN_PER_STEP:
        return None
    need = math.ceil(kappa_max * length / MAX_TURN_PER_STEP * (1 - 1e-9)) + 1
    return (f"the grid is too coarse for kappa0: max|kappa0| = {kappa_max:.4g} turns h*max|kappa0| = {turn:.3g} "
            f"rad per interval on N = {n_nodes} nodes over S = {length:g} (RK4 resolves up to "
            f"{MAX_TURN_PER_STEP:g} rad), so the shape may be wrong even where the solve converges: use "
            f"n_nodes >= {need}")


def prepare(kappa0, scene: Scene, options: SolverOptions | None = None, n_nodes: int | None = None,
            dtype: torch.dtype | None = None, device=None, cache: bool = True):
    """Validate the inputs and build (model, loads, shooter) for them."""
    opts = options or SolverOptions()
    if dtype is not None:
        _check_dtype(dtype, "dtype")
    if device is not None:
        device = _check_device(device)
    if isinstance(kappa0, torch.Tensor):
        if kappa0.is_floating_point():
            _check_dtype(kappa0.dtype, "kappa0's dtype")
        dtype = kappa0.dtype if kappa0.is_floating_point() else (dtype or torch.float64)
        device = kappa0.device if device is None else device
        kappa0 = kappa0.to(dtype)
    dtype = dtype or torch.float64
    device = device if device is not None else torch.device("cpu")
    curvature, n, spatial_rest = _as_curvature(kappa0, scene, n_nodes, dtype, device)
    b = max(curvature.batch_size, scene.batch_size)
    if scene.batch_size not in (1, b) or curvature.batch_size not in (1, b):
        raise ValueError(f"batch sizes disagree: kappa0 has {curvature.batch_size}, scene has {scene.batch_size}")
    choice = choose_model(scene, spatial_rest, opts.model)
    if choice not in _LOGGED:
        _LOGGED.add(choice)
        log.info("rod model: %s (solver model %r, scene model %r)", choice, opts.model, scene.model)
    if choice == "spatial" and not isinstance(curvature, DarbouxCurvature):
        curvature = DarbouxCurvature(curvature, float(scene.length))
    elif choice == "planar":
        curvature = _planar_part(curvature, float(scene.length),
                                 torch.linspace(0.0, float(scene.length), n, dtype=dtype, device=device))
    loads = scene.load_tensors(b, dtype, device)
    model = build_model(scene, loads, curvature, choice)
    shooter = Shooter(model, loads, float(scene.length), n, opts, dtype, device, cache=cache)
    return model, loads, shooter


def solve(
    kappa0,
    scene: Scene,
    n_nodes: int | None = None,
    options: SolverOptions | None = None,
    init: Solution | torch.Tensor | None = None,
    dtype: torch.dtype | None = None,
    device=None,
) -> Solution:
    """Equilibria of a batch of clamped-free rods.

    Args:
        kappa0: natural curvature, a tensor (B, N) (or (N,)) on N uniform nodes over [0, S], or a callable
            (an `nn.Module` included) mapping s of shape (M,) to (M,) or (B, M).
        scene: the rod and its effects; a batched eta or theta0 of shape (B,) gives each rod its own.
        n_nodes: grid size N when kappa0 is a callable (default 101).
        options: `SolverOptions`.
        init: a previous `Solution` on the same grid to warm-start Newton from (design loops), or a guessed
            shape theta (B, N) on the grid (its M, V, T from statics); a spatial rod's guess is (B, N, 12), the
            frames (columns d1, d2, d3, flattened row by row, as `SpatialRod` holds them) and the moments m at
            the nodes (`rodnet.direct_space.direct_u0_space` gives both for a shape). Newton then seeks the
            equilibrium near it, which need not be the one loading from eta = 0 reaches. Rods where it fails are
            solved again by continuation from the natural shape.
        dtype, device: for callables; a tensor kappa0 brings its own.

    Returns:
        `Solution`; check `converged`: a rod whose equilibrium was not found has converged=False and its
        last residual, never a silent answer.

    Raises ValueError for a dtype other than float64 / float32 or a device torch does not have. Warns
    (UserWarning) when kappa0 turns by more than 1 rad per RK4 grid interval, naming the N that resolves it
    (`check_resolution`); warm starts from a `Solution` are not checked again.
    """
    model, loads, shooter = prepare(kappa0, scene, options, n_nodes, dtype, device)
    curvature, b, n = model.kappa0, loads["eta"].shape[0], shooter.n
    if not isinstance(init, Solution):  # a warm start continues a loop of solves whose first one was checked
        with torch.no_grad():
            values = getattr(curvature, "values", None)
            if values is None:
                values = curvature(torch.arange(n, dtype=shooter.dtype, device=shooter.device) * shooter.h)
            kmax = values.norm(dim=-1) if model.dim == "spatial" else values.abs()
            warning = check_resolution(float(kmax.max()), float(scene.length), n, shooter.opts.method)
        if warning:
            warnings.warn(warning, UserWarning, stacklevel=2)
    dtype, device = shooter.dtype, shooter.device
    with torch.no_grad():
        natural = shooter.natural_starts(curvature, b)
        iters = torch.zeros(b, dtype=torch.long, device=device)
        steps = torch.zeros(b, dtype=torch.long, device=device)
        start = None
        if isinstance(init, torch.Tensor) and model.dim == "spatial":
            if init.shape[-2:] != (n, 12) or not torch.isfinite(init).all():
                raise ValueError(f"init as a spatial shape guess must be finite frames and moments of shape "
                                 f"(B, N={n}, 12), got {tuple(init.shape)}")
            start = init.to(natural).expand(b, n, 12)[:, ::shooter.m][:, :shooter.k].clone()
        elif isinstance(init, torch.Tensor):
            if init.shape[-1] != n or not torch.isfinite(init).all():
                raise ValueError(f"init as a shape guess must be finite theta of shape (B, N={n}), got "
                                 f"{tuple(init.shape)}")
            start = shooter.guess_starts(init.to(natural).expand(b, n))
        elif init is not None and init.starts.shape == natural.shape:
            start = init.starts.to(natural)
        elif init is not None and model.dim == "planar" and init.theta.shape[-1] == n and init.theta.shape[0] in (1, b):
            # other segments (another batch size or eta): restart Newton from the previous shape itself
            start = shooter.guess_starts(init.theta.to(natural).expand(b, n))
        if start is not None:
            everyone = torch.ones(b, dtype=torch.bool, device=device)
            z, ev, conv, iters = shooter.newton(start, shooter.eta, everyone)
            retry = ~conv
        else:
            z, ev, conv = natural, None, torch.zeros(b, dtype=torch.bool, device=device)
            retry = ~conv
        if retry.any():
            z_c, ev_c, conv_c, it_c, steps = shooter.continuation(natural, retry)
            iters += it_c
            z = torch.where(retry[:, None, None], z_c, z)
            ev = ev_c if ev is None else _merge(retry, ev_c, ev)
            conv = torch.where(retry, conv_c, conv)
        s = torch.arange(n, dtype=dtype, device=device) * shooter.h
        residual = ev.residual.abs().amax(-1)
        common = dict(s=s, residual=residual, iterations=iters, converged=conv & torch.isfinite(residual),
                      load_steps=steps, starts=z, newton_blocks=ev.blocks)
        if model.dim == "spatial":
            return _spatial_solution(shooter, scene, ev, z, common, curvature(s).expand(b, n, 3))
        states, x, y = shooter.profiles(ev)
        theta = states[..., 0]
        shear, tension = model.forces(s, theta, states)
        kap_nodes = curvature(s).expand(b, n)
        z0 = None if len(scene.origin) == 2 else torch.full_like(x, float(scene.origin[2]))
    return Solution(theta=theta, M=states[..., 1], V=shear, T=tension, x=x, y=y, kappa0=kap_nodes, z=z0, **common)


def _spatial_solution(shooter: Shooter, scene: Scene, ev: _Evaluation, z: torch.Tensor, common: dict,
                      u0: torch.Tensor) -> Solution:
    """The Solution of spatial rods: positions (B, N, 3), frames, m, n, and the planar fields read off them."""
    states, pos = shooter.node_states(ev)
    frames = shooter.node_frames(z, states)  # columns d1, d2, d3
    d1, d2, d3 = frames.unbind(-1)
    m = states[..., 3:]
    n_force = shooter.model.hanging_force(common["s"]).expand_as(m)
    # theta: the in-plane angle of d3, unwrapped along s and started at the scene's theta0 (mod 2 pi)
    raw = torch.atan2(d3[..., 1], d3[..., 0])
    step = torch.remainder(raw.diff(dim=-1) + math.pi, 2 * math.pi) - math.pi
    theta = torch.cat((raw[:, :1], raw[:, :1] + torch.cumsum(step, -1)), -1)
    theta = theta + 2 * math.pi * torch.round((shooter.theta0[:, None] - theta[:, :1]) / (2 * math.pi))
    return Solution(theta=theta, M=(m * d1).sum(-1), V=(n_force * d2).sum(-1), T=(n_force * d3).sum(-1),
                    x=pos[..., 0], y=pos[..., 1], z=pos[..., 2], kappa0=u0, frame=frames.transpose(-1, -2),
                    m=m, n=n_force, **common)
