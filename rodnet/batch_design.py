"""Inverse design of many targets at once: batched Levenberg-Marquardt on one PolynomialCurvature(batch=B).

`design_batch(targets, etas)` does for B targets what `rodnet.design(target, eta, optimizer="gauss_newton",
surrogate="poly", init="direct", branch="target", placement="fixed")` does for one, but every forward solve
and every Jacobian is one batched call over the rods still running:

1. init: the direct statics inverse per target (numpy, cheap), regressed onto the Legendre surrogate;
   the first solve starts from each target's fitted theta(s) (the shape guess of design's branch="target");
2. per iteration: ONE `curve_jacobian` call for all active rods (d Gamma / d kappa0, chained with the
   Legendre basis), then damped normal equations per rod, solved batched; trial steps are solved batched
   over the rods that still look for an accepted step, each rod with its own damping lambda;
3. per-rod stop: the discrepancy principle (RMS residual per coordinate <= discrepancy * sigma, with each
   target's own sigma), rel_tol on the best loss, no_decrease (max_tries rejected steps), max_iter.

Why padding: targets may have different numbers of points. They are padded to the largest n with weight 0
(the paper's grid has 101 points each, so nothing is padded there).

A rod whose forward solve fails (at the start, or in a Jacobian re-solve) is kept, marked failed, and
reported with its last good iterate; it is never dropped. Placement is "fixed" (the target's s_i are taken
as arc lengths): use `rodnet.design` with placement "scale" for chord-length targets.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields, replace

import numpy as np
import torch
import torch.autograd.forward_ad as fwAD

from .adjoint import curve_jacobian
from .baselines import direct_inverse, theory_inverse
from .gradients import NotConvergedError, deformed_curve, hermite_curve
from .inverse_design import CONVERGED_STOPS, GaussNewton
from .scene import Scene
from .shooting import Solution, SolverOptions, default_segments, solve
from .surrogates import PolynomialCurvature
from .targets.base import Target
from .targets.fit import fit_theta_auto, fit_theta_positions, tangent_angles
from .targets.geometry import distance_to_polyline


@dataclass
class BatchResult:
    """Per-target outcome of `design_batch`; list fields have one entry per target, in input order.

    kappa0 (B, N) on the nodes s (N,); e the paper's metric against the measured points, e_clean the mean
    distance from the clean points to the deformed curve / S (None without clean points); e_theory, e_direct
    the baselines' scores (None when not asked for or their forward solve failed); failed: a forward solve
    failed for that rod (its e is then of its last converged iterate, or nan if it never had one).
    """

    kappa0: torch.Tensor
    s: torch.Tensor
    e: list[float]
    e_clean: list[float | None]
    e_init: list[float]
    e_theory: list[float | None]
    e_direct: list[float | None]
    loss: list[float]
    iterations: list[int]
    converged: list[bool]
    failed: list[bool]
    stop_reason: list[str]
    wall_time_s: float
    baseline_time_s: float

    @property
    def n_failed(self) -> int:
        return sum(self.failed)

    def rows(self) -> list[dict]:
        """One dict per target (for tables and CSV)."""
        keys = ("e", "e_clean", "e_init", "e_theory", "e_direct", "loss", "iterations", "converged", "failed",
                "stop_reason")
        return [{k: getattr(self, k)[i] for k in keys} for i in range(len(self.e))]


def _take(sol: Solution, idx: torch.Tensor) -> Solution:
    """The rods idx of a batched Solution (s is shared)."""
    return Solution(**{f.name: getattr(sol, f.name) if f.name == "s" else getattr(sol, f.name)[idx]
                       for f in fields(sol)})


def _put(sol: Solution, idx: torch.Tensor, sub: Solution) -> Solution:
    """A copy of sol with rods idx replaced by sub's rods."""
    out = {}
    for f in fields(sol):
        v = getattr(sol, f.name)
        if f.name != "s":
            v = v.clone()
            v[idx] = getattr(sub, f.name).to(v.dtype)
        out[f.name] = v
    return Solution(**out)


