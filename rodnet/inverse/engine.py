"""`design`: the one design engine, for one target or many (docs/design.md).

`design(targets, eta, ...)` runs the paper's learning framework (Sec. 4.3-4.4, Algorithm 1) for B rods at
once:
1. set-up per target (`rodnet.inverse.setup`): one smooth fit reads the data (length, clamp angle and sigma
   where they are unknown, where the points sit), the baselines (theory, direct) and the initial design;
2. one batched surrogate regressed onto the initial designs; every iteration is one batched forward solve
   and one batched Jacobian or gradient over the rods still running (`rodnet.inverse.optimizers`);
3. from a far start (init="zero" or "random"), load continuation (`Continuation`): the load ramps from 0,
   where the answer is the target's own curvature, to the full load, each level from the design of the last;
4. per rod: its own stop rule, its best iterate, and the best of {best iterate, initial design, theory,
   direct} returned (`DesignResult.chosen`; the best iterate alone with strict_method), with its verdicts
   (`rodnet.inverse.result.finish`): converged, learned_converged, stable, reached by loading.

Rods are solved in their unit frames (`rodnet.inverse.problem`), so rods of different lengths, eta and point
counts share a batch. Rods group into separate batches only where the physics or the optimiser differs:
a per-target optimiser, or tip loads on rods of different lengths (a tip force scales with 1/S).
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from dataclasses import replace

import numpy as np
import torch
from torch import nn

from ..scene import Gravity, Scene, TipFollowerForce, TipForce
from ..shooting import SolverOptions, default_segments
from ..surrogates import MLPCurvature, make_surrogate
from ..targets.base import Target
from ..threads import one_blas_thread
from .continuation import Walk, level_settings
from .optimizers import optimise
from .problem import Problem
from .result import DesignResult, DesignResults, finish
from .run import Run
from .settings import OPTIMIZERS, Continuation, GaussNewton, continuation_of
from .setup import Prepared, check_common, check_optimizer, prefit, prepare

log = logging.getLogger("rodnet.inverse")


@one_blas_thread()
def design(
    targets,
    eta,
    surrogate: str | nn.Module = "poly",
    optimizer="gauss_newton",
    init: str = "direct",
    gradient: str = "adjoint",
    max_iter: int = 100,
    loss_threshold: float = 0.0,
    rel_tol: float = 1e-9,
    discrepancy: float | None = 1.0,
    point_sigma=None,
    placement="auto",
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
    robust: bool = False,
    eta_uncertainty: float = 0.1,
    robust_points: int = 3,
    continuation="auto",
    strict_method: bool = False,
    gravity: tuple = (0.0, -1.0, 0.0),
    b2: float = 1.0,
    twist_ratio: float | None = None,
    poisson: float = 0.5,
):
    """Design kappa0 so that each rod hangs in its target's shape.

    Args:
        targets: one measured `Target`, or a sequence of them (points (n, 2), s (n,), length S, theta0, sigma).
        eta: rho*A*g / (E*I) in 1/m^3: one number, or one per target.
        surrogate: "poly" | "mlp" (built with `surrogate_options`), or a ready module with batch B (the number
            of targets); it maps s / S in [0, 1] (N,) to S kappa0 (B, N).
        optimizer: a name in OPTIMIZERS or a settings instance (`Adam`, `PaperAdam`, `LBFGS`, `GaussNewton`),
            or one per target (targets with different optimisers run as separate batches).
        init: "theory" | "direct" | "zero": the baseline kappa0 the surrogate is regressed onto first;
            "random": none, the surrogate starts from its own initial parameters drawn with `seed`.
        gradient: how first-order optimisers get d Gamma / d kappa0 (`rodnet.deformed_curve`); the
            Levenberg-Marquardt Jacobian is the tangent-linear model (`rodnet.tangent`).
        max_iter: optimiser iterations (0: the initial design alone).
        loss_threshold: stop once the loss (eq:MSE) is at or below this.
        rel_tol: stop once the best loss has improved by less than this fraction over `patience` iterations.
        discrepancy: stop once the RMS residual per coordinate <= discrepancy * sigma (the target's sigma, or
            the one estimated from its fit); None or 0 disables it.
        point_sigma: optional per-point noise levels, (n,) for one target or one array (or None) per target;
            weights w_i = (mean sigma / sigma_i)^2 (mean 1).
        placement: "auto" | "fixed" | "project" (docs/physics.md §5), or one per target.
        callbacks: objects with optional on_start(info), on_iteration(record), on_end(result), called once
            per rod (info["rod"], record.rod, result.rod say which).
        device, dtype: where and in which precision to compute.
        n_nodes: N, the solver grid; solver_options: `SolverOptions` of the forward solves.
        effects: the loads (default gravity alone); the theory and direct baselines carry them too.
        theory_degree: polynomial degree of the paper's theory baseline.
        seed: seeds the surrogate's initial parameters (every rod starts from the same ones).
        baselines: also score the theory and direct baselines (e_theory, e_direct).
        branch: "target": the first solve starts from the target's own shape (its smooth fit), so the design
            follows the equilibrium nearest the target, as the paper's BVP solves do; "loading": it starts
            cold, on the equilibrium that loading from eta = 0 reaches.
        verify: check each design with `rodnet.verify_design` (stable, reached by loading), batched.
        keep_remainder: kappa0 = surrogate(s) + (init kappa0 - the surrogate's fit of it): iteration 0 is the
            init itself and the optimiser learns a correction. False: the surrogate's fit alone.
        robust: minimise the expected loss over eta in [eta (1 - u), eta (1 + u)], u = `eta_uncertainty`, by
            Gauss-Legendre quadrature on `robust_points` (odd) nodes, all solved in the batch (docs/design.md
            §7). The result's e, curve and verdicts are at the nominal eta; its loss is the expected loss.
        continuation: "auto" (the default: `Continuation()` from init="zero" or "random", off from a baseline,
            which starts at the floor), a number of levels below the problem asked, a `Continuation`, or None
            (off): walk the load and the shape from the initial design's own, unloaded, to the problem asked,
            each level from the design of the last (docs/design.md §8). max_iter counts every level's
            iterations.
        strict_method: return the optimiser's own best iterate, never a baseline or the initial design, even
            when one scores better; converged then says whether the optimiser converged.
        gravity, b2, twist_ratio, poisson: a design in space (targets with points (n, 3), docs/physics.md §9):
            the direction of gravity in the targets' frame, B2/B1, and C/B1 (None: 1/(1 + poisson), a round
            section). Its surrogate has three outputs (kappa1, kappa2, tau), its clamp frame follows the clamp
            tangent (`rodnet.scene.frame_from_tangent`), and the result's kappa0 is u0 (N, 3). Planar targets in
            the same call are designed in the plane, in their own batch.

    Returns:
        One target: its `DesignResult`; a sequence: `DesignResults` (a list, one per target, in order).
        `design([t])[0]` equals `design(t)`. A rod whose initial design fails is reported with failed=True
        in a batch (the others are unaffected); for one target that raises RuntimeError. Ctrl-C or SIGTERM
        during the loop returns the best iterates so far with interrupted=True.
    """
    t_start = time.perf_counter()
    single = isinstance(targets, Target)
    tlist, etas, optimizers, settings, placements, sigmas = _arguments(targets, eta, optimizer, placement,
                                                                       point_sigma, surrogate)
    b = len(tlist)
    check_common(surrogate, init, gradient, max_iter, n_nodes, discrepancy, branch)
    levels = continuation_of(continuation, init)
    quadrature = robust_quadrature(eta_uncertainty, robust_points) if robust else (None, None)
    kw = dict(dtype=dtype, device=torch.device(device))

    events = [[] for _ in range(b)]

    def noter(i):
        def note(msg: str, echo: bool = True) -> None:
            """Record msg in rod i's events and log it (echo=False: at DEBUG, for a verdict that the result's
            `warning` carries and scripts/train.py's summary line prints: once on the console, not twice)."""
            events[i].append(msg)
            log.log(logging.INFO if echo else logging.DEBUG, "%s%s", f"rod {i}: " if b > 1 else "", msg)
        return note

    notes = [noter(i) for i in range(b)]
    space = _space_keys(gravity, b2, twist_ratio, poisson)
    if space["gravity"] != (0.0, -1.0, 0.0) and any(t.dim == 2 for t in tlist):
        raise ValueError(f"gravity {space['gravity']} is for targets in space: a planar target is designed with "
                         "gravity along -y (its baselines assume it); give its points in three coordinates")
    fits: dict = {}  # one fit per distinct measurement (a grid reuses its points over eta)
    prefit(tlist, etas, init, baselines, branch, theory_degree, n_nodes, fits, effects)
    prepared = [prepare(t, float(etas[i]), init, placements[i], sigmas[i], baselines, theory_degree, n_nodes,
                        discrepancy, branch, notes[i], optimizers[i], fits, effects, space)
                for i, t in enumerate(tlist)]
    if single and prepared[0].error:
        raise RuntimeError(prepared[0].error)

    # batches: one per optimiser, and per rod length where tip loads make the scaled loads differ
    scaled_loads = any(isinstance(e, (TipForce, TipFollowerForce)) for e in effects)
    groups: dict = {}
    for i, p in enumerate(prepared):
        key = (settings[i], p.length if scaled_loads else None, p.target.dim)
        groups.setdefault(key, []).append(i)
    results: list[DesignResult | None] = [None] * b
    state = dict(interrupted=False)
    for (st, _, dim), idx in groups.items():
        sur = surrogate if not isinstance(surrogate, nn.Module) else _rows_of(surrogate, idx, b)
        out = _design_group([prepared[i] for i in idx], idx, st, sur, surrogate_options, seed, gradient,
                            max_iter, loss_threshold, rel_tol, discrepancy, callbacks, kw, n_nodes,
                            solver_options, effects, verify, keep_remainder, baselines, init, notes, state,
                            quadrature, levels, bool(strict_method), space if dim == 3 else None)
        for i, r in zip(idx, out):
            r.events = events[i]
            results[i] = r
    wall = time.perf_counter() - t_start
    if single and results[0].failed:
        raise RuntimeError(f"the initial design (init={init!r}) has no converged forward solve: "
                           f"{results[0].message}")
    if single:
        results[0].wall_time_s = wall
        return results[0]
    out = DesignResults(results)
    out.wall_time_s = wall
    return out


