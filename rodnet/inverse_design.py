"""Inverse design: fit a surrogate kappa0(s; phi) so that the rod's deformed shape meets measured points.

`design(target, eta, ...)` runs the paper's learning framework (Sec. 4.3-4.4, Algorithm 1):
1. initialise kappa0 from a baseline (`init="theory"`, the paper's; `"direct"`, notes fact 2; or `"zero"`) and
   regress the surrogate onto it;
2. loop: kappa0 = surrogate(s_nodes) -> forward solve (warm-started from the previous iterate) -> positions
   Gamma(s_i) -> the MSE loss `eq:MSE`, L = (1/n) sum_i w_i |Gamma(s_i) - Gamma_m,i|^2 -> a step of the chosen
   optimiser on phi;
3. stop on max_iter, a loss threshold, a relative-improvement tolerance or the discrepancy principle
   (RMS residual per coordinate <= discrepancy * sigma, when the target knows its sigma), and return the
   best iterate seen.

Where the measured points sit on the rod ("placement", notes fact 4): "fixed" uses the target's s_i as they
are (right when they are exact arc lengths, e.g. generated data); "scale" fits one factor c on them,
s_i -> c s_i, jointly with phi (right for chord-length s_i of noisy points with a known rod length: the
chord length is inflated by the noise). "auto" picks "scale" when the target's s is its chord length.

Optimisers are small frozen settings dataclasses (`Adam`, `PaperAdam`, `LBFGS`, `GaussNewton`), or their
names. The loop reports to callbacks (objects with optional `on_start(info)`, `on_iteration(record)`,
`on_end(result)`) and never writes files itself.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np
import torch
import torch.autograd.forward_ad as fwAD
from torch import nn

from .baselines import direct_inverse, evaluate_e, theory_inverse
from .gradients import GRADIENTS, NotConvergedError, deformed_curve, hermite_curve
from .scene import Gravity, Scene
from .shooting import Solution, SolverOptions, solve
from .stability import verify_design
from .surrogates import SURROGATES, make_surrogate
from .targets.base import Target
from .targets.fit import fit_theta_auto
from .targets.geometry import distance_to_polyline

log = logging.getLogger(__name__)

INITS = ("theory", "direct", "zero")
PLACEMENTS = ("auto", "fixed", "scale")
CONVERGED_STOPS = ("discrepancy", "loss_threshold", "rel_tol", "paper_threshold", "no_decrease")


# -- optimiser settings -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Adam:
    """Adam (torch.optim.Adam) on the surrogate parameters."""

    lr: float = 1e-3  # step size
    betas: tuple[float, float] = (0.9, 0.999)  # moment decay rates
    eps: float = 1e-8  # denominator guard
    patience: int = 20  # rel_tol compares the best loss with the best `patience` iterations earlier
    name: ClassVar[str] = "adam"


@dataclass(frozen=True)
class PaperAdam:
    """The paper's Algorithm 1 settings (notes, fact 6): Adam on 100 x the gradient, norm-clipped to 1, and
    the stop 0.5 * sum_i |r_i|^2 < `half_sse_threshold` checked only after `min_iter` iterations."""

    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    grad_scale: float = 100.0  # gradient multiplied by this ...
    clip_norm: float = 1.0  # ... then its norm clipped to this
    half_sse_threshold: float = 1e-3  # stop once 0.5 * sum |r_i|^2 falls below this ...
    min_iter: int = 100  # ... after this many iterations
    patience: int = 20
    name: ClassVar[str] = "paper"


@dataclass(frozen=True)
class LBFGS:
    """torch.optim.LBFGS with a strong-Wolfe line search, one quasi-Newton iteration per design iteration.
    It sees the loss divided by the initial loss, so its tolerances do not depend on the units."""

    lr: float = 1.0
    history_size: int = 20
    max_eval: int = 25  # loss evaluations per iteration (line search included); torch's default of
    # 1.25 * max_iter would leave the line search no evaluation at all with max_iter = 1
    patience: int = 3
    name: ClassVar[str] = "lbfgs"


@dataclass(frozen=True)
class GaussNewton:
    """Levenberg-Marquardt on the point residuals with the Jacobian from torch.

    Step: (J^T W J + lambda diag(J^T W J)) delta = -J^T W r. A step that raises the loss, or whose forward
    solve does not converge, is retried with lambda * `increase`; an accepted one lowers lambda by `decrease`.
    """

    damping: float = 1e-3  # initial lambda
    increase: float = 10.0
    decrease: float = 0.3
    min_damping: float = 1e-9
    max_tries: int = 12  # rejected steps per iteration before stopping with "no_decrease"
    patience: int = 1
    name: ClassVar[str] = "gauss_newton"


OPTIMIZERS = {cls.name: cls for cls in (Adam, PaperAdam, LBFGS, GaussNewton)}


# -- records --------------------------------------------------------------------------------------------
@dataclass
class IterationRecord:
    """What a callback sees after each iteration (iteration 0: the initial design). Arrays are numpy."""

    iteration: int
    loss: float  # eq:MSE at the measured points
    e: float  # mean_i |Gamma(s_i) - Gamma_m,i| / S
    grad_norm: float  # |dL/dphi|
    lr: float  # step size (first-order, L-BFGS) or damping lambda (Gauss-Newton)
    residual: float  # forward solver's max-abs shooting residual
    newton_iterations: int  # forward solver's Newton iterations (warm-started)
    placement_scale: float  # the fitted factor on s_i (1 when placement is "fixed")
    kappa0: np.ndarray  # (N,) on the nodes s_nodes
    s_nodes: np.ndarray  # (N,)
    curve: np.ndarray  # (n, 2) designed positions at the measured points' s_i
    points: np.ndarray  # (n, 2) measured points
    is_best: bool


@dataclass
class DesignResult:
    """The best iterate of a design and how the run went.

    kappa0 (N,) on the uniform nodes s (N,) over [0, S]; curve (n, 2) the deformed positions at the measured
    points' placed s_points (n,); solution the forward `Solution` (B = 1). e is the paper's metric against
    the measured points; e_clean the mean distance from the clean points to the deformed curve / S (None
    without clean points); e_init the initial design's e; e_theory, e_direct the baselines' own scores
    (`evaluate_e`, None when their forward solve fails). history: one list per quantity, one entry per
    iteration (0 = initial). stable, reached: `rodnet.verify_design`'s verdicts, whether the designed
    shape is a stable equilibrium and whether quasi-static loading from eta = 0 ends on it, i.e. whether the
    rod actually hangs in it (notes, fact 2); warning says what fails (None when both hold).
    """

    kappa0: torch.Tensor
    s: torch.Tensor
    curve: torch.Tensor
    s_points: torch.Tensor
    solution: Solution
    history: dict[str, list]
    e: float
    e_clean: float | None
    e_init: float
    e_theory: float | None
    e_direct: float | None
    loss: float
    iterations: int
    best_iteration: int
    converged: bool
    stop_reason: str
    message: str
    wall_time_s: float
    interrupted: bool
    placement: str
    placement_scale: float
    reached: bool | None
    reach_distance: float | None
    stable: bool | None = None
    min_eigenvalue: float | None = None
    warning: str | None = None
    events: list[str] = field(default_factory=list)
    surrogate: str = ""
    optimizer: str = ""
    eta: float = 0.0
    sigma: float | None = None
    n_points: int = 0
    n_parameters: int = 0


class Callback:
    """No-op hooks; subclass and override what you need."""

    def on_start(self, info: dict) -> None:
        pass

    def on_iteration(self, record: IterationRecord) -> None:
        pass

    def on_end(self, result: DesignResult) -> None:
        pass


# -- the problem ----------------------------------------------------------------------------------------
class _Model(nn.Module):
    """The surrogate plus the placement factor c on s_i (a parameter only when placement is "scale")."""

    def __init__(self, surrogate: nn.Module, scale0: float, fit_scale: bool):
        super().__init__()
        self.surrogate = surrogate
        self.fit_scale = fit_scale
        if fit_scale:
            self.scale = nn.Parameter(torch.tensor([scale0]))
        else:
            self.register_buffer("scale", torch.tensor([1.0]))


@dataclass
class _State:
    loss: float
    rss: float  # sum_i w_i |r_i|^2
    e: float
    residual: torch.Tensor  # (n, 2)
    curve: torch.Tensor  # (n, 2)
    s_points: torch.Tensor  # (n,)
    kappa0: torch.Tensor  # (N,)
    solution: Solution
    grad_norm: float = float("nan")


class _Problem:
    def __init__(self, model: _Model, scene: Scene, s_nodes, points, s_meas, weights, gradient, options, length):
        self.model, self.scene, self.s_nodes = model, scene, s_nodes
        self.points, self.s_meas, self.weights = points, s_meas, weights
        self.gradient, self.options, self.length = gradient, options, length
        self.last_solution: Solution | None = None
        self.shape_guess: torch.Tensor | None = None  # (1, N) theta to start the first solve from
        self.iteration = 0  # set by the loops, for messages

    def placed(self) -> torch.Tensor:
        """s_i on the rod: c * s_i clamped to [0, S]; differentiable in c (zero slope where clamped)."""
        return (self.model.scale * self.s_meas).clamp(0.0, self.length)

    def tangents(self, sol: Solution, s: torch.Tensor) -> torch.Tensor:
        """(n, 2) unit tangents at s from the solution's node angles (linear interpolation)."""
        h = self.length / (sol.theta.shape[1] - 1)
        u = (s / h).clamp(0, sol.theta.shape[1] - 1 - 1e-12)
        j = u.floor().long()
        th = sol.theta[0, j] + (u - j) * (sol.theta[0, (j + 1).clamp(max=sol.theta.shape[1] - 1)] - sol.theta[0, j])
        return torch.stack((torch.cos(th), torch.sin(th)), -1)

    def evaluate(self, with_grad: bool, loss_scale: float = 1.0) -> _State:
        """Forward solve (warm-started), positions and loss; with_grad: backprop loss / loss_scale into phi."""
        for p in self.model.parameters():
            p.grad = None
        with torch.set_grad_enabled(with_grad):
            kappa = self.model.surrogate(self.s_nodes)
            if not torch.isfinite(kappa).all() or not torch.isfinite(self.model.scale).all():
                raise _Stop("nan", f"iteration {self.iteration}: the optimiser step made the surrogate's kappa0 "
                                   "non-finite")
            s_pl = self.placed()
            curve, sol = deformed_curve(kappa, self.scene, s_pl.detach()[None], gradient=self.gradient,
                                        options=self.options, return_solution=True,
                                        init=self.last_solution if self.last_solution is not None
                                        else self.shape_guess)
            curve = curve[0]
            if self.model.fit_scale:  # value at s_pl, slope tangent * dc s_i: a linear term zero in value
                curve = curve + self.tangents(sol, s_pl.detach()) * (s_pl - s_pl.detach())[:, None]
            r = curve - self.points
            rss = (self.weights[:, None] * r.square()).sum()
            loss = rss / self.points.shape[0]
            if with_grad:
                (loss / loss_scale).backward()
        self.last_solution = sol
        grads = [p.grad for p in self.model.parameters() if p.grad is not None]
        gnorm = float(torch.linalg.vector_norm(torch.cat([g.flatten() for g in grads]))) * loss_scale if grads \
            else float("nan")
        e = float(r.detach().norm(dim=-1).mean()) / self.length
        return _State(float(loss.detach()), float(rss.detach()), e, r.detach(), curve.detach(),
                      s_pl.detach(), kappa.detach()[0], sol, gnorm)

    def jacobian(self, state: _State) -> torch.Tensor:
        """d r / d theta of shape (2n, P): d Gamma / d kappa0 (from torch) chained with d kappa0 / d phi.

        With gradient="adjoint", d Gamma / d kappa0 (2n, N) comes from `rodnet.adjoint.curve_jacobian` (one
        adjoint sweep with all 2n cotangents). Otherwise it is forward-mode AD through `deformed_curve` along
        the P columns of d kappa0 / d phi, batched as P copies of the rod: one batched solve instead of 2n
        backward passes, since P << 2n.
        """
        kappa = state.kappa0[None]
        s = state.s_points[None]
        sur = self.model.surrogate
        params = {k: v.detach() for k, v in sur.named_parameters()}
        jp = torch.func.jacrev(lambda p: torch.func.functional_call(sur, p, (self.s_nodes,)))(params)
        jphi = torch.cat([jp[k].reshape(kappa.shape[1], -1) for k in params], dim=1)  # (N, P_sur)
        curve_jacobian = None
        if self.gradient == "adjoint":
            from . import adjoint

            curve_jacobian = getattr(adjoint, "curve_jacobian", None)
        if curve_jacobian is not None:
            out = curve_jacobian(kappa, self.scene, s, options=self.options, init=state.solution)
            jk = out[0] if isinstance(out, tuple) else out
            jac = jk.reshape(-1, kappa.shape[1]) @ jphi
        else:
            method = "autograd" if self.gradient == "adjoint" else self.gradient
            p = jphi.shape[1]
            init = replace(state.solution, starts=state.solution.starts.expand(p, -1, -1).contiguous())
            with fwAD.dual_level():
                dual = fwAD.make_dual(kappa.expand(p, -1).contiguous(), jphi.T.contiguous())
                out = deformed_curve(dual, self.scene, s.expand(p, -1), gradient=method, options=self.options,
                                     init=init)
                tangent = fwAD.unpack_dual(out).tangent  # (P, n, 2)
            jac = tangent.reshape(p, -1).T
        if self.model.fit_scale:
            inside = (self.model.scale * self.s_meas > 0) & (self.model.scale * self.s_meas < self.length)
            col = self.tangents(state.solution, state.s_points) * (self.s_meas * inside)[:, None]
            jac = torch.cat((jac, col.reshape(-1, 1)), dim=1)
        return jac.detach()

    def vector(self) -> torch.Tensor:
        return nn.utils.parameters_to_vector(self.model.parameters()).detach().clone()

    def set_vector(self, v: torch.Tensor) -> None:
        with torch.no_grad():
            nn.utils.vector_to_parameters(v, self.model.parameters())


