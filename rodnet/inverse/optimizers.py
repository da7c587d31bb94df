"""The optimisers, batched over rods: each iteration is one batched Jacobian or gradient over the rods still
running, and trial points are solved batched over the rods still looking for one (docs/design.md §3).

Each rod keeps its own optimiser state, so a rod's iterates do not depend on the other rods in the batch:
- Levenberg-Marquardt: its own damping lambda, its own accept/reject, MINPACK's gtol first-order test;
- Adam (and the paper's preset): elementwise moments, the step of torch.optim.Adam, its own learning-rate
  schedule (`rodnet.inverse.schedules`); the paper's gradient scaling and norm clipping per rod;
- L-BFGS: its own history and Armijo backtracking line search;
- Adam -> L-BFGS (`AdamLBFGS`): Adam for a fixed number of iterations, then L-BFGS from there.
"""

from __future__ import annotations

import torch

from . import result
from .problem import Problem
from .run import Run
from .schedules import Schedule
from .settings import LBFGS, AdamLBFGS, GaussNewton, PaperAdam


class _Trials:
    """The trial steps of one iteration, per rod: which of the rods idx (k,) are still pending (no step accepted
    yet; the caller clears pending[row] on acceptance) and how many trials each has taken."""

    def __init__(self, idx: torch.Tensor):
        self.idx = idx
        self.pending = torch.ones(idx.numel(), dtype=torch.bool)
        self.trials = torch.zeros(idx.numel(), dtype=torch.long)

    def rounds(self, limit: int):
        """Up to `limit` rounds of (rows pj into idx, their rods idx[pj]) over the rods still pending; each round
        counts one trial for each of them."""
        for _ in range(limit):
            pj = self.pending.nonzero().flatten()
            if pj.numel() == 0:
                return
            self.trials[pj] += 1
            yield pj, self.idx[pj]


def optimise(settings, prob: Problem, run: Run, start: int = 0, memory: AdamMemory | None = None) -> int:
    """Iterate from iteration `start` + 1 until every rod has stopped (run.max_iter is the last iteration).
    Iteration `start` (the initial design, or a continuation level's start) is recorded by the caller. Returns
    the last iteration run. memory: Adam's state to go on from (a continuation walk's, docs/design.md §8)."""
    if isinstance(settings, GaussNewton):
        return gauss_newton(settings, prob, run, start=start)
    if isinstance(settings, LBFGS):
        return lbfgs(settings, prob, run, start=start)
    if isinstance(settings, AdamLBFGS):
        return adam_lbfgs(settings, prob, run, start=start)
    return adam(settings, prob, run, start=start, memory=memory)


def adam_lbfgs(settings: AdamLBFGS, prob: Problem, run: Run, start: int = 0) -> int:
    """Adam for settings.adam_iter iterations, then L-BFGS on the rods still running. Each phase stops its rods
    by its own rules (rel_tol over its own patience)."""
    it = start
    try:
        if settings.adam_iter:
            run.settings = settings.adam
            it = adam(settings.adam, prob, run, start=start, stop=min(start + settings.adam_iter, run.max_iter))
        run.settings = settings.lbfgs
        if run.active.any():
            it = lbfgs(settings.lbfgs, prob, run, start=it)
    finally:
        run.settings = settings
    return it