def _arguments(targets, eta, optimizer, placement, point_sigma, surrogate) -> tuple:
    """`design`'s per-target arguments, checked and spread over the B targets: the targets (a list), eta, the
    optimiser names or settings and their settings instances, the placements and the point sigmas, one each."""
    single = isinstance(targets, Target)
    tlist = [targets] if single else list(targets) if isinstance(targets, (list, tuple)) else None
    if not tlist:
        raise ValueError(f"targets must be a Target or a non-empty sequence of Target, got {type(targets).__name__}")
    b = len(tlist)
    etas = _per_target("eta", eta, b)
    optimizers = _per_target("optimizer", optimizer, b, scalar=lambda v: isinstance(v, (str, *OPTIMIZERS.values())))
    placements = _per_target("placement", placement, b, scalar=lambda v: isinstance(v, str))
    sigmas = [point_sigma] if single else (list(point_sigma) if point_sigma is not None else [None] * b)
    if len(sigmas) != b:
        raise ValueError(f"point_sigma must give one entry per target ({b}), got {len(sigmas)}")
    for o in optimizers:
        check_optimizer(o)
    settings = [OPTIMIZERS[o]() if isinstance(o, str) else o for o in optimizers]
    for i, t in enumerate(tlist):
        if not isinstance(t, Target):
            raise ValueError(f"targets[{i}] must be a rodnet.targets.Target, got {type(t).__name__}")
    if isinstance(surrogate, nn.Module) and getattr(surrogate, "batch", 1) != b:
        raise ValueError(f"a ready surrogate must have batch = the number of targets ({b}), got "
                         f"{getattr(surrogate, 'batch', 1)}")
    return tlist, etas, optimizers, settings, placements, sigmas


