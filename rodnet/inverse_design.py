"""Inverse design: fit a surrogate kappa0(s; phi) so that the rod's deformed shape meets measured points.

`design(target, eta, ...)` runs the paper's learning framework (Sec. 4.3-4.4, Algorithm 1):
1. initialise kappa0 from a baseline (`init="theory"`, the paper's; `"direct"`, docs/physics.md §3; or `"zero"`) and
   regress the surrogate onto it;
2. loop: kappa0 = surrogate(s_nodes) -> forward solve (warm-started from the previous iterate) -> positions
   Gamma(s_i) -> the MSE loss `eq:MSE`, L = (1/n) sum_i w_i |Gamma(s_i) - Gamma_m,i|^2 -> a step of the chosen
   optimiser on phi;
3. stop on max_iter, a loss threshold, a relative-improvement tolerance or the discrepancy principle
   (RMS residual per coordinate <= discrepancy * sigma, when the target knows its sigma), and return the
   best iterate seen.

Where the measured points sit on the rod ("placement", docs/physics.md §5): "fixed" uses the target's s_i as
they are (right when they are exact arc lengths, e.g. generated data); "project" puts every point at its foot
on the current deformed rod, re-projected at every evaluation (orthogonal distance regression: right for
chord-length s_i of measured points, whose chord length carries the noise). "auto" picks "project" when the
target's s is its chord length or its rod length is unknown. Such targets are read first by one smooth fit
(`rodnet.targets.curvefit`), which estimates what the data leave open: the rod length, the clamp angle and
the noise level sigma (reported as sigma_estimated, and used for the discrepancy stop and e/floor).

A design never returns something worse than a start it computed: the best iterate, the initial design and the
theory and direct baselines are scored alike, and the best is returned (`DesignResult.chosen`). `converged`
means a first-order optimum (Levenberg-Marquardt's gradient test) or the discrepancy level was reached; a
stall (no step decreased the loss, rel_tol, max_iter) is reported as not converged.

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

from .adjoint import curve_jacobian
from .baselines import direct_kappa0, theory_inverse
from .gradients import GRADIENTS, NotConvergedError, deformed_curve, hermite_curve, project_feet
from .scene import Gravity, Scene
from .shooting import Solution, SolverOptions, solve
from .stability import verify_design
from .surrogates import SURROGATES, make_surrogate
from .surrogates import _Surrogate as _SurrogateBase
from .targets.base import Target
from .targets.curvefit import fit_target
from .targets.fit import fit_theta_auto
from .targets.geometry import distance_to_polyline

log = logging.getLogger(__name__)

INITS = ("theory", "direct", "zero")
PLACEMENTS = ("auto", "fixed", "project")
# stops that are convergence: the discrepancy level, the user's loss threshold or the paper's, or a first-order
# optimum (Levenberg-Marquardt's gradient test). A stall (rel_tol, no_decrease, max_iter) is not.
CONVERGED_STOPS = ("discrepancy", "loss_threshold", "paper_threshold", "first_order")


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
    """The paper's Algorithm 1 settings (docs/physics.md §7): Adam on 100 x the gradient, norm-clipped to 1, and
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
    gtol: float = 1e-6  # first-order test: max_j |cos(angle between r and column j of J)| <= gtol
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
    rod actually hangs in it (docs/physics.md §3); warning says what fails (None when both hold).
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
    reached: bool | None
    reach_distance: float | None
    stable: bool | None = None
    min_eigenvalue: float | None = None
    warning: str | None = None
    events: list[str] = field(default_factory=list)
    sigma_estimated: float | None = None  # sigma from the fit residuals, when the target gave none
    length: float = 1.0  # the rod length designed for
    length_source: str = "given"  # "given" or "estimated" from the points
    theta0: float = 0.0  # the clamp angle designed for
    theta0_source: str = "given"
    chosen: str = "iterate"  # what was returned: the best "iterate", the "initial" design, "theory" or "direct"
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
    """The surrogate whose parameters the optimisers move."""

    def __init__(self, surrogate: nn.Module):
        super().__init__()
        self.surrogate = surrogate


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
    def __init__(self, model: _Model, scene: Scene, s_nodes, points, s_meas, weights, gradient, options, length,
                 project: bool = False):
        self.model, self.scene, self.s_nodes = model, scene, s_nodes
        self.points, self.s_meas, self.weights = points, s_meas, weights
        self.gradient, self.options, self.length = gradient, options, length
        self.project = project  # placement "project": every point at its foot on the current deformed curve
        self.stations = s_meas.clamp(0.0, length).clone()  # the feet of the last evaluation (project)
        self.last_solution: Solution | None = None
        self.shape_guess: torch.Tensor | None = None  # (1, N) theta to start the first solve from
        self.offset = torch.zeros_like(s_nodes)[None]  # (1, N) fixed part of kappa0 (keep_remainder)
        self.iteration = 0  # set by the loops, for messages

    def tangents(self, sol: Solution, s: torch.Tensor) -> torch.Tensor:
        """(n, 2) unit tangents at s from the solution's node angles (linear interpolation)."""
        h = self.length / (sol.theta.shape[1] - 1)
        u = (s / h).clamp(0, sol.theta.shape[1] - 1 - 1e-12)
        j = u.floor().long()
        th = sol.theta[0, j] + (u - j) * (sol.theta[0, (j + 1).clamp(max=sol.theta.shape[1] - 1)] - sol.theta[0, j])
        return torch.stack((torch.cos(th), torch.sin(th)), -1)

    def _init(self):
        return self.last_solution if self.last_solution is not None else self.shape_guess

    def state_of(self, kappa: torch.Tensor, with_grad: bool = False, loss_scale: float = 1.0,
                 keep: bool = True) -> _State:
        """Solve for kappa (1, N) (warm-started), place the points, score; with_grad: backprop the loss.

        Placement "project" first solves, then moves every station to its point's foot on the new curve
        (`project_feet`), and reads the curve there: the residuals are then normal to the curve, and the loss
        is the mean squared distance from the points to the deformed rod (orthogonal distance regression).
        """
        if self.project:
            with torch.no_grad():
                _, sol = deformed_curve(kappa.detach(), self.scene, self.stations[None], gradient="autograd",
                                        options=self.options, return_solution=True, init=self._init())
            stations = project_feet(sol, self.scene.eta, self.points[None], self.stations[None])[0]
            if with_grad:
                curve, sol = deformed_curve(kappa, self.scene, stations[None], gradient=self.gradient,
                                            options=self.options, return_solution=True, init=sol)
                curve = curve[0]
            else:
                h = self.length / (sol.theta.shape[1] - 1)
                curve = hermite_curve(h, sol.x, sol.y, sol.theta, stations[None])[0]
            s_pl = stations
        else:
            s_pl = self.stations
            curve, sol = deformed_curve(kappa, self.scene, s_pl[None], gradient=self.gradient,
                                        options=self.options, return_solution=True, init=self._init())
            curve = curve[0]
        r = curve - self.points
        rss = (self.weights[:, None] * r.square()).sum()
        loss = rss / self.points.shape[0]
        if with_grad:
            (loss / loss_scale).backward()
        if keep:
            self.last_solution = sol
            if self.project:
                self.stations = s_pl.detach()
        e = float(r.detach().norm(dim=-1).mean()) / self.length
        return _State(float(loss.detach()), float(rss.detach()), e, r.detach(), curve.detach(),
                      s_pl.detach(), kappa.detach()[0], sol)

    def evaluate(self, with_grad: bool, loss_scale: float = 1.0) -> _State:
        """The surrogate's kappa0 scored by `state_of`; with_grad: backprop loss / loss_scale into phi."""
        for p in self.model.parameters():
            p.grad = None
        with torch.set_grad_enabled(with_grad):
            kappa = self.model.surrogate(self.s_nodes) + self.offset
            if not torch.isfinite(kappa).all():
                raise _Stop("nan", f"iteration {self.iteration}: the optimiser step made the surrogate's kappa0 "
                                   "non-finite")
            state = self.state_of(kappa, with_grad, loss_scale)
        grads = [p.grad for p in self.model.parameters() if p.grad is not None]
        state.grad_norm = float(torch.linalg.vector_norm(torch.cat([g.flatten() for g in grads]))) * loss_scale \
            if grads else float("nan")
        return state

    def surrogate_jacobian(self) -> torch.Tensor:
        """d kappa0(s_nodes) / d phi, (N, P_sur), in the order of surrogate.parameters()."""
        sur = self.model.surrogate
        if hasattr(sur, "basis") and len(list(sur.parameters())) == 1:  # linear in its one coefficient tensor
            return sur.basis(self.s_nodes).detach()
        params = [p for p in sur.parameters()]
        with torch.enable_grad():
            out = sur(self.s_nodes)[0]
            rows = [torch.cat([g.reshape(-1) if g is not None else torch.zeros_like(p).reshape(-1)
                               for g, p in zip(torch.autograd.grad(out[i], params, retain_graph=True,
                                                                   allow_unused=True), params)])
                    for i in range(out.shape[0])]
        return torch.stack(rows).detach()

    def jacobian(self, state: _State) -> torch.Tensor:
        """d r / d theta of shape (2n, P): d Gamma / d kappa0 (from torch) chained with d kappa0 / d phi.

        With gradient="adjoint", d Gamma / d kappa0 (2n, N) comes from `rodnet.adjoint.curve_jacobian` (one
        adjoint sweep with all cotangents). Otherwise it is forward-mode AD through `deformed_curve` along
        the P columns of d kappa0 / d phi, batched as P copies of the rod. Columns follow the order of
        `vector()`. With placement "project" each point's rows
        are projected onto the curve's normal there: a tangential move is taken up by the point's foot
        (variable projection), so only the normal part of d Gamma / d phi changes the distance.
        """
        kappa = state.kappa0[None]
        s = state.s_points[None]
        jphi = self.surrogate_jacobian()  # (N, P_sur)
        if self.gradient == "adjoint":
            jk, _ = curve_jacobian(kappa, self.scene, s, options=self.options, init=state.solution)
            jac = jk.reshape(-1, kappa.shape[1]) @ jphi
        else:
            p = jphi.shape[1]
            init = replace(state.solution, starts=state.solution.starts.expand(p, -1, -1).contiguous())
            with fwAD.dual_level():
                dual = fwAD.make_dual(kappa.expand(p, -1).contiguous(), jphi.T.contiguous())
                out = deformed_curve(dual, self.scene, s.expand(p, -1), gradient=self.gradient, options=self.options,
                                     init=init)
                tangent = fwAD.unpack_dual(out).tangent  # (P, n, 2)
            jac = tangent.reshape(p, -1).T
        if self.project:
            t = self.tangents(state.solution, state.s_points)
            nrm = torch.stack((-t[:, 1], t[:, 0]), -1)  # (n, 2)
            j3 = jac.reshape(-1, 2, jac.shape[1])
            jac = (nrm[:, :, None] * (nrm[:, :, None] * j3).sum(1, keepdim=True)).reshape(jac.shape)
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
    if placement == "scale":
        raise ValueError("placement 'scale' is gone: one fitted factor on chord-length s stalls, and from a far "
                         "start it collapses every point onto the clamp; use placement='project' (each point at "
                         "its nearest point of the rod, docs/physics.md §5), which 'auto' picks for such targets")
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