def gauss_newton(settings: GaussNewton, prob: Problem, run: Run, start: int = 0) -> int:
    """Levenberg-Marquardt per rod. The caller has checked the initial design against the level stops; each
    accepted step is checked against them before its Jacobian is computed, then tested for a first-order
    optimum, then for a stall."""
    lam = torch.full((run.b,), settings.damping, dtype=prob.points.dtype)
    cache: dict = {}  # rod -> (Jacobian (2n, P), weighted gradient (P,), cosine, d starts / d phi (q, K, d, P))

    def linearise(it: int, idx: torch.Tensor) -> None:
        if idx.numel() == 0:
            return
        st = run.cur.state(idx)
        jac, dz = prob.jacobian(st)  # (b, 2n, P), (b q, K, d, P)
        dz = dz.view(idx.numel(), prob.q, *dz.shape[1:])
        w = prob.residual_weights(idx).repeat_interleave(prob.dim, dim=1)
        r = st.residual.reshape(idx.numel(), -1)
        g = ((jac * w[..., None]).transpose(1, 2) @ r[..., None])[..., 0]  # (b, P)
        run.set_grad_norm(idx, torch.linalg.vector_norm(2.0 * g / prob.n_points[idx, None], dim=1))
        run.emit(idx)  # the latest entries waited for their gradient norm
        # first-order test: max_j |cos(r, J_j)| <= gtol, or a residual at round-off (an exact fit)
        r_norm = torch.sqrt((w * r.square()).sum(1))
        cos = (g.abs() / (torch.sqrt((w[..., None] * jac.square()).sum(1)) * r_norm[:, None]).clamp(min=1e-300))
        cos = cos.amax(1)
        exact = r_norm <= 1e-10 * torch.sqrt(prob.n_points[idx])
        for row, rod in enumerate(idx.tolist()):
            if bool(exact[row]) or float(cos[row]) <= settings.gtol:
                c = 0.0 if bool(exact[row]) else float(cos[row])
                run.stop([rod], "first_order", f"first-order optimum at iteration {it}: the residual is "
                                               f"orthogonal to every Jacobian column to {c:.2g} <= gtol "
                                               f"{settings.gtol:g}")
            else:
                cache[rod] = (jac[row], g[row], float(cos[row]), dz[row])
        still = idx[run.active[idx]]
        for rod in [r for r in still.tolist() if run.stalled(r)]:
            stationary(prob, run, rod, cache[rod][0], cache[rod][1], it)
        still = idx[run.active[idx]]
        if still.numel():
            run.check(it, run.cur.state(still, solution=False), rules="stall")

    linearise(start, run.active_idx())
    it = start
    while run.active.any():
        it += 1
        idx = run.active_idx()
        jac = torch.stack([cache[r][0] for r in idx.tolist()])
        g = torch.stack([cache[r][1] for r in idx.tolist()])
        dz = torch.stack([cache[r][3] for r in idx.tolist()])  # (b, q, K, d, P)
        w = prob.residual_weights(idx).repeat_interleave(prob.dim, dim=1)
        hess = jac.transpose(1, 2) @ (jac * w[..., None])
        diag = hess.diagonal(dim1=1, dim2=2)
        diag = torch.maximum(diag, 1e-12 * diag.amax(1, keepdim=True))
        prev = prob.vectors(idx)
        old_loss = run.cur.s.loss[idx].clone()
        tries = _Trials(idx)
        pending, trials = tries.pending, tries.trials
        for pj, rods in tries.rounds(settings.max_tries):
            a = hess[pj] + lam[rods, None, None] * torch.diag_embed(diag[pj])
            delta = torch.linalg.solve(a, -g[pj])
            prob.set_vectors(rods, prev[pj] + delta)
            # each trial solve starts from the accepted one moved by the step's first-order change
            shift = torch.einsum("bqkdp,bp->bqkd", dz[pj], delta).flatten(0, 1)
            trial = prob.score(rods, init=prob.start(rods, shift))
            good = trial.ok & (trial.loss < old_loss[pj])
            for row in (~trial.ok).nonzero().flatten().tolist():
                run.notes[int(rods[row])](f"iteration {it}: forward solve did not converge; damping -> "
                                          f"{float(lam[rods[row]]) * settings.increase:.3g}")
            lam[rods] = torch.where(good, torch.clamp(lam[rods] * settings.decrease, min=settings.min_damping),
                                    lam[rods] * settings.increase)
            if (~good).any():
                prob.set_vectors(rods[~good], prev[pj[~good]])
            if good.any():
                sel = good.nonzero().flatten()
                acc = trial.accepted(sel)
                run.accept(acc)
                run.record(it, acc, lam[acc.idx], trials=trials[pj[sel]], emit=False)
                pending[pj[sel]] = False
        for row in pending.nonzero().flatten().tolist():
            rod = int(idx[row])
            stationary(prob, run, rod, cache[rod][0], cache[rod][1], it)
            run.stop([rod], "no_decrease", f"iteration {it}: no step decreased the loss with damping up to "
                                           f"{float(lam[rod]):.3g}; gradient cosine {cache[rod][2]:.2g} > gtol "
                                           f"{settings.gtol:g}, so this is a stall, not a first-order optimum")
        done = idx[~pending]
        if done.numel():
            run.check(it, run.cur.state(done, solution=False), rules="level")
            run.emit(done[~run.active[done]])
            linearise(it, done[run.active[done]])
    return it