def _forward_jacobian(kappa, basis, scene, s, options, sol) -> torch.Tensor:
    """d Gamma(s_i) / d coef (b, 2n, P) by forward-mode AD through the implicit solve, P copies per rod."""
    b, p = kappa.shape[0], basis.shape[1]
    rep = torch.arange(b).repeat_interleave(p)
    big = Scene(eta=scene.eta[rep], length=scene.length, theta0=scene.theta0[rep])
    tangent = basis.T.repeat(b, 1).contiguous()  # (b P, N): column k of rod r at row r P + k
    with fwAD.dual_level():
        dual = fwAD.make_dual(kappa[rep].contiguous(), tangent)
        out = deformed_curve(dual, big, s[rep], gradient="autograd", options=options, init=_take(sol, rep))
        jt = fwAD.unpack_dual(out).tangent  # (b P, n, 2)
    return jt.reshape(b, p, -1).transpose(1, 2).detach()


def _check(targets, etas, degree, n_nodes, max_iter):
    if not isinstance(targets, (list, tuple)) or not targets:
        raise ValueError(f"targets must be a non-empty list of Target, got {type(targets).__name__}")
    for i, t in enumerate(targets):
        if not isinstance(t, Target):
            raise ValueError(f"targets[{i}] must be a rodnet.targets.Target, got {type(t).__name__}")
    etas = np.asarray(etas, dtype=float).reshape(-1)
    if etas.shape != (len(targets),) or not np.isfinite(etas).all() or (etas < 0).any():
        raise ValueError(f"etas must be {len(targets)} finite numbers >= 0 (one per target), got shape "
                         f"{etas.shape}")
    chord = [i for i, t in enumerate(targets) if t.s_is_chord and t.sigma]
    if chord:
        raise ValueError(f"targets {chord[:10]} carry chord-length s of noisy points; design_batch uses placement "
                         f"'fixed' (s as arc lengths): use rodnet.design (placement 'project') for them")
    lengths = {float(t.length) for t in targets}
    if len(lengths) != 1:
        raise ValueError(f"all targets must share one rod length (one surrogate basis), got {sorted(lengths)}")
    if isinstance(degree, bool) or not isinstance(degree, int) or degree < 0:
        raise ValueError(f"degree must be an integer >= 0, got {degree!r}")
    small = [i for i, t in enumerate(targets) if t.n < degree + 1]
    if small:
        raise ValueError(f"targets {small[:10]} have fewer points than the {degree + 1} parameters")
    if isinstance(n_nodes, bool) or not isinstance(n_nodes, int) or n_nodes < 4:
        raise ValueError(f"n_nodes must be an integer >= 4, got {n_nodes!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 0:
        raise ValueError(f"max_iter must be an integer >= 0, got {max_iter!r}")
    return etas, lengths.pop()


def design_batch(
    targets: list[Target],
    etas,
    degree: int = 14,
    n_nodes: int = 201,
    max_iter: int = 50,
    discrepancy: float | None = 1.0,
    rel_tol: float = 1e-9,
    settings: GaussNewton = GaussNewton(),
    solver_options: SolverOptions | None = None,
    baselines: bool = False,
    theory_degree: int = 11,
    jacobian: str = "adjoint",
    fit_degree: int | None = None,
    dtype: torch.dtype = torch.float64,
) -> BatchResult:
    """Design kappa0 for B targets at once (module docstring).

    Args:
        targets: B `Target`s sharing one rod length S (points (n_b, 2), s (n_b,) as arc lengths, theta0, sigma).
        etas: (B,) stiffness ratios rho*A*g / (E*I), one per target.
        degree: Legendre degree of the curvature surrogate (degree + 1 parameters per rod).
        n_nodes: N, the solver grid; solver_options: `SolverOptions` of every forward solve.
        max_iter: Levenberg-Marquardt iterations per rod.
        discrepancy: stop a rod once its RMS residual per coordinate <= discrepancy * its target's sigma
            (when sigma > 0); None or 0 disables it.
        rel_tol: stop a rod once an accepted step lowers its loss by less than this fraction.
        settings: `GaussNewton` damping schedule (initial lambda, increase, decrease, max_tries).
        baselines: also score the theory and direct inverses (one batched cold solve each).
        theory_degree: polynomial degree of the theory baseline.
        jacobian: "adjoint": d Gamma / d kappa0 by one adjoint sweep with all 2n cotangents per rod
            (`curve_jacobian`, what `rodnet.design` uses); "forward": forward-mode AD along the P basis
            columns, batched as P copies of each rod (cheaper when P << 2n, the same derivative to ~1e-6).
        fit_degree: None: theta(s) for the direct init and the shape guess is `fit_theta_auto` (degree from
            the noise, as `rodnet.design`); an integer: a fixed-degree `fit_theta_positions` started from raw
            (unsmoothed) tangent angles, much cheaper, for speed when that degree is known to suffice.

    Returns:
        `BatchResult` with one entry per target, in order; wall_time_s covers the whole call.
    """
    t_start = time.perf_counter()
    if jacobian not in ("adjoint", "forward"):
        raise ValueError(f"jacobian must be 'adjoint' or 'forward', got {jacobian!r}")
    etas, length = _check(targets, etas, degree, n_nodes, max_iter)
    b = len(targets)
    kw = dict(dtype=dtype)
    s_nodes = torch.linspace(0.0, length, n_nodes, **kw)
    h = length / (n_nodes - 1)
    n_max = max(t.n for t in targets)
    points = torch.zeros(b, n_max, 2, **kw)
    s_pts = torch.zeros(b, n_max, **kw)
    weights = torch.zeros(b, n_max, **kw)
    for i, t in enumerate(targets):
        points[i, :t.n] = torch.as_tensor(t.points, **kw)
        s_pts[i, :t.n] = torch.as_tensor(t.s, **kw).clamp(0.0, length)
        weights[i, :t.n] = 1.0
    n_pts = weights.sum(1)  # (B,)
    sigma = torch.tensor([t.sigma or 0.0 for t in targets], **kw)
    target_rms = (discrepancy or 0.0) * sigma
    scene = Scene(eta=torch.as_tensor(etas, **kw), length=length,
                  theta0=torch.tensor([float(t.theta0) for t in targets], **kw))

    def sub_scene(idx):
        return Scene(eta=scene.eta[idx], length=length, theta0=scene.theta0[idx])

    # initial design: direct inverse per target, regressed onto the Legendre basis; shape guesses
    failed = torch.zeros(b, dtype=torch.bool)
    reason = ["running"] * b
    kappa_init = torch.zeros(b, n_nodes, **kw)
    guess = torch.zeros(b, n_nodes, **kw)
    fits = {}  # one theta fit per distinct measurement (a grid reuses the points across eta)
    for i, t in enumerate(targets):
        try:
            key = (t.points.tobytes(), t.s.tobytes(), float(t.theta0), t.sigma)
            if key not in fits:
                fits[key] = (fit_theta_auto(t.points, t.s, length, t.theta0, t.sigma, s_is_chord=False)
                             if fit_degree is None else
                             fit_theta_positions(t.points, t.s, length, fit_degree, t.theta0,
                                                 angles=tangent_angles(t.points, t.s, t.theta0, smooth=False)))
            fit = fits[key]
            kappa_init[i] = direct_inverse(t, float(etas[i]), n_nodes=n_nodes, fit=fit).to(**kw)
            guess[i] = torch.as_tensor(fit.theta(s_nodes.numpy()), **kw)
        except (ValueError, np.linalg.LinAlgError):
            failed[i], reason[i] = True, "init_failed"
        if not (torch.isfinite(kappa_init[i]).all() and torch.isfinite(guess[i]).all()):
            failed[i], reason[i] = True, "init_failed"
            kappa_init[i], guess[i] = 0.0, float(t.theta0)
    sur = PolynomialCurvature(batch=b, degree=degree, length=length).to(**kw)
    sur.fit(kappa_init, s_nodes)
    basis = sur.basis(s_nodes).detach()  # (N, P)
    coef = sur.coef.detach().clone()  # (B, P)

    def evaluate(c, idx, init):
        """Solve rods idx with coefficients c (b', P): solution, curve (b', n, 2), residual, rss, loss, e."""
        sol = solve(c @ basis.T, sub_scene(idx), options=solver_options, init=init)
        curve = hermite_curve(h, sol.x, sol.y, sol.theta, s_pts[idx])
        r = (curve - points[idx]) * weights[idx, :, None]
        rss = r.square().sum((1, 2))
        e = r.norm(dim=-1).sum(1) / n_pts[idx] / length
        return sol, r, rss, rss / n_pts[idx], e

    # one segment count K for every solve: the default K depends on the batch size, and a warm start from a
    # Solution with another K is silently dropped (a cold solve by continuation, slower, maybe another branch)
    opts = solver_options or SolverOptions()
    if opts.segments is None:
        opts = replace(opts, segments=default_segments(float(etas.max()), length, n_nodes - 1, batch=b))
    solver_options = opts
    everyone = torch.arange(b)
    sol, resid, rss, loss, e = evaluate(coef, everyone, guess)
    bad = ~sol.converged | ~torch.isfinite(loss)
    for i in bad.nonzero().flatten().tolist():
        if not failed[i]:
            failed[i], reason[i] = True, "forward_failed"
    e_init = torch.where(bad, torch.full_like(e, math.nan), e)
    e, loss, rss = e_init.clone(), torch.where(bad, math.nan, loss), torch.where(bad, math.nan, rss)
    iters = torch.zeros(b, dtype=torch.long)
    lam = torch.full((b,), settings.damping, **kw)
    active = ~failed

    def check_stop(idx, it, old_loss):
        """Per-rod stopping rules, after iteration it (old_loss: loss before the accepted step, or None)."""
        for i in idx.tolist():
            rms = math.sqrt(float(rss[i]) / (2 * float(n_pts[i])))
            if target_rms[i] > 0 and rms <= float(target_rms[i]):
                reason[i] = "discrepancy"
            elif old_loss is not None and rel_tol > 0 and float(old_loss[i] - loss[i]) <= rel_tol * float(old_loss[i]):
                reason[i] = "rel_tol"
            elif it >= max_iter:
                reason[i] = "max_iter"
            else:
                continue
            active[i] = False

    check_stop(active.nonzero().flatten(), 0, None)
    it = 0
    while active.any():
        it += 1
        idx = active.nonzero().flatten()
        sub = _take(sol, idx)
        bsz, nq = idx.numel(), n_max
        try:
            if jacobian == "adjoint":
                jk, _ = curve_jacobian(coef[idx] @ basis.T, sub_scene(idx), s_pts[idx], options=solver_options,
                                       init=sub)
                jac = jk.reshape(bsz, 2 * nq, n_nodes) @ basis  # (b', 2n, P)
            else:
                jac = _forward_jacobian(coef[idx] @ basis.T, basis, sub_scene(idx), s_pts[idx], solver_options, sub)
        except NotConvergedError as err:  # a warm-started re-solve failed: mark those rods, go on
            conv = err.solution.converged
            if conv.shape[0] != bsz:  # forward mode: P copies per rod
                conv = conv.view(bsz, -1).all(1)
            for j in (~conv).nonzero().flatten().tolist():
                i = int(idx[j])
                failed[i], reason[i], active[i] = True, "forward_failed", False
            it -= 1
            continue
        w = weights[idx].repeat_interleave(2, dim=1)  # (b', 2n)
        r = resid[idx].reshape(bsz, -1)
        jw = jac * w[..., None]
        # first-order test, as rodnet.design's: max_j |cos(r, J_j)| <= gtol (or a residual at round-off)
        r_norm = torch.sqrt((w * r.square()).sum(1))
        cos = ((jw.transpose(1, 2) @ r[..., None])[..., 0].abs()
               / (torch.sqrt((w[..., None] * jac.square()).sum(1)) * r_norm[:, None]).clamp(min=1e-300)).amax(1)
        exact = r_norm <= 1e-10 * length * torch.sqrt(n_pts[idx].to(r.dtype))
        stationary = exact | (cos <= settings.gtol)
        if stationary.any():
            for j in stationary.nonzero().flatten().tolist():
                i = int(idx[j])
                reason[i], active[i] = "first_order", False
            it -= 1
            continue
        hess = jac.transpose(1, 2) @ jw  # (b', P, P)
        grad = (jw.transpose(1, 2) @ r[..., None])[..., 0]  # (b', P)
        diag = hess.diagonal(dim1=1, dim2=2)
        diag = torch.maximum(diag, 1e-12 * diag.amax(1, keepdim=True))
        old_loss = loss.clone()
        pending = torch.ones(bsz, dtype=torch.bool)
        for _ in range(settings.max_tries):
            pj = pending.nonzero().flatten()
            if pj.numel() == 0:
                break
            pi = idx[pj]
            a = hess[pj] + lam[pi, None, None] * torch.diag_embed(diag[pj])
            delta = torch.linalg.solve(a, -grad[pj])
            trial = coef[pi] + delta
            t_sol, t_r, t_rss, t_loss, t_e = evaluate(trial, pi, _take(sol, pi))
            ok = t_sol.converged & torch.isfinite(t_loss) & (t_loss < loss[pi])
            lam[pi] = torch.where(ok, torch.clamp(lam[pi] * settings.decrease, min=settings.min_damping),
                                  lam[pi] * settings.increase)
            if ok.any():
                acc = pi[ok]
                coef[acc] = trial[ok]
                sol = _put(sol, acc, _take(t_sol, ok.nonzero().flatten()))
                resid[acc], rss[acc], loss[acc], e[acc] = t_r[ok], t_rss[ok], t_loss[ok], t_e[ok]
                iters[acc] = it
                pending[pj[ok]] = False
        for j in pending.nonzero().flatten().tolist():
            i = int(idx[j])
            reason[i], active[i] = "no_decrease", False
        done = idx[~pending]
        check_stop(done, it, old_loss)

    # outcome: e_clean on the 16x refined curve, convergence verdicts, baselines
    fine = torch.linspace(0.0, length, 16 * (n_nodes - 1) + 1, **kw)[None].expand(b, -1)
    dense = hermite_curve(h, sol.x, sol.y, sol.theta, fine).numpy()
    e_clean, converged = [], []
    for i, t in enumerate(targets):
        e_clean.append(None if t.clean is None or not math.isfinite(float(e[i]))
                       else float(distance_to_polyline(t.clean, dense[i]).mean() / length))
        rms = math.sqrt(float(rss[i]) / (2 * float(n_pts[i]))) if math.isfinite(float(rss[i])) else math.inf
        ok = not bool(failed[i]) and reason[i] in CONVERGED_STOPS
        if ok and t.sigma and rms > 3.0 * t.sigma:  # stalled in a local minimum, far above the noise
            ok = False
        converged.append(ok)
    t_base = time.perf_counter()
    e_theory, e_direct = [None] * b, [None] * b
    if baselines:
        kth = torch.zeros(b, n_nodes, **kw)
        th_ok = torch.ones(b, dtype=torch.bool)
        for i, t in enumerate(targets):
            try:
                kth[i] = theory_inverse(t, float(etas[i]), degree=theory_degree, n_nodes=n_nodes).to(**kw)
            except (ValueError, np.linalg.LinAlgError):
                th_ok[i] = False
            th_ok[i] &= bool(torch.isfinite(kth[i]).all())
        kth[~th_ok] = 0.0
        direct_ok = torch.tensor([r != "init_failed" for r in reason])
        for kappa, ok_in, out in ((kth, th_ok, e_theory), (kappa_init, direct_ok, e_direct)):
            bsol = solve(kappa, scene, options=solver_options)  # cold, as evaluate_e
            curve = hermite_curve(h, bsol.x, bsol.y, bsol.theta, s_pts)
            eb = ((curve - points) * weights[..., None]).norm(dim=-1).sum(1) / n_pts / length
            for i in range(b):
                if bool(ok_in[i]) and bool(bsol.converged[i]):
                    out[i] = float(eb[i])
    return BatchResult(
        kappa0=(coef @ basis.T).detach(), s=s_nodes, e=[float(v) for v in e], e_clean=e_clean,
        e_init=[float(v) for v in e_init], e_theory=e_theory, e_direct=e_direct, loss=[float(v) for v in loss],
        iterations=[int(v) for v in iters], converged=converged, failed=[bool(v) for v in failed],
        stop_reason=reason, wall_time_s=time.perf_counter() - t_start,
        baseline_time_s=time.perf_counter() - t_base)


__all__ = ["BatchResult", "design_batch"]