def _space_keys(gravity, b2, twist_ratio, poisson) -> dict:
    """The spatial rod's keys, checked by `Scene` (gravity a direction, b2 > 0, poisson in (-1, 0.5])."""
    scene = Scene(gravity=tuple(float(v) for v in gravity), b2=b2, twist_ratio=twist_ratio, poisson=poisson)
    return dict(gravity=scene.gravity_direction, b2=float(scene.b2), twist_ratio=scene.effective_twist_ratio)


def robust_quadrature(eta_uncertainty: float, points: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Gauss-Legendre factors 1 + u x_k on [1 - u, 1 + u] and weights (summing to 1) for the robust design."""
    if isinstance(eta_uncertainty, bool) or not isinstance(eta_uncertainty, (int, float)) \
            or not 0.0 < float(eta_uncertainty) < 1.0:
        raise ValueError(f"eta_uncertainty must be a relative half-width in (0, 1) for a robust design, got "
                         f"{eta_uncertainty!r}")
    if isinstance(points, bool) or not isinstance(points, int) or points < 3 or points % 2 == 0:
        raise ValueError(f"robust_points must be an odd integer >= 3 (the nominal eta is the middle node), got "
                         f"{points!r}")
    x, w = np.polynomial.legendre.leggauss(points)
    return (torch.from_numpy(1.0 + float(eta_uncertainty) * x), torch.from_numpy(w / w.sum()))


def _per_target(name: str, value, b: int, scalar=None):
    is_scalar = scalar(value) if scalar else (isinstance(value, (int, float)) and not isinstance(value, bool))
    if is_scalar:
        values = [value] * b
    else:
        try:
            values = list(np.asarray(value).reshape(-1)) if scalar is None else list(value)
        except TypeError:
            raise ValueError(f"{name} must be one value or one per target ({b}), got {value!r}") from None
        if len(values) != b:
            raise ValueError(f"{name} must be one value or one per target ({b}), got {len(values)}")
    if name == "eta":
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                    or not math.isfinite(float(v)) or float(v) < 0:
                raise ValueError(f"eta must be a finite number >= 0 (or one per target), got {v!r}")
        values = [float(v) for v in values]
    return values


def _rows_of(module: nn.Module, idx: list[int], b: int) -> nn.Module:
    """The rods idx of a ready batched surrogate (all of it when idx is every rod)."""
    if idx == list(range(b)):
        return module
    raise ValueError("a ready surrogate cannot be split over batches with different optimisers or tip-loaded "
                     "lengths; pass one optimiser, or make the surrogate by name")


def _surrogate(name_or_module, b: int, options: dict | None, seed: int, kappa: torch.Tensor, s_nodes, kw,
               regress: bool = True):
    """The batched surrogate, regressed onto kappa (B, N) (unit frame; in space u0 (B, N, 3), and the surrogate
    has three outputs). Returns (module, name, fit RMS). regress False (init="random"): its own seeded initial
    parameters, the same for every rod."""
    components = 1 if kappa.ndim == 2 else 3
    if isinstance(name_or_module, nn.Module):
        if getattr(name_or_module, "components", 1) != components:
            raise ValueError(f"a ready surrogate for {'space' if components == 3 else 'the plane'} must have "
                             f"components={components}, got {getattr(name_or_module, 'components', 1)}")
        module = name_or_module.to(**kw)
        if hasattr(module, "length"):
            module.length = 1.0
        if not regress and hasattr(module, "reset_parameters"):
            module.reset_parameters(torch.Generator().manual_seed(seed))
        rms = module.fit(kappa, s_nodes) if regress else _rms(module(s_nodes) - kappa)
        return module, type(module).__name__, rms
    params = dict(options or {})
    params["length"] = 1.0
    if components == 3:
        params["components"] = 3
    if name_or_module == "mlp":
        # every rod starts from the same seeded weights and is regressed alone, so a rod's start does not
        # depend on the batch
        singles = []
        for i in range(b):
            one = MLPCurvature(batch=1, generator=torch.Generator(), **params).to(**kw)
            one.reset_parameters(torch.Generator().manual_seed(seed))  # drawn in kw's dtype, not torch's default
            if regress:
                one.fit(kappa[i:i + 1], s_nodes)
            singles.append(one)
        module = MLPCurvature(batch=b, **params).to(**kw)
        with torch.no_grad():
            for p, parts in zip(module.parameters(), zip(*[list(m.parameters()) for m in singles])):
                p.copy_(torch.cat(parts))
        return module, "mlp", _rms(module(s_nodes) - kappa)
    module = make_surrogate(name_or_module, batch=b, **params).to(**kw)
    if not regress:
        one = make_surrogate(name_or_module, batch=1, **params).to(**kw)
        one.reset_parameters(torch.Generator().manual_seed(seed))
        with torch.no_grad():
            for p, q in zip(module.parameters(), one.parameters()):
                p.copy_(q.expand_as(p))
    rms = module.fit(kappa, s_nodes) if regress else _rms(module(s_nodes) - kappa)
    return module, name_or_module, rms


def _rms(diff: torch.Tensor) -> torch.Tensor:
    """(B,) the RMS of each rod's difference (B, N) or (B, N, 3)."""
    return diff.detach().square().flatten(1).mean(-1).sqrt()


def _scaled_effects(effects, length: float) -> tuple:
    """The loads in the unit frame of a rod of length S: forces in rod weights / S."""
    out = []
    for e in effects:
        if isinstance(e, TipForce):
            e = TipForce(e.fx / length, e.fy / length, e.fz / length)
        elif isinstance(e, TipFollowerForce):
            e = TipFollowerForce(e.tension / length)
        out.append(e)
    return tuple(out)


def _design_group(prep: list[Prepared], rods: list[int], settings, surrogate, surrogate_options, seed, gradient,
                  max_iter, loss_threshold, rel_tol, discrepancy, callbacks, kw, n_nodes, solver_options, effects,
                  verify, keep_remainder, baselines, init, notes, flags, quadrature=(None, None),
                  continuation: Continuation | None = None, strict_method: bool = False,
                  space: dict | None = None) -> list[DesignResult]:
    t_start = time.perf_counter()
    b = len(prep)
    notes = [notes[r] for r in rods]
    lengths = torch.tensor([p.length for p in prep], **kw)
    s_nodes = torch.linspace(0.0, 1.0, n_nodes, **kw)
    n_max = max(p.target.n for p in prep)
    dim = prep[0].target.dim
    points = torch.zeros(b, n_max, dim, **kw)
    weights = torch.zeros(b, n_max, **kw)
    stations = torch.zeros(b, n_max, **kw)
    for i, p in enumerate(prep):
        n = p.target.n
        points[i, :n] = torch.as_tensor(p.target.points, **kw) / p.length
        weights[i, :n] = torch.as_tensor(p.weights, **kw)
        stations[i, :n] = torch.as_tensor(p.target.s, **kw).clamp(0.0, p.length) / p.length
    failed = torch.tensor([p.error is not None for p in prep])
    for i in failed.nonzero().flatten().tolist():
        notes[i](prep[i].error)
    tail = () if dim == 2 else (3,)
    kappa_init = torch.stack([(p.base[p.init] if p.error is None else torch.zeros(n_nodes, *tail,
                                                                                 dtype=torch.float64))
                              .to(**kw) * p.length for p in prep])
    guess = None
    if all(p.guess is not None for p in prep):
        guess = torch.stack([torch.as_tensor(p.guess, **kw) for p in prep])
        if dim == 3:  # frames and moments at the nodes: a moment in the unit frame is m / S^2
            guess[..., 9:] /= lengths[:, None, None] ** 2
    module, sur_name, fit_rms = _surrogate(surrogate, b, surrogate_options, seed, kappa_init, s_nodes, kw,
                                           regress=init != "random")
    n_params = sum(p.numel() for p in module.parameters()) // b
    # residuals a point: 2 in the plane (the normal one alone with placement project, counted as 1 x n here as
    # before), the 2 normal ones in space
    too_few = [i for i, p in enumerate(prep) if p.target.n * (dim - 1) < n_params and isinstance(settings, GaussNewton)]
    if too_few:
        raise ValueError(f"targets {[rods[i] for i in too_few][:10]} have fewer points than the design's "
                         f"{n_params} parameters ({sur_name}); Levenberg-Marquardt needs at least as many points: "
                         "use a smaller surrogate, more points, or a first-order optimiser")
    for i in range(b):
        notes[i](f"init={init}: surrogate {sur_name} ({n_params} parameters) fitted to the baseline kappa0, RMS "
                 f"{float(fit_rms[i]) / prep[i].length:.3g} 1/m"
                 + ("; the rest is kept as a fixed offset" if keep_remainder else ""))
    with torch.no_grad():
        offset = ((kappa_init - module(s_nodes)).detach() if keep_remainder and init != "random"
                  else torch.zeros_like(kappa_init))
    eta_unit = torch.tensor([p.eta * p.length ** 3 for p in prep], **kw)
    opts = solver_options or SolverOptions()
    if opts.segments is None:  # one segment count for every solve of the batch: warm starts need the same K
        top = float(eta_unit.max()) * (1.0 if quadrature[0] is None else float(quadrature[0].max()))
        segments = default_segments(top, 1.0, n_nodes - 1, batch=b, method=opts.method)
        if dim == 3 and opts.method == "rk4":
            # the spatial right-hand side is some forty small tensor operations, so a solve is bound by the RK4
            # steps a segment runs in series: two a segment halve a design's time against the plane's layout
            # (docs/results/design_space.md)
            segments = max(segments, math.ceil((n_nodes - 1) / 2))
        opts = replace(opts, segments=segments)
    frames = None if dim == 2 else torch.stack([torch.as_tensor(p.clamp_frame, **kw) for p in prep])
    prob = Problem(module, s_nodes, points, weights, stations, torch.tensor([p.placement == "project" for p in prep]),
                   eta_unit, torch.tensor([p.target.theta0 for p in prep], **kw),
                   _scaled_effects(effects, float(lengths[0])), opts, gradient, offset, guess, *quadrature,
                   frames=frames, space=space)
    target_rms = torch.tensor([p.target_rms / p.length for p in prep], **kw)
    run = Run(prob, settings, lengths, target_rms, max_iter, loss_threshold, rel_tol, discrepancy, callbacks,
              [p.target.points for p in prep], notes,
              sigma=torch.tensor([(p.sigma or 0.0) / p.length for p in prep], **kw))
    for i, p in enumerate(prep):
        info = dict(target=p.target.name, eta=p.eta, sigma=p.sigma, n_points=p.target.n, surrogate=sur_name,
                    optimizer=settings.name, n_parameters=n_params, init=init, gradient=gradient,
                    placement=p.placement, max_iter=max_iter, s_nodes=(s_nodes * p.length).cpu().numpy(),
                    points=p.target.points, length=p.length, theta0=float(p.target.theta0), rod=rods[i], dim=dim,
                    clamp_frame=None if p.clamp_frame is None else np.asarray(p.clamp_frame))
        for cb in callbacks:
            if hasattr(cb, "on_start"):
                cb.on_start(info)

    everyone = torch.arange(b)
    first_order = not isinstance(settings, GaussNewton)
    state0 = prob.score(everyone, with_grad=first_order)
    run.begin(state0)
    for i in failed.nonzero().flatten().tolist():
        run.reason[i], run.message[i], run.active[i] = "init_failed", prep[i].error, False
    live = everyone[state0.ok & ~failed]
    run.record(0, state0.rows(live), settings.damping if isinstance(settings, GaussNewton) else settings.lr,
               grad_norm=None if state0.grad is None else torch.linalg.vector_norm(state0.grad[live], dim=1),
               emit=first_order)
    run.check(0, state0.rows(live, solution=False), rules="all" if first_order else "level")
    if not first_order:  # Levenberg-Marquardt emits the rods still running after their first Jacobian
        run.emit(live[~run.active[live]])
    old_handler = None
    if threading.current_thread() is threading.main_thread():
        def on_sigterm(signum, frame):
            raise KeyboardInterrupt("SIGTERM")

        old_handler = signal.signal(signal.SIGTERM, on_sigterm)
    walk = Walk(prob, run, state0, continuation, max_iter, first_order, notes)
    it = 0
    try:
        if flags["interrupted"]:
            run.stop(run.active_idx().tolist(), "interrupted", "interrupted before this batch started")
        for k, t in enumerate(walk.levels):
            if t < 1.0 and max_iter - it <= 1:
                continue
            walk.enter(t, it)
            run.max_iter = max_iter if t == 1.0 else min(max_iter - 1, it + continuation.budget(max_iter))
            it = max(it, optimise(level_settings(settings, k, t == 1.0), prob, run, start=it, memory=walk.memory))
    except KeyboardInterrupt as err:
        flags["interrupted"] = True
        run.stop(run.active_idx().tolist(), "interrupted", f"interrupted ({err or 'KeyboardInterrupt'})")
        if run.load < 1.0:  # the best iterates are designs for a level below the problem asked
            run.best.s.ok[walk.rods] = False
    finally:
        if old_handler is not None:
            signal.signal(signal.SIGTERM, old_handler)
        walk.restore()
        run.max_iter = max_iter
    return finish(prep, rods, prob, run, settings, sur_name, n_params, guess, baselines, init, keep_remainder,
                  verify, t_start, flags["interrupted"], strict_method, len(walk.levels) - 1)


__all__ = ["design", "robust_quadrature"]