def stationary(prob: Problem, run: Run, rod: int, jac: torch.Tensor, g: torch.Tensor, it: int) -> bool:
    """Stop `rod`, which has stalled (rel_tol or no_decrease), with "stationary" when its design is a stationary
    point within the model's resolution: the full Gauss-Newton step of its Jacobian jac (2n, P) and weighted
    gradient g = J^T W r (P,) would lower the RMS residual by no more than the model's own resolution
    (`result.resolution`: the forward discretisation error at the points, or EXACT_RMS). Returns whether it did.

    Why: the first-order test asks every Jacobian column's cosine with the residual to be below gtol = 1e-6; a
    design whose best linearised step can buy less than the solver's own error at the points is as good as the
    model can tell, whatever the cosines, and stopping there is convergence, reported with its RMS over sigma
    (docs/design.md §5). A stall with a step still worth more than the resolution is not stationary, and stays
    a stall (not converged)."""
    st = run.cur.state(torch.tensor([rod]))
    w = prob.residual_weights(st.idx).repeat_interleave(prob.dim, dim=1)[0]
    hess = jac.T @ (jac * w[:, None])
    step = torch.linalg.lstsq(hess, g[:, None], driver="gelsd").solution[:, 0]
    predicted = float(g @ step)  # the decrease of rss the full Gauss-Newton step predicts
    rss, rms = float(st.rss[0]), float(run.rms(st)[0])
    gain = rms * (1.0 - max(1.0 - predicted / max(rss, 1e-300), 0.0) ** 0.5)
    floor = float(result.resolution(prob, st, st.idx)[0])  # the one definition (result.py)
    if gain > floor:
        return False
    length = float(run.lengths[rod])
    sigma = float(run.sigma[rod])
    versus = f" = {rms / sigma:.3g} x sigma {sigma * length:.3g}" if sigma > 0 else ""
    run.stop([rod], "stationary", f"stationary within the model's resolution at iteration {it}: the full "
                                  f"Gauss-Newton step would lower the RMS residual by {gain * length:.2g} <= the "
                                  f"resolution {floor * length:.2g}; RMS residual {rms * length:.3g}{versus}")
    return True


class AdamMemory:
    """Adam's per-rod state: the moments m, v, the learning-rate `Schedule` (its step counts) and the loss
    scale, taken at the rods' current designs over a schedule of `horizon` iterations. The moments are of the
    gradient in `space`: "parameters" (B, P), or "function" (B, N), d loss / d kappa0 at the nodes;
    `origin` is each rod's step count when its moments began (their bias correction counts from there)."""

    def __init__(self, settings, prob: Problem, run: Run, horizon: int):
        dtype = prob.points.dtype
        self.space = "parameters"
        self.m = torch.zeros(run.b, prob.n_parameters, dtype=dtype)
        self.v = torch.zeros_like(self.m)
        self.sched = Schedule(settings, run.b, horizon, dtype)
        self.origin = torch.zeros(run.b, dtype=dtype)
        self.scale = torch.ones(run.b, dtype=dtype)
        if getattr(settings, "loss_scale", "none") == "initial":
            self.scale = run.cur.s.loss.clamp(min=1e-300).clone()

    def new_level(self) -> None:
        """A continuation level begins: a new problem, whose loss the plateau rule watches afresh."""
        self.sched.best[:] = float("inf")
        self.sched.waited[:] = 0

    def to_function_space(self, n_values: int) -> None:
        """Adam's steps go on in function space (docs/design.md §8), with fresh moments of d loss / d kappa0."""
        self.space = "function"
        self.m = self.m.new_zeros(self.m.shape[0], n_values)
        self.v = torch.zeros_like(self.m)
        self.origin = self.sched.steps.clone()