# -- validation -----------------------------------------------------------------------------------------
def _check_inputs(target, eta, surrogate, optimizer, init, gradient, placement, max_iter, point_sigma,
                  n_nodes, discrepancy):
    if not isinstance(target, Target):
        raise ValueError(f"target must be a rodnet.targets.Target, got {type(target).__name__}")
    pts = np.asarray(target.points)
    bad = np.flatnonzero(~np.isfinite(pts).all(axis=1))
    if bad.size:
        raise ValueError(f"target.points has NaN or inf in rows {bad[:10].tolist()}")
    if not np.isfinite(target.s).all():
        raise ValueError("target.s has NaN or inf")
    if isinstance(eta, bool) or not isinstance(eta, (int, float)) or not math.isfinite(eta) or eta < 0:
        raise ValueError(f"eta must be a finite number >= 0, got {eta!r}")
    if isinstance(surrogate, str) and surrogate not in SURROGATES:
        raise ValueError(f"unknown surrogate {surrogate!r}; expected one of {sorted(SURROGATES)} or an nn.Module")
    if not isinstance(surrogate, (str, nn.Module)):
        raise ValueError(f"surrogate must be a name or an nn.Module, got {type(surrogate).__name__}")
    if isinstance(optimizer, str) and optimizer not in OPTIMIZERS:
        raise ValueError(f"unknown optimizer {optimizer!r}; expected one of {sorted(OPTIMIZERS)}")
    if not isinstance(optimizer, (str, *OPTIMIZERS.values())):
        raise ValueError(f"optimizer must be a name or one of {[c.__name__ for c in OPTIMIZERS.values()]}, "
                         f"got {type(optimizer).__name__}")
    if init not in INITS:
        raise ValueError(f"unknown init {init!r}; expected one of {INITS}")
    if gradient not in GRADIENTS:
        raise ValueError(f"unknown gradient {gradient!r}; expected one of {GRADIENTS}")
    if placement not in PLACEMENTS:
        raise ValueError(f"unknown placement {placement!r}; expected one of {PLACEMENTS}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 0:
        raise ValueError(f"max_iter must be an integer >= 0, got {max_iter!r}")
    if isinstance(n_nodes, bool) or not isinstance(n_nodes, int) or n_nodes < 4:
        raise ValueError(f"n_nodes must be an integer >= 4, got {n_nodes!r}")
    if discrepancy is not None and not (math.isfinite(discrepancy) and discrepancy >= 0):
        raise ValueError(f"discrepancy must be None or a number >= 0, got {discrepancy!r}")
    if point_sigma is not None:
        ps = np.asarray(point_sigma, dtype=float)
        if ps.shape != (target.n,) or not np.isfinite(ps).all() or (ps <= 0).any():
            raise ValueError(f"point_sigma must be {target.n} finite numbers > 0 (one per point), "
                             f"got shape {ps.shape}")


def _baseline(kind: str, target: Target, eta: float, n_nodes: int, theory_degree: int) -> torch.Tensor:
    if kind == "theory":
        return theory_inverse(target, eta, degree=theory_degree, n_nodes=n_nodes)
    if kind == "direct":
        return direct_inverse(target, eta, n_nodes=n_nodes)
    return torch.zeros(n_nodes, dtype=torch.float64)


def _baseline_e(kappa0: torch.Tensor | None, target, eta, options) -> float | None:
    if kappa0 is None or not torch.isfinite(kappa0).all():
        return None
    try:
        ev = evaluate_e(kappa0, target, eta, options=options)
    except (ValueError, RuntimeError) as err:
        log.warning("baseline evaluation failed: %s", err)
        return None
    return ev.e if ev.converged else None


class _Stop(Exception):
    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason, self.message = reason, message


# -- the loop -------------------------------------------------------------------------------------------
def design(
    target: Target,
    eta: float,
    surrogate: str | nn.Module = "poly",
    optimizer: str | Adam | PaperAdam | LBFGS | GaussNewton = "gauss_newton",
    init: str = "direct",
    gradient: str = "adjoint",
    max_iter: int = 100,
    loss_threshold: float = 0.0,
    rel_tol: float = 1e-9,
    discrepancy: float | None = 1.0,
    point_sigma=None,
    placement: str = "auto",
    callbacks=(),
    device: str | torch.device = "cpu",
    dtype: torch.dtype = torch.float64,
    n_nodes: int = 201,
    solver_options: SolverOptions | None = None,
    effects: tuple = (Gravity(),),
    surrogate_options: dict | None = None,
    theory_degree: int = 11,
    seed: int = 0,
    baselines: bool = True,
    branch: str = "target",
    verify: bool = True,
) -> DesignResult:
    """Design kappa0 so that the rod with stiffness ratio eta hangs in the target's shape.

    Args:
        target: the measured `Target` (points (n, 2), s (n,), length S, theta0, clean, sigma).
        eta: rho*A*g / (E*I) in 1/m^3.
        surrogate: "poly" | "mlp" (built with `surrogate_options`, length S) or a ready module with batch 1.
        optimizer: a name in OPTIMIZERS or a settings instance (`Adam`, `PaperAdam`, `LBFGS`, `GaussNewton`).
        init: "theory" | "direct" | "zero": the baseline kappa0 the surrogate is regressed onto first.
        gradient: how d Gamma / d kappa0 is computed (`rodnet.deformed_curve`).
        max_iter: optimiser iterations (0: the initial design alone).
        loss_threshold: stop once the loss (eq:MSE) is at or below this.
        rel_tol: stop once the best loss has improved by less than this fraction over `patience` iterations.
        discrepancy: stop once RMS residual per coordinate <= discrepancy * target.sigma (when sigma is known
            and > 0); None or 0 disables it.
        point_sigma: optional (n,) per-point noise levels; weights w_i = (mean sigma / sigma_i)^2 (mean 1).
        placement: "auto" | "fixed" | "scale" (module docstring).
        callbacks: objects with optional on_start / on_iteration / on_end.
        device, dtype: where and in which precision to compute.
        n_nodes: N, the solver grid; solver_options: `SolverOptions` of the forward solves.
        effects: the loads (default gravity alone). The baselines assume gravity alone.
        theory_degree: polynomial degree of the paper's theory baseline.
        seed: seeds the MLP's initial weights.
        baselines: also score the theory and direct baselines (e_theory, e_direct).
        branch: "target": the first forward solve starts from the target's own shape (a smooth fit), so the
            design follows the equilibrium nearest the target, as the paper's BVP solves do; "loading": it
            starts cold, on the equilibrium that loading from eta = 0 reaches. Either way `verify` says
            whether the rod really hangs in the designed shape.
        verify: check the design with `rodnet.verify_design`: `stable` (second variation of the energy) and
            `reached` (an independent quasi-static loading from eta = 0 ends on it), with a warning if not.

    Returns:
        `DesignResult` of the best iterate. Ctrl-C or SIGTERM during the loop returns the best iterate so far
        with interrupted=True rather than raising.
    """
    if branch not in ("target", "loading"):
        raise ValueError(f"branch must be 'target' or 'loading', got {branch!r}")
    _check_inputs(target, eta, surrogate, optimizer, init, gradient, placement, max_iter, point_sigma,
                  n_nodes, discrepancy)
    t_start = time.perf_counter()
    eta = float(eta)
    device = torch.device(device)
    kw = dict(dtype=dtype, device=device)
    settings = OPTIMIZERS[optimizer]() if isinstance(optimizer, str) else optimizer
    length = float(target.length)
    if isinstance(surrogate, str):
        params = dict(surrogate_options or {})
        params.setdefault("length", length)
        if surrogate == "mlp":
            params.setdefault("generator", torch.Generator().manual_seed(seed))
        sur_name, module = surrogate, make_surrogate(surrogate, batch=1, **params)
    else:
        sur_name, module = type(surrogate).__name__, surrogate
        if getattr(module, "batch", 1) != 1:
            raise ValueError(f"a design fits one rod: surrogate batch must be 1, got {module.batch}")
    if placement == "auto":
        placement = "scale" if target.s_is_chord else "fixed"
    n_params = sum(p.numel() for p in module.parameters()) + (placement == "scale")
    if target.n < n_params:
        raise ValueError(f"the target has {target.n} points but the design has {n_params} parameters "
                         f"({sur_name}{' + placement scale' if placement == 'scale' else ''}); use a smaller "
                         f"surrogate or more points")
    module = module.to(**kw)
    scene = Scene(eta=eta, length=length, theta0=float(target.theta0), effects=tuple(effects))
    s_nodes = torch.linspace(0.0, length, n_nodes, **kw)
    points = torch.as_tensor(target.points, **kw)
    s_meas = torch.as_tensor(target.s, **kw)
    if point_sigma is None:
        weights = torch.ones(target.n, **kw)
    else:
        ps = torch.as_tensor(np.asarray(point_sigma, dtype=float), **kw)
        weights = ps.square().mean() / ps.square()
    sigma = target.sigma
    events: list[str] = []

    def note(msg: str) -> None:
        events.append(msg)
        log.info(msg)

    # initial design: the baselines, the one we start from regressed onto the surrogate
    base = {}
    kinds = {init, "theory", "direct"} if baselines else {init}
    for kind in sorted(kinds):
        try:
            base[kind] = _baseline(kind, target, eta, n_nodes, theory_degree)
        except (ValueError, np.linalg.LinAlgError) as err:
            note(f"baseline {kind} failed: {err}")
            base[kind] = None
    if base.get(init) is None or not torch.isfinite(base[init]).all():
        raise RuntimeError(f"init={init!r}: the baseline gave no finite kappa0; try another init")
    fit_rms = module.fit(base[init].to(**kw), s_nodes)
    note(f"init={init}: surrogate {sur_name} ({n_params} parameters) fitted to the baseline kappa0, "
         f"RMS {float(fit_rms[0]):.3g} 1/m")
    scale0 = min(1.0, length / float(s_meas.max())) if placement == "scale" else 1.0
    model = _Model(module, scale0, placement == "scale").to(**kw)
    prob = _Problem(model, scene, s_nodes, points, s_meas, weights, gradient, solver_options, length)
    if branch == "target":
        fit = fit_theta_auto(target.points, target.s, length, target.theta0, target.sigma,
                             s_is_chord=target.s_is_chord)
        prob.shape_guess = torch.as_tensor(fit.theta(s_nodes.cpu().numpy()), **kw)[None]

    history = {k: [] for k in ("iteration", "loss", "e", "grad_norm", "lr", "residual", "newton_iterations",
                               "placement_scale")}
    best: dict = {}
    callbacks = list(callbacks)
    n_pts = target.n
    target_rms = (discrepancy or 0.0) * (sigma or 0.0)

    def record(it: int, st: _State, lr: float) -> None:
        if not (math.isfinite(st.loss) and math.isfinite(st.grad_norm)):
            raise _Stop("nan", f"non-finite loss or gradient at iteration {it} (loss {st.loss}, "
                               f"gradient norm {st.grad_norm})")
        is_best = not best or st.loss < best["state"].loss
        if is_best:
            best.update(state=st, vector=prob.vector(), iteration=it)
        sol = st.solution
        vals = dict(iteration=it, loss=st.loss, e=st.e, grad_norm=st.grad_norm, lr=lr,
                    residual=float(sol.residual[0]), newton_iterations=int(sol.iterations[0]),
                    placement_scale=float(model.scale.detach()[0]))
        for k, v in vals.items():
            history[k].append(v)
        rec = IterationRecord(**vals, kappa0=st.kappa0.cpu().numpy(), s_nodes=s_nodes.cpu().numpy(),
                              curve=st.curve.cpu().numpy(), points=target.points, is_best=is_best)
        for cb in callbacks:
            if hasattr(cb, "on_iteration"):
                cb.on_iteration(rec)

    def check_stop(it: int, st: _State) -> None:
        rms = math.sqrt(st.rss / (2 * n_pts))
        if target_rms > 0 and rms <= target_rms:
            raise _Stop("discrepancy", f"RMS residual {rms:.3g} per coordinate reached {discrepancy:g} x sigma "
                                       f"= {target_rms:.3g}")
        if st.loss <= loss_threshold:
            raise _Stop("loss_threshold", f"loss {st.loss:.3g} <= loss_threshold {loss_threshold:g}")
        if isinstance(settings, PaperAdam) and it >= settings.min_iter and 0.5 * st.rss < settings.half_sse_threshold:
            raise _Stop("paper_threshold", f"0.5 sum |r|^2 = {0.5 * st.rss:.3g} < {settings.half_sse_threshold:g} "
                                           f"after {it} iterations (Algorithm 1)")
        window = settings.patience
        losses = history["loss"]
        if rel_tol > 0 and len(losses) > window:
            old, new = min(losses[:-window]), min(losses)
            if old - new <= rel_tol * old:
                raise _Stop("rel_tol", f"best loss improved by less than rel_tol={rel_tol:g} over {window} "
                                       f"iteration(s)")
        if it >= max_iter:
            raise _Stop("max_iter", f"max_iter={max_iter} iterations reached")

    info = dict(target=target.name, eta=eta, sigma=sigma, n_points=n_pts, surrogate=sur_name,
                optimizer=settings.name, n_parameters=n_params, init=init, gradient=gradient,
                placement=placement, max_iter=max_iter, s_nodes=s_nodes.cpu().numpy(), points=target.points,
                length=length, theta0=float(target.theta0))
    for cb in callbacks:
        if hasattr(cb, "on_start"):
            cb.on_start(info)

    stop_reason, message, interrupted, e_init = "max_iter", "", False, None
    old_handler = None
    if threading.current_thread() is threading.main_thread():
        def on_sigterm(signum, frame):
            raise KeyboardInterrupt("SIGTERM")

        old_handler = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        try:
            state = prob.evaluate(with_grad=settings.name != "gauss_newton")
        except NotConvergedError as err:
            raise RuntimeError(f"the initial design (init={init!r}) has no converged forward solve: {err}") from None
        e_init = state.e
        try:
            _run(settings, prob, state, record, check_stop, note, max_iter)
        except _Stop as stop:
            stop_reason, message = stop.reason, stop.message
    except KeyboardInterrupt as err:
        stop_reason, message, interrupted = "interrupted", f"interrupted ({err or 'KeyboardInterrupt'})", True
        if not best:
            raise
    finally:
        if old_handler is not None:
            signal.signal(signal.SIGTERM, old_handler)
    if stop_reason == "nan":
        log.warning("design stopped: %s; keeping the best iterate (iteration %d)", message, best["iteration"])
    note(f"stop: {stop_reason}: {message}")

    st = best["state"]
    prob.set_vector(best["vector"])
    sol = st.solution
    # is the shape a stable equilibrium, and does the rod hang in it when loaded from scratch? (notes, fact 2)
    verdict = dict(stable=None, reached_by_loading=None, loading_distance=None, min_eigenvalue=None, warning=None)
    if verify and not scene.needs_general_shooting:
        verdict = verify_design(st.kappa0[None].double().cpu(), scene, sol)
        if verdict["warning"]:
            note(f"warning: {verdict['warning']}")
    reached, reach = verdict["reached_by_loading"], verdict["loading_distance"]
    e_clean = None
    if target.clean is not None:
        fine = torch.linspace(0.0, length, 16 * (n_nodes - 1) + 1, **kw)[None]
        curve = hermite_curve(length / (n_nodes - 1), sol.x, sol.y, sol.theta, fine)[0].cpu().numpy()
        e_clean = float(distance_to_polyline(target.clean, curve).mean() / length)
    e_theory = _baseline_e(base.get("theory"), target, eta, solver_options) if baselines else None
    e_direct = _baseline_e(base.get("direct"), target, eta, solver_options) if baselines else None
    iterations = history["iteration"][-1] if history["iteration"] else 0
    converged = stop_reason in CONVERGED_STOPS and bool(sol.converged[0])
    rms = math.sqrt(st.rss / (2 * n_pts))
    if converged and sigma and rms > 3.0 * sigma:  # stalled in a local minimum, far above the noise
        converged = False
        note(f"not converged: the optimiser stalled ({stop_reason}) with RMS residual {rms:.3g} > 3 sigma")
    result = DesignResult(
        kappa0=st.kappa0.cpu(), s=s_nodes.cpu(), curve=st.curve.cpu(), s_points=st.s_points.cpu(), solution=sol,
        history=history, e=st.e, e_clean=e_clean, e_init=e_init,
        e_theory=e_theory, e_direct=e_direct, loss=st.loss, iterations=iterations,
        best_iteration=best["iteration"], converged=converged, stop_reason=stop_reason, message=message,
        wall_time_s=time.perf_counter() - t_start, interrupted=interrupted, placement=placement,
        placement_scale=history["placement_scale"][best["iteration"]] if history["placement_scale"] else 1.0,
        reached=reached, reach_distance=reach, stable=verdict["stable"], min_eigenvalue=verdict["min_eigenvalue"],
        warning=verdict["warning"], events=events, surrogate=sur_name, optimizer=settings.name,
        eta=eta, sigma=sigma, n_points=n_pts, n_parameters=n_params)
    for cb in callbacks:
        if hasattr(cb, "on_end"):
            cb.on_end(result)
    return result


def assess(kappa0: torch.Tensor, target: Target, eta: float, label: str = "given", n_nodes: int | None = None,
           solver_options: SolverOptions | None = None, effects: tuple = (Gravity(),),
           device: str | torch.device = "cpu", dtype: torch.dtype = torch.float64) -> DesignResult:
    """Score a ready kappa0 (N,) on uniform nodes over [0, S] as a `DesignResult` with no iterations, e.g.
    a baseline alone (label "theory" / "direct"). The points sit at the target's s (placement "fixed")."""
    t_start = time.perf_counter()
    if not isinstance(target, Target):
        raise ValueError(f"target must be a rodnet.targets.Target, got {type(target).__name__}")
    kw = dict(dtype=dtype, device=torch.device(device))
    kappa0 = torch.as_tensor(kappa0, **kw)
    if kappa0.ndim != 1 or kappa0.numel() < 4 or not torch.isfinite(kappa0).all():
        raise ValueError(f"kappa0 must be a finite (N,) tensor with N >= 4, got shape {tuple(kappa0.shape)}")
    if n_nodes is not None and n_nodes != kappa0.numel():
        raise ValueError(f"kappa0 has {kappa0.numel()} nodes but n_nodes={n_nodes}")
    length = float(target.length)
    n = kappa0.numel()
    scene = Scene(eta=float(eta), length=length, theta0=float(target.theta0), effects=tuple(effects))
    s_nodes = torch.linspace(0.0, length, n, **kw)
    s_pts = torch.as_tensor(target.s, **kw).clamp(0.0, length)
    sol = solve(kappa0[None], scene, options=solver_options)
    curve = hermite_curve(length / (n - 1), sol.x, sol.y, sol.theta, s_pts[None])[0]
    points = torch.as_tensor(target.points, **kw)
    r = curve - points
    e = float(r.norm(dim=-1).mean()) / length
    loss = float(r.square().sum(-1).mean())
    e_clean = None
    if target.clean is not None:
        fine = torch.linspace(0.0, length, 16 * (n - 1) + 1, **kw)[None]
        dense = hermite_curve(length / (n - 1), sol.x, sol.y, sol.theta, fine)[0].cpu().numpy()
        e_clean = float(distance_to_polyline(target.clean, dense).mean() / length)
    ok = bool(sol.converged[0])
    history = dict(iteration=[0], loss=[loss], e=[e], grad_norm=[float("nan")], lr=[0.0],
                   residual=[float(sol.residual[0])], newton_iterations=[int(sol.iterations[0])],
                   placement_scale=[1.0])
    return DesignResult(
        kappa0=kappa0.cpu(), s=s_nodes.cpu(), curve=curve.cpu(), s_points=s_pts.cpu(), solution=sol,
        history=history, e=e, e_clean=e_clean, e_init=e, e_theory=e if label == "theory" else None,
        e_direct=e if label == "direct" else None, loss=loss, iterations=0, best_iteration=0, converged=ok,
        stop_reason=label, message=f"{label} kappa0 scored without optimisation", interrupted=False,
        wall_time_s=time.perf_counter() - t_start, placement="fixed", placement_scale=1.0, reached=ok,
        reach_distance=0.0 if ok else float("inf"), surrogate=label, optimizer="none", eta=float(eta),
        sigma=target.sigma, n_points=target.n, n_parameters=n)


def _run(settings, prob: _Problem, state: _State, record, check_stop, note, max_iter: int) -> None:
    """Iterate until a `_Stop` is raised. Iteration 0 records the initial design."""
    if isinstance(settings, GaussNewton):
        _gauss_newton(settings, prob, state, record, check_stop, note)
    elif isinstance(settings, LBFGS):
        _lbfgs(settings, prob, state, record, check_stop, note)
    else:
        _first_order(settings, prob, state, record, check_stop, note)


def _first_order(settings, prob, state, record, check_stop, note, max_halvings: int = 8) -> None:
    params = list(prob.model.parameters())
    opt = torch.optim.Adam(params, lr=settings.lr, betas=tuple(settings.betas), eps=settings.eps)
    record(0, state, settings.lr)
    check_stop(0, state)
    it = 0
    while True:
        it += 1
        prob.iteration = it
        prev = prob.vector()
        if isinstance(settings, PaperAdam):
            for p in params:
                if p.grad is not None:
                    p.grad.mul_(settings.grad_scale)
            nn.utils.clip_grad_norm_(params, settings.clip_norm)
        opt.step()
        new = prob.vector()
        for k in range(max_halvings + 1):
            try:
                state = prob.evaluate(with_grad=True)
                break
            except NotConvergedError as err:
                if k == max_halvings:
                    prob.set_vector(prev)
                    raise _Stop("forward_failed", f"iteration {it}: the forward solve did not converge even "
                                                  f"after {max_halvings} halvings of the update ({err})") from None
                note(f"iteration {it}: forward solve did not converge, halving the update ({k + 1})")
                prob.set_vector(prev + (new - prev) * 0.5 ** (k + 1))
        record(it, state, settings.lr)
        check_stop(it, state)


def _lbfgs(settings, prob, state, record, check_stop, note, max_retries: int = 8) -> None:
    params = list(prob.model.parameters())
    scale = max(state.loss, 1e-300)
    lr = settings.lr

    def make():
        return torch.optim.LBFGS(params, lr=lr, max_iter=1, max_eval=settings.max_eval,
                                 history_size=settings.history_size, line_search_fn="strong_wolfe",
                                 tolerance_grad=0.0, tolerance_change=0.0)

    opt = make()

    def closure():
        st = prob.evaluate(with_grad=True, loss_scale=scale)
        return torch.tensor(st.loss / scale, dtype=st.residual.dtype)

    record(0, state, lr)
    check_stop(0, state)
    it = 0
    while True:
        it += 1
        prob.iteration = it
        prev = prob.vector()
        for k in range(max_retries + 1):
            try:
                opt.step(closure)
                state = prob.evaluate(with_grad=True)
                break
            except NotConvergedError as err:
                prob.set_vector(prev)
                if k == max_retries:
                    raise _Stop("forward_failed", f"iteration {it}: the forward solve did not converge even "
                                                  f"with the step size cut {max_retries} times ({err})") from None
                lr *= 0.5
                note(f"iteration {it}: forward solve did not converge in the line search; lr -> {lr:g}, "
                     f"L-BFGS memory reset")
                opt = make()
        record(it, state, lr)
        check_stop(it, state)


def _gauss_newton(settings: GaussNewton, prob, state, record, check_stop, note) -> None:
    n = prob.points.shape[0]
    w = prob.weights.repeat_interleave(2)
    lam = settings.damping

    def gradient_norm(jac, r):
        return float(torch.linalg.vector_norm(2.0 / n * jac.T @ (w * r)))

    jac = prob.jacobian(state)
    state.grad_norm = gradient_norm(jac, state.residual.reshape(-1))
    record(0, state, lam)
    check_stop(0, state)
    it = 0
    while True:
        it += 1
        prob.iteration = it
        r = state.residual.reshape(-1)
        jw = jac * w[:, None]
        h = jac.T @ jw
        g = jw.T @ r
        diag = h.diagonal().clamp(min=1e-12 * float(h.diagonal().max()))
        prev = prob.vector()
        prev_solution = prob.last_solution
        for k in range(settings.max_tries):
            delta = torch.linalg.solve(h + lam * torch.diag(diag), -g)
            prob.set_vector(prev + delta)
            try:
                trial = prob.evaluate(with_grad=False)
            except NotConvergedError:
                prob.set_vector(prev)
                prob.last_solution = prev_solution
                lam *= settings.increase
                note(f"iteration {it}: forward solve did not converge; damping -> {lam:.3g}")
                continue
            if math.isfinite(trial.loss) and trial.loss < state.loss:
                lam = max(lam * settings.decrease, settings.min_damping)
                break
            prob.set_vector(prev)
            prob.last_solution = prev_solution
            lam *= settings.increase
        else:
            prob.set_vector(prev)
            prob.last_solution = prev_solution
            raise _Stop("no_decrease", f"iteration {it}: no step decreased the loss with damping up to "
                                       f"{lam:.3g} (a local minimum to working precision)")
        state = trial
        jac = prob.jacobian(state)
        state.grad_norm = gradient_norm(jac, state.residual.reshape(-1))
        record(it, state, lam)
        check_stop(it, state)


__all__ = ["Adam", "Callback", "DesignResult", "GaussNewton", "INITS", "IterationRecord", "LBFGS", "OPTIMIZERS",
           "PLACEMENTS", "PaperAdam", "assess", "design"]
