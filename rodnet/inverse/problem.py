"""The design problem for B rods at once: residuals, loss, gradient and Jacobian (docs/design.md §2).

Every rod is solved in its own unit frame: lengths divided by its rod length S, so that s in [0, 1], points
p / S, kappa0 S and eta S^3 (docs/physics.md §1: eta S^3 is the one material group). Rods of different
lengths then share one grid, one surrogate basis and one batched solve; e, the paper's metric, is already a
distance over S and reads the same in both frames.

Padding: rods may have different point counts; they are padded to the largest n with weight 0.
"""

from __future__ import annotations

import warnings
from contextlib import contextmanager
from dataclasses import dataclass, fields, replace

import torch
from torch import nn

from .. import curve_space
from .. import rotations as so3
from ..curve import hermite_curve
from ..gradients import deformed_curve, project_feet
from ..scene import Scene
from ..shooting import Solution, SolverOptions, solve
from ..spatial_derivatives import spatial_positions, spatial_tangents
from ..tangent import curve_tangents


@contextmanager
def quiet_grid():
    """Trial designs may be too sharp for the grid; only the returned design is checked (and warned about)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="the grid is too coarse")
        yield


def solve_rows(idx: torch.Tensor, q: int) -> torch.Tensor:
    """The solve rows of designs idx when each design has q solves (design-major)."""
    if q == 1:
        return idx
    return (idx[:, None] * q + torch.arange(q, device=idx.device)).flatten()


def take(sol: Solution, idx: torch.Tensor) -> Solution:
    """The rods idx of a batched Solution (s is shared)."""
    return sol.rows(idx)


def put(sol: Solution, idx: torch.Tensor, sub: Solution, rows: torch.Tensor | None = None) -> None:
    """Rods idx of sol replaced, in place, by sub's rods (its rows `rows`, default all of them)."""
    for f in fields(sol):
        if f.name != "s" and getattr(sol, f.name) is not None:
            new = getattr(sub, f.name) if rows is None else getattr(sub, f.name)[rows]
            getattr(sol, f.name)[idx] = new.to(getattr(sol, f.name).dtype)


SPACE_CHUNK = 32  # designs a spatial Jacobian pass takes at once (`Problem._space_jacobian`)


@dataclass
class State:
    """The scored design of rods idx (b,): one row per rod. ok: converged forward solve and finite loss."""

    idx: torch.Tensor
    kappa: torch.Tensor  # (b, N) unit frame; in space u0 (b, N, 3)
    solution: Solution
    stations: torch.Tensor  # (b, n) where the points sit
    curve: torch.Tensor  # (b, n, d) the rod there (d = 2 in the plane, 3 in space)
    residual: torch.Tensor  # (b, n, d) curve - points (0 on padding)
    rss: torch.Tensor  # (b,) sum_i w_i |r_i|^2
    loss: torch.Tensor  # (b,) rss / n
    e: torch.Tensor  # (b,) mean_i |r_i| (unit frame = e of the physical frame)
    ok: torch.Tensor  # (b,) bool
    grad: torch.Tensor | None = None  # (b, P) d loss / d phi (first-order optimisers)
    kgrad: torch.Tensor | None = None  # (b, N c) d loss / d (kappa0 S) at the nodes (Adam in function space)
    q: int = 1  # solves per design (robust design: one per eta quadrature point; solution rows b * q + k)

    def rows(self, sel: torch.Tensor, solution: bool = True) -> State:
        """The rows sel (positions in this state, not rod numbers); solution False: without their solves
        (None), for the stop rules, which read the scores alone (a solve's shooting matrix is most of a row)."""
        vals = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "q"}
        out = {k: (None if v is None or (k == "solution" and not solution) else
                   take(v, solve_rows(sel, self.q)) if isinstance(v, Solution) else v[sel])
               for k, v in vals.items()}
        return State(**out, q=self.q)

    def accepted(self, sel: torch.Tensor) -> State:
        """The rows sel of a fresh score whose other rows are dropped: the state itself when sel is all of
        them (no copy of the solves), else `rows`."""
        return self if sel.numel() == self.idx.numel() else self.rows(sel)