def adam(settings, prob: Problem, run: Run, max_halvings: int = 8, start: int = 0, stop: int | None = None,
         memory: AdamMemory | None = None) -> int:
    """Adam (or the paper's preset) per rod, from iteration `start` + 1 until every rod has stopped or, with
    `stop`, until iteration `stop` (the rods still running are left running). Returns the last iteration.

    Each rod's learning rate follows its own `Schedule`; with loss_scale "initial" each rod's gradient is that
    of its loss over its loss at `start` (Adam's step does not depend on the scale; its eps does). memory: the
    state to go on from (and update); None: a fresh one here, its schedule over the iterations up to `stop`
    or run.max_iter. In function space (memory.space) the moments are those of d loss / d kappa0 and each
    step is mapped to the parameters by `Problem.parameter_step`."""
    b1, b2 = settings.betas
    if memory is None:
        memory = AdamMemory(settings, prob, run, (run.max_iter if stop is None else stop) - start)
    m, v, sched, scale = memory.m, memory.v, memory.sched, memory.scale
    function = memory.space == "function"
    it = start
    while run.active.any() and (stop is None or it < stop):
        it += 1
        idx = run.active_idx()
        g = (run.cur.s.kgrad if function else run.cur.s.grad)[idx] / scale[idx, None]
        if isinstance(settings, PaperAdam):
            g = g * settings.grad_scale
            norm = torch.linalg.vector_norm(g, dim=1, keepdim=True)
            g = g * torch.clamp(settings.clip_norm / (norm + 1e-6), max=1.0)
        lr = sched.step(idx)
        m[idx] = b1 * m[idx] + (1 - b1) * g
        v[idx] = b2 * v[idx] + (1 - b2) * g.square()
        steps = (sched.steps[idx] - memory.origin[idx])[:, None]
        bc1, bc2 = 1 - b1 ** steps, 1 - b2 ** steps
        step = -lr[:, None] / bc1 * m[idx] / (v[idx].sqrt() / bc2.sqrt() + settings.eps)
        if function:
            step = prob.parameter_step(idx, step, settings.function_damping)
        prev = prob.vectors(idx)
        new = prev + step
        pending = torch.ones(idx.numel(), dtype=torch.bool)
        frac = torch.ones(idx.numel(), dtype=prev.dtype)
        for k in range(max_halvings + 1):
            pj = pending.nonzero().flatten()
            if pj.numel() == 0:
                break
            rods = idx[pj]
            prob.set_vectors(rods, prev[pj] + (new[pj] - prev[pj]) * frac[pj, None])
            st = prob.score(rods, with_grad=True)
            if st.ok.any():
                sel = st.ok.nonzero().flatten()
                acc = st.accepted(sel)
                run.accept(acc)
                sched.observe(acc.idx, acc.loss)
                run.record(it, acc, lr[pj[sel]] * frac[pj[sel]], grad_norm=torch.linalg.vector_norm(acc.grad, dim=1),
                           trials=[k + 1] * sel.numel())
                pending[pj[sel]] = False
            for row in (~st.ok).nonzero().flatten().tolist():
                rod = int(rods[row])
                if k == max_halvings:
                    prob.set_vectors(rods[row:row + 1], prev[pj[row]][None])
                    run.stop([rod], "forward_failed", f"iteration {it}: the forward solve did not converge even "
                                                      f"after {max_halvings} halvings of the update")
                    pending[pj[row]] = False
                else:
                    run.notes[rod](f"iteration {it}: forward solve did not converge, halving the update ({k + 1})")
                    frac[pj[row]] *= 0.5
        done = idx[run.active[idx]]
        if done.numel():
            run.check(it, run.cur.state(done, solution=False))
    return it


def _two_loop(g, s_hist, y_hist, valid):
    """-H g by the L-BFGS two-loop recursion, per rod; history (b, H, P), newest last, valid (b, H)."""
    q = g.clone()
    hsize = s_hist.shape[1]
    sy = (s_hist * y_hist).sum(-1)
    rho = torch.where(valid, 1.0 / torch.where(valid, sy, torch.ones_like(sy)), torch.zeros_like(sy))
    alpha = torch.zeros_like(sy)
    for i in reversed(range(hsize)):
        a = rho[:, i] * (s_hist[:, i] * q).sum(-1)
        alpha[:, i] = a
        q = q - a[:, None] * y_hist[:, i]
    yy = (y_hist[:, -1] * y_hist[:, -1]).sum(-1)
    gamma = torch.where(valid[:, -1], sy[:, -1] / torch.where(valid[:, -1], yy, torch.ones_like(yy)),
                        torch.ones_like(yy))
    r = gamma[:, None] * q
    for i in range(hsize):
        beta = rho[:, i] * (y_hist[:, i] * r).sum(-1)
        r = r + s_hist[:, i] * (alpha[:, i] - beta)[:, None]
    return -r


