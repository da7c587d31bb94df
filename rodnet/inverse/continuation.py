"""Continuation: a design walks from a problem it can solve to the one asked (docs/design.md §8).

`Walk` holds a batch's levels: at level t in (0, 1) the load eta t and the shape between the initial design's
own and the target's fit; `Walk.enter` moves the rods that walk to the next level, each from its design at the
last. `level_settings` is the optimiser a level runs.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from .. import curve_space
from .. import rotations as so3
from ..curve import hermite_curve
from .optimizers import AdamMemory
from .problem import Problem
from .run import Run
from .settings import Adam, AdamLBFGS, PaperAdam


def level_settings(settings, level: int, last: bool = False):
    """The optimiser of a continuation level (`last`: the problem asked, after levels below it): Adam -> L-BFGS
    hands over at once above the first level, whose design already sits in the basin (Adam's large first steps
    would throw the warm start away); Adam runs the problem asked with its `final_betas` (and, for a network,
    in function space: `Walk.function_space`)."""
    if level and isinstance(settings, AdamLBFGS):
        return replace(settings, adam_iter=0)
    if level and last and isinstance(settings, Adam) and settings.final_lr is not None:
        return replace(settings, betas=settings.final_betas)
    return settings


class Walk:
    """The continuation of a batch (docs/design.md §8): the problem at level t in (0, 1) carries the load eta t
    and asks for the shape theta_t = (1 - t) theta_start + t theta_fit, theta_start the initial design's natural
    shape (the answer at t = 0) and theta_fit the target's smooth fit (the shape the first solve starts from).
    Every level is a clean, reachable shape (an equilibrium for the direct inverse's kappa0), each close to the
    last, so the design tracks one equilibrium family; at t = 1 the problem is the one asked: the measured
    points at the full load. Without a shape guess (branch="loading") only the load ramps."""

    def __init__(self, prob: Problem, run: Run, state0, continuation, max_iter: int, first_order: bool, notes):
        self.prob, self.run, self.first_order, self.max_iter = prob, run, first_order, max_iter
        self.shape = continuation is None or continuation.shape
        self.eta, self.points = prob.eta.clone(), prob.points.clone()
        factors = continuation.factors() if continuation is not None and max_iter > 0 else []
        self.levels = factors + [1.0]
        # the rods that walk: those still running after the initial design's level test
        self.rods = run.active.nonzero().flatten()
        self.theta_start = None
        # Adam's state spans the walk: one schedule (one warm-up) over max_iter and moments carried from level
        # to level, as in a run without levels (each level's restart threw the warm start away)
        self.memory = None
        if len(self.levels) > 1 and isinstance(run.settings, (Adam, PaperAdam)):
            self.memory = AdamMemory(run.settings, prob, run, max_iter)
        if factors and self.rods.numel() and prob.dim == 3:
            self.theta_start = 0.5 * (state0.kappa[:, 1:] + state0.kappa[:, :-1])  # u0 S on the intervals
        elif factors and self.rods.numel():
            s = prob.s_nodes
            h = s[1:] - s[:-1]
            kap = state0.kappa
            self.theta_start = prob.theta0[:, None] + torch.cat(
                (torch.zeros_like(kap[:, :1]), torch.cumsum(0.5 * h * (kap[:, 1:] + kap[:, :-1]), 1)), 1)
            space = ("; on the full problem Adam steps in function space (kappa0 at the nodes)"
                     if self.function_space() else "")
            for i in self.rods.tolist():
                notes[i](f"continuation: {len(factors)} levels below the full problem (load and shape factors "
                         f"{', '.join(f'{t:.3g}' for t in factors)}), each from the design of the one below, at "
                         f"most {continuation.budget(max_iter)} iterations each{space}")

    def function_space(self) -> bool:
        """Whether Adam takes the problem asked in function space (`Adam.final_space`; "auto": for a surrogate
        that is not linear in its parameters)."""
        space = getattr(self.run.settings, "final_space", "parameters") if self.memory is not None else "parameters"
        return space == "function" or (space == "auto" and not self.prob.linear)

    def level_points(self, t: float) -> torch.Tensor:
        """(B, n, 2) the points of level t: the shape theta_t at the points' stations (unit frame)."""
        prob = self.prob
        if prob.guess is None or self.theta_start is None or not self.shape:
            return self.points
        if prob.dim == 3:
            return self._level_points_space(t)
        theta = (1.0 - t) * self.theta_start + t * prob.guess
        s = prob.s_nodes
        h = (s[1:] - s[:-1])[None]
        xy = [torch.cat((torch.zeros_like(theta[:, :1]), torch.cumsum(0.5 * h * (f(theta[:, 1:]) + f(theta[:, :-1])),
                                                                      1)), 1) for f in (torch.cos, torch.sin)]
        stations = prob.stations[:, :prob.n]
        return hermite_curve(1.0 / (s.numel() - 1), xy[0], xy[1], theta, stations)

    def _level_points_space(self, t: float) -> torch.Tensor:
        """`level_points` in space: the Darboux vector on each interval between the initial design's (its
        natural shape) and the shape guess's (the fit's frames, log(F_j^T F_j+1) / h), the frames chained from
        the clamp by its exponential and d3 summed by trapezoids, read at the stations (`curve_space`)."""
        prob = self.prob
        n = prob.s_nodes.numel()
        h = 1.0 / (n - 1)
        frames = prob.guess[..., :9].unflatten(-1, (3, 3))  # (B, N, 3, 3) columns d1, d2, d3
        u_fit = so3.log(frames[:, :-1].transpose(-1, -2) @ frames[:, 1:]) / h
        steps = so3.exp(h * ((1.0 - t) * self.theta_start + t * u_fit))
        chain = [frames[:, 0]]
        for j in range(n - 1):
            chain.append(chain[-1] @ steps[:, j])
        d3 = torch.stack(chain, 1)[..., :, 2]
        pos = torch.cat((torch.zeros_like(d3[:, :1]), torch.cumsum(0.5 * h * (d3[:, 1:] + d3[:, :-1]), 1)), 1)
        return curve_space.space_curve(pos, prob.stations[:, :prob.n], h)

    def enter(self, t: float, it: int) -> None:
        """Level t from iteration it: its load and points, and the walking rods restarted there from their
        design rescored (warm-started from their last solves, else from the target's shape); a rod with no
        converged solve at this level stops there."""
        prob, run = self.prob, self.run
        if len(self.levels) == 1:
            return
        prob.eta, run.load = self.eta * t, t
        prob.points = self.points if t == 1.0 else self.level_points(t)
        rods = torch.tensor([i for i in self.rods.tolist() if run.reason[i] not in ("init_failed", "interrupted")],
                            dtype=torch.long)
        if rods.numel() == 0:
            return
        if self.memory is not None:
            self.memory.new_level()
            final_lr = getattr(run.settings, "final_lr", None)
            if t == 1.0 and final_lr is not None:  # the problem asked: a schedule of its own (docs/design.md §8)
                self.memory.sched.restart(rods, self.max_iter - it, final_lr)
            if t == 1.0 and self.function_space():
                self.memory.to_function_space(prob.function_size)
        st = prob.score(rods, with_grad=self.first_order)
        lost = rods[~st.ok]
        if st.ok.any():
            run.restart(st.rows(st.ok.nonzero().flatten()), it)
        if lost.numel() and prob.guess is not None:
            again = prob.score(lost, with_grad=self.first_order, init=prob.guess[lost])
            if again.ok.any():
                run.restart(again.rows(again.ok.nonzero().flatten()), it)
            lost = lost[~again.ok]
        for rod in lost.tolist():
            run.best.s.ok[rod] = False  # its best is a design for a level below
            run.stop([rod], "forward_failed", f"no converged forward solve at continuation level {t:.3g}")
        live = rods[run.active[rods]]
        if live.numel():
            run.check(it, run.cur.state(live, solution=False), rules="level")

    def restore(self) -> None:
        self.prob.eta, self.prob.points, self.run.load = self.eta, self.points, 1.0


__all__ = ["Walk", "level_settings"]