class Store:
    """One State row per rod for all B rods (the current or the best design), updated rod by rod."""

    def __init__(self, state: State):
        self.s = state.rows(torch.arange(state.idx.numel()))

    def put(self, st: State, sel: torch.Tensor | None = None) -> None:
        """The rods of st (its rows sel, default all) replace theirs here."""
        pos = st.idx if sel is None else st.idx[sel]
        for f in fields(State):
            if f.name in ("idx", "q"):
                continue
            v, new = getattr(self.s, f.name), getattr(st, f.name)
            if new is None or v is None:
                continue
            if isinstance(v, Solution):
                put(v, solve_rows(pos, st.q), new, None if sel is None else solve_rows(sel, st.q))
            else:
                v[pos] = (new if sel is None else new[sel]).to(v.dtype)

    def state(self, idx: torch.Tensor, solution: bool = True) -> State:
        return self.s.rows(idx, solution)


class Problem:
    """B rods in their unit frames, one batched surrogate, the points and where they sit.

    Args:
        surrogate: module with batch B mapping s (N,) in [0, 1] to kappa0 S (B, N), or in space to the rest
            Darboux vector u0 S (B, N, 3) (components 3).
        s_nodes: (N,) uniform nodes over [0, 1].
        points, weights: (B, n, d) points / S and (B, n) weights (0 on padding, mean 1 on a rod's points);
            d = 3 is a design in space (the spatial model, docs/physics.md §9).
        stations: (B, n) first positions of the points along the rods (unit frame).
        project: (B,) bool, placement "project" for that rod (stations re-projected after every solve).
        eta: (B,) eta S^3; theta0: (B,) clamp angles; effects: the loads (shared; tip loads already / S).
        offset: (B, N) fixed part of kappa0 S (keep_remainder); guess: (B, N) theta to start the first solve
            from, or None (a cold solve, by loading).
        gradient: how first-order optimisers get d Gamma / d kappa0 (`rodnet.deformed_curve`).
        factors, qweights: robust design (docs/design.md §7): each design is solved at eta x factors[k] (Q,),
            and its loss is the qweights-weighted mean over them (the expected loss); None: one solve at eta.
        frames: (B, 3, 3) the clamp frames (rows d1, d2, d3) of a design in space; space: the scene's keys a
            spatial rod adds (gravity, b2, twist_ratio), one set for the batch.
    """

    def __init__(self, surrogate: nn.Module, s_nodes, points, weights, stations, project, eta, theta0, effects,
                 options: SolverOptions, gradient: str, offset, guess, factors=None, qweights=None, frames=None,
                 space: dict | None = None):
        self.dim = int(points.shape[-1])
        self.frames, self.space = frames, dict(space or {})
        if self.dim == 3:
            options = replace(options, model="spatial")
        self.components = 1 if self.dim == 2 else 3
        self.surrogate, self.s_nodes = surrogate, s_nodes
        self.q = 1 if factors is None else int(factors.numel())
        self.factors = torch.ones(1, dtype=points.dtype) if factors is None else factors
        self.qweights = torch.ones(1, dtype=points.dtype) if qweights is None else qweights
        self.nominal_q = int((self.factors - 1.0).abs().argmin())
        self.n = points.shape[1]
        stations = stations[:, None].expand(-1, self.q, -1).reshape(stations.shape[0], -1)
        self.points, self.weights, self.stations = points, weights, stations.clone()
        self.project, self.eta, self.theta0, self.effects = project, eta, theta0, tuple(effects)
        self.options, self.gradient, self.offset, self.guess = options, gradient, offset, guess
        self.n_points = (weights > 0).sum(1).to(points.dtype)  # (B,)
        # residual components per point: the normal ones with placement "project"
        self.per_point = (torch.where(project, 1.0, 2.0) + (self.dim - 2)).to(points.dtype)
        self.solution: Solution | None = None  # last accepted solve of every rod (warm starts)
        self.params = list(surrogate.parameters())
        self.sizes = [p[0].numel() for p in self.params]
        self.n_parameters = sum(self.sizes)

    # -- parameters, per rod --------------------------------------------------------------------
    @property
    def linear(self) -> bool:
        """Whether kappa0 is linear in the parameters through one shared basis (the Legendre surrogate)."""
        return hasattr(self.surrogate, "basis") and len(self.params) == 1

    @property
    def function_size(self) -> int:
        """Values of kappa0 on the nodes of one rod: N, or 3 N in space (Adam in function space)."""
        return self.s_nodes.numel() * self.components

    def vectors(self, idx: torch.Tensor) -> torch.Tensor:
        """(b, P) the parameters of rods idx."""
        return torch.cat([p.detach()[idx].reshape(idx.numel(), -1) for p in self.params], 1).clone()

    def set_vectors(self, idx: torch.Tensor, v: torch.Tensor) -> None:
        with torch.no_grad():
            for p, chunk in zip(self.params, torch.split(v, self.sizes, 1)):
                p[idx] = chunk.reshape(idx.numel(), *p.shape[1:]).to(p.dtype)

    def grads(self, idx: torch.Tensor) -> torch.Tensor:
        return torch.cat([(p.grad[idx] if p.grad is not None else torch.zeros_like(p[idx])).reshape(idx.numel(), -1)
                          for p in self.params], 1)

    def kappa(self, idx: torch.Tensor) -> torch.Tensor:
        """(b, N) kappa0 S of rods idx (with the autograd graph when grad mode is on)."""
        return self.surrogate(self.s_nodes)[idx] + self.offset[idx]

    def scene(self, idx: torch.Tensor) -> Scene:
        """The scene of the solves of designs idx (q per design)."""
        space = {} if self.frames is None else dict(self.space, clamp_frame=self.expand(self.frames[idx]))
        if self.q == 1:
            return Scene(eta=self.eta[idx], length=1.0, theta0=self.theta0[idx], effects=self.effects, **space)
        eta = (self.eta[idx, None] * self.factors).flatten()
        return Scene(eta=eta, length=1.0, theta0=self.theta0[idx].repeat_interleave(self.q), effects=self.effects,
                     **space)

    def nominal_scene(self, idx: torch.Tensor) -> Scene:
        """The scene of designs idx at their nominal eta (one solve a design), for the verdicts."""
        space = {} if self.frames is None else dict(self.space, clamp_frame=self.frames[idx])
        return Scene(eta=self.eta[idx], length=1.0, theta0=self.theta0[idx], effects=self.effects, **space)

    @property
    def gravity(self) -> tuple:
        return tuple(float(v) for v in Scene(gravity=self.space.get("gravity", (0.0, -1.0, 0.0))).gravity_direction)

    @property
    def twist_ratio(self) -> float:
        return Scene(**{k: v for k, v in self.space.items() if k in ("twist_ratio", "poisson")}).effective_twist_ratio

    def expand(self, v: torch.Tensor) -> torch.Tensor:
        """Rows per design -> rows per solve."""
        return v if self.q == 1 else v.repeat_interleave(self.q, 0)

    def residual_weights(self, idx: torch.Tensor) -> torch.Tensor:
        """(b, q n) weights of the residual rows of designs idx: w_i, times the quadrature weight."""
        w = self.weights[idx]
        return w if self.q == 1 else (self.qweights[:, None] * w[:, None, :]).reshape(idx.numel(), -1)

    def nominal(self, v: torch.Tensor) -> torch.Tensor:
        """(b, q n, ...) per-point rows -> the nominal eta's (b, n, ...)."""
        return v if self.q == 1 else v[:, self.nominal_q * self.n:(self.nominal_q + 1) * self.n]

    def start(self, idx: torch.Tensor, shift: torch.Tensor | None = None):
        """Warm start of designs idx: their last accepted solves, else the shape guess, else cold. shift
        (b q, K, d): a predicted change of the solves' segment starts, added to them (Levenberg-Marquardt's
        first-order predictor of its trial step, docs/design.md §3)."""
        if self.solution is not None:
            init = take(self.solution, solve_rows(idx, self.q))
            if shift is not None and self.dim == 3:  # the chart of a Newton step (`SpatialRod.advance`)
                shift = shift.to(init.starts)
                frames = init.starts[..., :9].unflatten(-1, (3, 3)) @ so3.exp(shift[..., :3])
                init.starts = torch.cat((frames.flatten(-2), init.starts[..., 9:] + shift[..., 3:]), -1)
            elif shift is not None:
                init.starts = init.starts + shift.to(init.starts)
            return init
        return None if self.guess is None else self.expand(self.guess[idx])

    # -- scoring --------------------------------------------------------------------------------
    def score(self, idx: torch.Tensor, kappa: torch.Tensor | None = None, with_grad: bool = False,
              loss_scale: torch.Tensor | None = None, init=None) -> State:
        """Solve rods idx for kappa (default: the surrogate's), place the points, score them.

        Placement "project" moves every station to its point's foot on the new curve (`project_feet`):
        the residuals are then normal to the curve, and the loss is the mean squared distance from the points
        to the rod. with_grad: d (loss / loss_scale) / d phi of every converged rod, in `State.grad`, and
        d loss / d kappa0 at the nodes, in `State.kgrad` (where kappa carries the surrogate's graph).
        """
        for p in self.params:
            p.grad = None
        if kappa is None:
            with torch.set_grad_enabled(with_grad):
                kappa = self.kappa(idx)
        kap = kappa.detach()
        scene = self.scene(idx)
        b, q, n, d = idx.numel(), self.q, self.n, self.dim
        bad = ~torch.isfinite(kap).flatten(1).all(1)
        if bad.any():
            kap = torch.where(bad.view(-1, *[1] * (kap.ndim - 1)), 0.0, kap)
        if init is None:
            init = self.start(idx)
        elif isinstance(init, torch.Tensor):
            init = self.expand(init)
        elif isinstance(init, str) and init == "cold":
            init = None
        with torch.no_grad(), quiet_grid():
            sol = solve(self.expand(kap), scene, options=self.options, init=init)
        stations = self.stations[idx].reshape(b * q, n)
        points = self.expand(self.points[idx])
        project = self.expand(self.project[idx])
        h = 1.0 / (self.s_nodes.numel() - 1)
        if bool(project.any()):
            feet = (project_feet(sol, scene.eta, points, stations) if d == 2 else
                    curve_space.project_feet(sol.positions, points, stations, h))
            stations = torch.where(project[:, None], feet, stations)
        curve = (hermite_curve(h, sol.x, sol.y, sol.theta, stations) if d == 2 else
                 curve_space.space_curve(sol.positions, stations, h)).reshape(b, q * n, d)
        stations = stations.reshape(b, q * n)
        w = self.residual_weights(idx)
        residual = (curve - points.reshape(b, q * n, d)) * (w > 0)[..., None]
        rss = (w[..., None] * residual.square()).sum((1, 2))
        loss = rss / self.n_points[idx]
        e = self.nominal(residual).norm(dim=-1).sum(1) / self.n_points[idx]
        conv = sol.converged.view(b, q).all(1)
        ok = conv & torch.isfinite(loss) & ~bad
        state = State(idx, kap, sol, stations, curve, residual, rss, loss, e, ok, q=q)
        if with_grad:
            state.grad = torch.zeros(b, self.n_parameters, dtype=kap.dtype, device=kap.device)
            state.kgrad = torch.zeros_like(kap).flatten(1)
            j = ok.nonzero().flatten()
            if j.numel():
                if kappa.requires_grad and kappa.grad_fn is not None:
                    kappa.retain_grad()
                rows = solve_rows(j, q)
                with quiet_grid():
                    cg = self._differentiable_curve(self.expand(kappa[j]), self.scene(idx[j]),
                                                    stations[j].reshape(-1, n), take(sol, rows))
                r = cg.reshape(j.numel(), q * n, d) - points.reshape(b, q * n, d)[j]
                lg = (w[j, :, None] * r.square()).sum((1, 2)) / self.n_points[idx[j]]
                scale = torch.ones_like(lg) if loss_scale is None else loss_scale[j]
                (lg / scale).sum().backward()
                state.grad[j] = self.grads(idx[j]) * scale[:, None]
                if kappa.grad is not None:
                    state.kgrad[j] = kappa.grad[j].flatten(1) * scale[:, None]
        return state

    def _differentiable_curve(self, kappa: torch.Tensor, scene: Scene, stations: torch.Tensor, sol: Solution):
        """The curve at stations with the graph to kappa: the method `gradient` names in the plane, the
        discrete adjoint of the spatial solve (`rodnet.spatial_positions`) through the node stencil in space."""
        if self.dim == 2:
            return deformed_curve(kappa, scene, stations, gradient=self.gradient, options=self.options,
                                  solution=sol)
        nodes = spatial_positions(kappa, scene, options=self.options, init=sol)
        return curve_space.space_curve(nodes, stations, 1.0 / (self.s_nodes.numel() - 1))

    # -- Jacobian -------------------------------------------------------------------------------
    def surrogate_jacobian(self, idx: torch.Tensor) -> torch.Tensor:
        """d (kappa0 S)(s_nodes) / d phi: (N, P) when linear and shared (Legendre), else (b, N, P); in space
        (N, 3, P) or (b, N, 3, P)."""
        sur = self.surrogate
        if self.dim == 3:
            jac = sur.jacobian(self.s_nodes).detach()
            return jac if jac.ndim == 3 else jac[idx]
        if self.linear:
            return sur.basis(self.s_nodes).detach()
        if hasattr(sur, "jacobian"):  # closed form (MLPCurvature)
            return sur.jacobian(self.s_nodes)[idx]
        n = self.s_nodes.numel()  # any other module: one backward pass per node
        with torch.enable_grad():
            out = sur(self.s_nodes)  # (B, N): rod b's row depends on rod b's parameters only
            rows = []
            for i in range(n):
                g = torch.autograd.grad(out[:, i].sum(), self.params, retain_graph=i < n - 1, allow_unused=True)
                rows.append(torch.cat([(gi if gi is not None else torch.zeros_like(p))[idx].reshape(idx.numel(), -1)
                                       for gi, p in zip(g, self.params)], 1))
        return torch.stack(rows, 1).detach()

    def parameter_step(self, idx: torch.Tensor, dkappa: torch.Tensor, damping: float) -> torch.Tensor:
        """(b, P) the parameter change of rods idx whose change of kappa0 at the nodes best matches dkappa
        (b, N) to first order: (Jk^T Jk + damping mean(diag Jk^T Jk) I)^-1 Jk^T dkappa, Jk = d kappa0 / d phi
        (Adam in function space, docs/design.md §8). The damping bounds the step along the parameter
        directions that barely move kappa0. With more parameters than nodes the same step is solved in the
        nodes' dimension, Jk^T (Jk Jk^T + lambda I)^-1 dkappa."""
        jk = self.surrogate_jacobian(idx)
        if self.dim == 3:  # u0 on the nodes, component by component: (N 3, P) rows
            jk = jk.flatten(-3, -2)
        if jk.ndim == 2:
            jk = jk.expand(idx.numel(), -1, -1)
        n, p = jk.shape[1:]
        lam = damping * jk.square().sum((1, 2)) / p  # damping x the mean diagonal of Jk^T Jk
        eye = torch.eye(min(n, p), dtype=jk.dtype, device=jk.device)
        dk, jt = dkappa[..., None].to(jk), jk.transpose(1, 2)
        if p <= n:
            return torch.linalg.solve(jt @ jk + lam[:, None, None] * eye, jt @ dk)[..., 0]
        return (jt @ torch.linalg.solve(jk @ jt + lam[:, None, None] * eye, dk))[..., 0]

    def jacobian(self, state: State) -> tuple[torch.Tensor, torch.Tensor]:
        """d r / d phi (b, 2n, P) at a converged state: `rodnet.tangent.curve_tangents` chained with the
        surrogate. With placement "project" each point's rows are projected onto the curve's normal there:
        a tangential move is taken up by the point's foot (variable projection). Also d starts / d phi
        (b q, K, d, P), which the same pass gives, for `start`'s predictor."""
        idx = state.idx
        b, q, n = idx.numel(), self.q, self.n
        if self.dim == 3:
            return self._space_jacobian(state)
        jphi = self.surrogate_jacobian(idx)
        if jphi.ndim == 3:
            jphi = self.expand(jphi)
        stations = state.stations.reshape(b * q, n)
        with quiet_grid():
            t, dz = curve_tangents(state.solution, self.scene(idx), stations, jphi, self.options,
                                   with_starts=True)  # (b q, n, 2, P), (b q, K, d, P)
        project = self.expand(self.project[idx])
        if bool(project.any()):
            th = _angles(state.solution, stations)
            nrm = torch.stack((-torch.sin(th), torch.cos(th)), -1)  # (b q, n, 2)
            proj = nrm[..., :, None] * (nrm[..., :, None] * t).sum(2, keepdim=True)
            t = torch.where(project[:, None, None, None], proj, t)
        t = t.reshape(b, q * n, 2, -1) * (self.residual_weights(idx) > 0)[..., None, None]
        return t.reshape(b, -1, t.shape[-1]), dz

    def _space_jacobian(self, state: State) -> tuple[torch.Tensor, torch.Tensor]:
        """`jacobian` in space: the nodes' sensitivities (`rodnet.spatial_tangents`) through the node stencil
        at the stations; with placement "project" each point's rows keep their part normal to the curve. In
        chunks of SPACE_CHUNK designs: the tangent-linear pass carries 6 (1 + 6 + P) + 3 (6 + P) numbers a
        segment, which for a thousand rods at once is gigabytes."""
        idx = state.idx
        b, q, n = idx.numel(), self.q, self.n
        if b > SPACE_CHUNK:
            parts = [self._space_jacobian(state.rows(torch.arange(lo, min(lo + SPACE_CHUNK, b))))
                     for lo in range(0, b, SPACE_CHUNK)]
            return torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])
        jphi = self.surrogate_jacobian(idx)
        if jphi.ndim == 4:
            jphi = self.expand(jphi)
        stations = state.stations.reshape(b * q, n)
        h = 1.0 / (self.s_nodes.numel() - 1)
        with quiet_grid():
            nodes, dz = spatial_tangents(state.solution, self.scene(idx), jphi, self.options, with_starts=True)
        pos = state.solution.positions
        sten, w, _, _ = curve_space.stencil(stations, h, pos.shape[1])
        t = curve_space.gather(nodes, sten, w)  # (b q, n, 3, P)
        project = self.expand(self.project[idx])
        if bool(project.any()):
            tan = curve_space.curve_tangent(pos, stations, h)[..., None]  # (b q, n, 3, 1)
            proj = t - tan * (tan * t).sum(2, keepdim=True)
            t = torch.where(project[:, None, None, None], proj, t)
        t = t.reshape(b, q * n, 3, -1) * (self.residual_weights(idx) > 0)[..., None, None]
        return t.reshape(b, -1, t.shape[-1]), dz


def _angles(sol: Solution, s: torch.Tensor) -> torch.Tensor:
    """theta at s (b, n) by linear interpolation of the node angles (unit frame)."""
    n = sol.theta.shape[1]
    u = (s * (n - 1)).clamp(0, n - 1 - 1e-12)
    j = u.floor().long()
    th0 = torch.gather(sol.theta, 1, j)
    th1 = torch.gather(sol.theta, 1, (j + 1).clamp(max=n - 1))
    return th0 + (u - j) * (th1 - th0)


__all__ = ["Problem", "State", "Store", "put", "take"]