def lbfgs(settings: LBFGS, prob: Problem, run: Run, start: int = 0) -> int:
    """L-BFGS per rod from iteration `start` + 1, each rod on its loss over its loss at `start`."""
    p_all, hsize = prob.n_parameters, settings.history_size
    dtype = prob.points.dtype
    scale = run.cur.s.loss.clamp(min=1e-300).clone()  # each rod sees loss / its initial loss
    s_hist = torch.zeros(run.b, hsize, p_all, dtype=dtype)
    y_hist = torch.zeros_like(s_hist)
    valid = torch.zeros(run.b, hsize, dtype=torch.bool)
    it = start
    while run.active.any():
        it += 1
        idx = run.active_idx()
        g = run.cur.s.grad[idx] / scale[idx, None]
        f0 = run.cur.s.loss[idx] / scale[idx]
        d = _two_loop(g, s_hist[idx], y_hist[idx], valid[idx])
        gtd = (g * d).sum(-1)
        first = ~valid[idx].any(1) | (gtd >= 0)
        if first.any():  # no curvature pairs yet (or a non-descent direction): a scaled gradient step
            valid[idx[first]] = False
            g1 = g[first]
            # torch's first step (1 / |g|_1, at most 1), capped by Polyak's step to a zero loss, f0 / |g|^2 (the
            # loss here is over its start, f0 = 1): a step that would more than empty a loss with a floor above
            # zero is at least that much too long, and each halving of it costs a solve that starts far from the
            # accepted one (a cold solve, in space, costs a design's worth of warm ones)
            length = torch.minimum(1.0 / g1.abs().sum(-1, keepdim=True).clamp(min=1e-300),
                                   1.0 / g1.square().sum(-1, keepdim=True).clamp(min=1e-300))
            d[first] = -g1 * torch.clamp(length, max=1.0)
            gtd = (g * d).sum(-1)
        d = d * settings.lr
        gtd = gtd * settings.lr
        x0 = prob.vectors(idx)
        a = torch.ones(idx.numel(), dtype=dtype)
        tries = _Trials(idx)
        pending, trials = tries.pending, tries.trials
        for pj, rods in tries.rounds(settings.max_eval):
            prob.set_vectors(rods, x0[pj] + a[pj, None] * d[pj])
            st = prob.score(rods, with_grad=True)
            f = st.loss / scale[rods]
            good = st.ok & (f <= f0[pj] + settings.armijo * a[pj] * gtd[pj])
            if good.any():
                sel = good.nonzero().flatten()
                acc = st.accepted(sel)
                step = a[pj[sel], None] * d[pj[sel]]
                yv = acc.grad / scale[acc.idx, None] - g[pj[sel]]
                sy = (step * yv).sum(-1)
                keep = sy > 1e-10 * torch.linalg.vector_norm(step, dim=1) * torch.linalg.vector_norm(yv, dim=1)
                for row in keep.nonzero().flatten().tolist():
                    rod = int(acc.idx[row])
                    s_hist[rod] = torch.cat((s_hist[rod, 1:], step[row][None]))
                    y_hist[rod] = torch.cat((y_hist[rod, 1:], yv[row][None]))
                    valid[rod] = torch.cat((valid[rod, 1:], torch.ones(1, dtype=torch.bool)))
                run.accept(acc)
                run.record(it, acc, (a[pj[sel]] * settings.lr), grad_norm=torch.linalg.vector_norm(acc.grad, dim=1),
                           trials=trials[pj[sel]])
                pending[pj[sel]] = False
            a[pj[~good]] *= 0.5
        for row in pending.nonzero().flatten().tolist():
            rod = int(idx[row])
            prob.set_vectors(idx[row:row + 1], x0[row][None])
            run.stop([rod], "no_decrease", f"iteration {it}: no point along the L-BFGS direction met the sufficient "
                                           f"decrease in {settings.max_eval} trials (step down to "
                                           f"{float(a[row]) * settings.lr:.3g})")
        done = idx[~pending]
        if done.numel():
            run.check(it, run.cur.state(done, solution=False))
    return it


__all__ = ["AdamMemory", "adam", "adam_lbfgs", "gauss_newton", "lbfgs", "optimise"]