def _baseline(kind: str, target: Target, eta: float, n_nodes: int, theory_degree: int, fit) -> torch.Tensor:
    if kind == "theory":
        return theory_inverse(target, eta, degree=theory_degree, n_nodes=n_nodes)
    if kind == "direct":
        return direct_kappa0(fit, eta, n_nodes)
    return torch.zeros(n_nodes, dtype=torch.float64)


def _score(prob: _Problem, kappa0: torch.Tensor | None, kw: dict, note) -> _State | None:
    """A ready kappa0 (N,) scored like the iterates (None when it is missing or its solve fails)."""
    if kappa0 is None or not torch.isfinite(kappa0).all():
        return None
    try:
        with torch.no_grad():
            st = prob.state_of(kappa0.to(**kw)[None], keep=False)
    except (NotConvergedError, ValueError, RuntimeError) as err:
        note(f"baseline scoring failed: {err}")
        return None
    return st if bool(st.solution.converged[0]) else None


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
    keep_remainder: bool = True,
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
        placement: "auto" | "fixed" | "project" (module docstring).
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
        keep_remainder: kappa0 = surrogate(s) + (init kappa0 - the surrogate's fit of it): the detail of the
            init that the surrogate cannot follow (a corner, say) stays as a fixed offset, so iteration 0 is
            the init itself and the optimiser learns a correction. False: the surrogate's fit alone.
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
        placement = "project" if target.needs_placement else "fixed"
    n_params = sum(p.numel() for p in module.parameters())
    if target.n < n_params:
        raise ValueError(f"the target has {target.n} points but the design has {n_params} parameters "
                         f"({sur_name}); use a smaller surrogate or more points")
    events: list[str] = []

    def note(msg: str) -> None:
        events.append(msg)
        log.info(msg)

    # what the data say about the rod (docs/physics.md §5): its length and clamp angle when they are not
    # known, the noise level when it is not given, and where the points sit; one fit, reused below
    curve_fit, sigma_estimated = None, None
    length_given, theta0_given = bool(target.length_known), bool(target.theta0_known)
    if target.needs_placement or not target.theta0_known:
        curve_fit = fit_target(target)
        updates = {}
        if not target.length_known:
            updates.update(length=curve_fit.length, length_known=True)
            note(f"rod length estimated from the points: {curve_fit.length:.6g} (the polyline is "
                 f"{float(target.s[-1]):.6g} long); give the length to fix it")
        if not target.theta0_known:
            updates.update(theta0=curve_fit.theta0, theta0_known=True)
        if target.sigma is None:
            sigma_estimated = curve_fit.sigma
            note(f"sigma estimated from the fit residuals: {sigma_estimated:.3g}")
        if placement == "project":
            updates.update(s=np.minimum(np.maximum.accumulate(curve_fit.stations), curve_fit.length))
        target = replace(target, **updates)
        length = float(target.length)
        if isinstance(module, _SurrogateBase):
            module.length = length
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
    sigma = target.sigma if target.sigma is not None else sigma_estimated
    theta_fit = curve_fit
    if theta_fit is None and ("direct" in ({init, "direct"} if baselines else {init}) or branch == "target"):
        theta_fit = fit_theta_auto(target.points, target.s, length, target.theta0, target.sigma,
                                   s_is_chord=target.s_is_chord)

    # initial design: the baselines, the one we start from regressed onto the surrogate
    base = {}
    kinds = {init, "theory", "direct"} if baselines else {init}
    for kind in sorted(kinds):
        try:
            base[kind] = _baseline(kind, target, eta, n_nodes, theory_degree, theta_fit)
        except (ValueError, np.linalg.LinAlgError) as err:
            note(f"baseline {kind} failed: {err}")
            base[kind] = None
    if base.get(init) is None or not torch.isfinite(base[init]).all():
        why = next((m for m in events if m.startswith(f"baseline {init} failed")), "it is not finite")
        raise RuntimeError(f"init={init!r}: the baseline gave no finite kappa0 ({why}); try another init")
    fit_rms = module.fit(base[init].to(**kw), s_nodes)
    note(f"init={init}: surrogate {sur_name} ({n_params} parameters) fitted to the baseline kappa0, "
         f"RMS {float(fit_rms[0]):.3g} 1/m" + ("; the rest is kept as a fixed offset" if keep_remainder else ""))
    model = _Model(module).to(**kw)
    prob = _Problem(model, scene, s_nodes, points, s_meas, weights, gradient, solver_options, length,
                    project=placement == "project")
    if keep_remainder:
        with torch.no_grad():
            prob.offset = (base[init].to(**kw)[None] - module(s_nodes)).detach()
    if branch == "target":
        prob.shape_guess = torch.as_tensor(theta_fit.theta(s_nodes.cpu().numpy()), **kw)[None]

    history = {k: [] for k in ("iteration", "loss", "e", "grad_norm", "lr", "residual", "newton_iterations")}
    best: dict = {}
    callbacks = list(callbacks)
    n_pts = target.n
    target_rms = (discrepancy or 0.0) * (sigma or 0.0)
    if sigma_estimated is not None and curve_fit is not None and placement == "project":
        # an estimated sigma: stop where the smooth fit itself stands (its RMS normal residual), not at
        # sigma, which the estimate may put a little high
        # (plus 5%: the design has fewer degrees of freedom than the fit)
        target_rms = (discrepancy or 0.0) * 1.05 * math.sqrt(curve_fit.rss / max(curve_fit.n_obs, 1))
    per_point = 1 if placement == "project" else 2  # residual components per point: normal only, or both

    def record(it: int, st: _State, lr: float) -> None:
        if not (math.isfinite(st.loss) and math.isfinite(st.grad_norm)):
            raise _Stop("nan", f"non-finite loss or gradient at iteration {it} (loss {st.loss}, "
                               f"gradient norm {st.grad_norm})")
        is_best = not best or st.loss < best["state"].loss
        if is_best:
            best.update(state=st, vector=prob.vector(), iteration=it)
        sol = st.solution
        vals = dict(iteration=it, loss=st.loss, e=st.e, grad_norm=st.grad_norm, lr=lr,
                    residual=float(sol.residual[0]), newton_iterations=int(sol.iterations[0]))
        for k, v in vals.items():
            history[k].append(v)
        rec = IterationRecord(**vals, kappa0=st.kappa0.cpu().numpy(), s_nodes=s_nodes.cpu().numpy(),
                              curve=st.curve.cpu().numpy(), points=target.points, is_best=is_best)
        for cb in callbacks:
            if hasattr(cb, "on_iteration"):
                cb.on_iteration(rec)

    def check_stop(it: int, st: _State) -> None:
        rms = math.sqrt(st.rss / (per_point * n_pts))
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
    initial: dict = {}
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
        initial["state"] = state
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

    # never return a design worse than a start we computed: the best iterate, the initial design and the
    # baselines, all scored alike (same placement, same e)
    st = best["state"]
    prob.set_vector(best["vector"])
    loop_converged = stop_reason in CONVERGED_STOPS and bool(st.solution.converged[0])
    scores = {}
    if baselines:
        for kind in ("theory", "direct"):
            scores[kind] = _score(prob, base.get(kind), kw, note)
    e_theory = scores["theory"].e if scores.get("theory") is not None else None
    e_direct = scores["direct"].e if scores.get("direct") is not None else None
    chosen = "iterate"
    for name, cand in [("initial", initial.get("state")), *scores.items()]:
        if cand is not None and cand.e < st.e * (1.0 - 1e-12):
            st, chosen = cand, name
    if chosen != "iterate":
        note(f"the {chosen} design scores better (e = {st.e:.4g}) than the optimiser's best iterate "
             f"(e = {best['state'].e:.4g}); returning it")
    sol = st.solution
    rms = math.sqrt(st.rss / (per_point * n_pts))
    meets_discrepancy = target_rms > 0 and rms <= target_rms
    converged = bool(sol.converged[0]) and (meets_discrepancy or loop_converged)
    if not converged and stop_reason not in ("interrupted",):
        note(f"not converged: the stop ({stop_reason}) is neither a first-order optimum nor the discrepancy "
             f"level" + (f" (RMS residual {rms:.3g} > {target_rms:.3g})" if target_rms > 0 else ""))
    if converged and sigma and rms > 3.0 * sigma:  # stalled in a local minimum, far above the noise
        converged = False
        note(f"not converged: the optimiser stalled ({stop_reason}) with RMS residual {rms:.3g} > 3 sigma")
    # is the shape a stable equilibrium, and does the rod hang in it when loaded from scratch? (docs/physics.md §3)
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
    iterations = history["iteration"][-1] if history["iteration"] else 0
    result = DesignResult(
        kappa0=st.kappa0.cpu(), s=s_nodes.cpu(), curve=st.curve.cpu(), s_points=st.s_points.cpu(), solution=sol,
        history=history, e=st.e, e_clean=e_clean, e_init=e_init,
        e_theory=e_theory, e_direct=e_direct, loss=st.loss, iterations=iterations,
        best_iteration=best["iteration"], converged=converged, stop_reason=stop_reason, message=message,
        wall_time_s=time.perf_counter() - t_start, interrupted=interrupted, placement=placement,
        reached=reached, reach_distance=reach, stable=verdict["stable"], min_eigenvalue=verdict["min_eigenvalue"],
        warning=verdict["warning"], events=events, surrogate=sur_name, optimizer=settings.name,
        eta=eta, sigma=sigma, n_points=n_pts, n_parameters=n_params, sigma_estimated=sigma_estimated,
        length=length, length_source="given" if length_given else "estimated", theta0=float(target.theta0),
        theta0_source="given" if theta0_given else "estimated", chosen=chosen)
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
                   residual=[float(sol.residual[0])], newton_iterations=[int(sol.iterations[0])])
    return DesignResult(
        kappa0=kappa0.cpu(), s=s_nodes.cpu(), curve=curve.cpu(), s_points=s_pts.cpu(), solution=sol,
        history=history, e=e, e_clean=e_clean, e_init=e, e_theory=e if label == "theory" else None,
        e_direct=e if label == "direct" else None, loss=loss, iterations=0, best_iteration=0, converged=ok,
        stop_reason=label, message=f"{label} kappa0 scored without optimisation", interrupted=False,
        wall_time_s=time.perf_counter() - t_start, placement="fixed", reached=ok,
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

    def cosine(jac, r):
        """max_j |J_j^T W r| / (|J_j|_W |r|_W): 0 at a stationary point, scale-free (MINPACK's gtol test)."""
        r_norm = torch.sqrt((w * r.square()).sum())
        if float(r_norm) <= 1e-10 * prob.length * math.sqrt(n):  # an exact fit: the residual is round-off
            return 0.0
        g = (jac * w[:, None]).T @ r
        norms = torch.sqrt((w[:, None] * jac.square()).sum(0)) * r_norm
        return float((g.abs() / norms.clamp(min=1e-300)).max())

    def first_order(it, jac, st):
        c = cosine(jac, st.residual.reshape(-1))
        if c <= settings.gtol:
            raise _Stop("first_order", f"first-order optimum at iteration {it}: the residual is orthogonal to "
                                       f"every Jacobian column to {c:.2g} <= gtol {settings.gtol:g}")
        return c

    jac = prob.jacobian(state)
    state.grad_norm = gradient_norm(jac, state.residual.reshape(-1))
    record(0, state, lam)
    check_stop(0, state)
    first_order(0, jac, state)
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
        prev_solution, prev_stations = prob.last_solution, prob.stations
        for k in range(settings.max_tries):
            delta = torch.linalg.solve(h + lam * torch.diag(diag), -g)
            prob.set_vector(prev + delta)
            try:
                trial = prob.evaluate(with_grad=False)
            except NotConvergedError:
                prob.set_vector(prev)
                prob.last_solution, prob.stations = prev_solution, prev_stations
                lam *= settings.increase
                note(f"iteration {it}: forward solve did not converge; damping -> {lam:.3g}")
                continue
            if math.isfinite(trial.loss) and trial.loss < state.loss:
                lam = max(lam * settings.decrease, settings.min_damping)
                break
            prob.set_vector(prev)
            prob.last_solution, prob.stations = prev_solution, prev_stations
            lam *= settings.increase
        else:
            prob.set_vector(prev)
            prob.last_solution, prob.stations = prev_solution, prev_stations
            c = cosine(jac, r)
            raise _Stop("no_decrease", f"iteration {it}: no step decreased the loss with damping up to {lam:.3g}; "
                                       f"gradient cosine {c:.2g} > gtol {settings.gtol:g}, so this is a stall, "
                                       "not a first-order optimum")
        state = trial
        jac = prob.jacobian(state)
        state.grad_norm = gradient_norm(jac, state.residual.reshape(-1))
        record(it, state, lam)
        check_stop(it, state)
        first_order(it, jac, state)


__all__ = ["Adam", "Callback", "DesignResult", "GaussNewton", "INITS", "IterationRecord", "LBFGS", "OPTIMIZERS",
           "PLACEMENTS", "PaperAdam", "assess", "design"]
