"""The bookkeeping of a batched design run: per-rod history, best design, stop rules and callbacks.

Every rod has its own verdict: a stop reason and message, its own history (one entry per iteration,
0 = the initial design) and its best iterate. The optimisers (`rodnet.inverse.optimizers`) only move
parameters and hand scored states here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .problem import Problem, State, Store
from .settings import PaperAdam

# level: the continuation level of the entry (docs/design.md §8; 1: the problem asked), whose points and load
# the entry's loss and e are scored against
HISTORY_KEYS = ("iteration", "loss", "e", "grad_norm", "lr", "residual", "newton_iterations", "trials", "level")


@dataclass
class IterationRecord:
    """What a callback sees after each iteration of one rod (iteration 0: the initial design). Arrays are numpy,
    in the target's units."""

    iteration: int
    loss: float  # eq:MSE at the measured points
    e: float  # mean_i |Gamma(s_i) - Gamma_m,i| / S
    grad_norm: float  # |dL/dphi| (nan where it was not needed: a rod that stopped before its Jacobian)
    lr: float  # step size (first-order, L-BFGS) or damping lambda (Gauss-Newton)
    residual: float  # forward solver's max-abs shooting residual
    newton_iterations: int  # forward solver's Newton iterations (warm-started)
    kappa0: np.ndarray  # (N,) on the nodes s_nodes
    s_nodes: np.ndarray  # (N,)
    curve: np.ndarray  # (n, 2) designed positions at the measured points' s_i
    points: np.ndarray  # (n, 2) measured points
    is_best: bool
    trials: int = 1  # trial points evaluated in this iteration (1 / trials: the accepted-step ratio)
    rod: int = 0  # the rod's index in the batch
    load: float = 1.0  # the continuation's load factor t (eta x t) the iteration ran at; 1: the full load


class Callback:
    """No-op hooks; subclass and override what you need. With a batch, each hook runs once per rod."""

    def on_start(self, info: dict) -> None:
        pass

    def on_iteration(self, record: IterationRecord) -> None:
        pass

    def on_end(self, result) -> None:
        pass


class Run:
    """Verdicts and records of B rods.

    lengths: (B,) rod lengths S (physical = unit frame x S); target_rms: (B,) the discrepancy level per
    residual component in the unit frame (0: none); points: per rod (n_b, 2) numpy in the target's units;
    sigma: (B,) the noise level per component in the unit frame, given or estimated (0: none; default none).
    """

    def __init__(self, prob: Problem, settings, lengths: torch.Tensor, target_rms: torch.Tensor, max_iter: int,
                 loss_threshold: float, rel_tol: float, discrepancy: float | None, callbacks, points, notes,
                 sigma: torch.Tensor | None = None):
        self.prob, self.settings = prob, settings
        self.b = lengths.numel()
        self.lengths, self.target_rms = lengths, target_rms
        self.sigma = torch.zeros_like(target_rms) if sigma is None else sigma
        self.max_iter, self.loss_threshold, self.rel_tol = max_iter, loss_threshold, rel_tol
        self.discrepancy = discrepancy
        self.all_callbacks = list(callbacks)
        self.callbacks = [cb for cb in self.all_callbacks if hasattr(cb, "on_iteration")]
        self.points, self.notes = points, notes
        self.reason = ["running"] * self.b
        self.message = [""] * self.b
        self.active = torch.ones(self.b, dtype=torch.bool)
        self.history = [{k: [] for k in HISTORY_KEYS} for _ in range(self.b)]
        self.best_iteration = [0] * self.b
        self.last_best = [True] * self.b  # whether each rod's latest entry is its best so far
        self.cur = self.best = self.initial = None
        self.best_vectors = None
        self.load = 1.0  # the continuation's load factor of the level running
        self.stage_start = [0] * self.b  # history index where each rod's level began (stalls count from there)
        self.stage_loss = [math.inf] * self.b  # each rod's loss at the start of its level
        self.emitted = [0] * self.b  # history entries the callbacks have seen

    # -- states ---------------------------------------------------------------------------------
    def begin(self, state: State) -> None:
        """The initial design of every rod; rods whose solve failed are stopped as failed."""
        self.cur, self.best, self.initial = Store(state), Store(state), Store(state)
        self.best_vectors = self.prob.vectors(torch.arange(self.b))
        self.prob.solution = self.cur.s.solution
        self.prob.stations = self.cur.s.stations.clone()
        for i in (~state.ok).nonzero().flatten().tolist():
            self.stop([i], "init_failed", "the initial design has no converged forward solve (residual "
                                          f"{float(state.solution.residual[i]):.3g})")

    def restart(self, st: State, it: int) -> None:
        """Rods st.idx begin a new continuation level at iteration it, from their design rescored at the new load
        (st): running again, their best is this start, and their stalls count from here."""
        self.cur.put(st)
        self.best.put(st)
        self.best_vectors[st.idx] = self.prob.vectors(st.idx)
        self.prob.stations[st.idx] = st.stations
        for row, rod in enumerate(st.idx.tolist()):
            self.reason[rod], self.message[rod] = "running", ""
            self.active[rod] = True
            self.best_iteration[rod] = it
            self.stage_start[rod] = len(self.history[rod]["loss"])
            self.stage_loss[rod] = float(st.loss[row]) * float(self.lengths[rod]) ** 2

    def accept(self, st: State) -> None:
        """Rods st.idx move to st (their solve is the next warm start, their stations the next start)."""
        self.cur.put(st)
        self.prob.stations[st.idx] = st.stations

    def rms(self, st: State) -> torch.Tensor:
        """RMS residual per component (unit frame)."""
        return torch.sqrt(st.rss / (self.prob.per_point[st.idx] * self.prob.n_points[st.idx]))

    # -- records --------------------------------------------------------------------------------
    def record(self, it: int, st: State, lr, grad_norm=None, trials=None, emit: bool = True) -> None:
        """History entries (physical units) for rods st.idx, the best iterate, and the callbacks."""
        length2 = self.lengths[st.idx] ** 2
        loss = (st.loss * length2).tolist()
        gn = [math.nan] * st.idx.numel() if grad_norm is None else (grad_norm * length2).tolist()
        lr = [float(lr)] * st.idx.numel() if not torch.is_tensor(lr) else lr.tolist()
        tr = [1] * st.idx.numel() if trials is None else [int(t) for t in trials]
        better = torch.zeros(st.idx.numel(), dtype=torch.bool)
        if it > 0:
            better = st.loss < self.best.s.loss[st.idx]
            if better.any():
                sel = better.nonzero().flatten()
                self.best.put(st, sel)
                self.best_vectors[st.idx[sel]] = self.prob.vectors(st.idx[sel])
        else:
            better[:] = True
        for row, rod in enumerate(st.idx.tolist()):
            h = self.history[rod]
            vals = (it, loss[row], float(st.e[row]), gn[row], lr[row], float(st.solution.residual[row]),
                    int(st.solution.iterations[row]), tr[row], self.load)
            for k, v in zip(HISTORY_KEYS, vals):
                h[k].append(v)
            self.last_best[rod] = bool(better[row])
            if bool(better[row]):
                self.best_iteration[rod] = it
        if emit:
            self.emit(st.idx)

    def set_grad_norm(self, idx: torch.Tensor, grad_norm: torch.Tensor) -> None:
        """Fill in the gradient norm of the latest entries (Levenberg-Marquardt knows it after its Jacobian)."""
        for rod, g in zip(idx.tolist(), (grad_norm * self.lengths[idx] ** 2).tolist()):
            self.history[rod]["grad_norm"][-1] = g

    def emit(self, idx: torch.Tensor) -> None:
        """Run the callbacks on the latest entries of rods idx."""
        if not self.callbacks or idx.numel() == 0:
            return
        s_unit = self.prob.s_nodes.cpu().numpy()
        for rod in idx.tolist():
            h = self.history[rod]
            if self.emitted[rod] >= len(h["iteration"]):  # a level's start re-linearises an entry already seen
                continue
            self.emitted[rod] = len(h["iteration"])
            length = float(self.lengths[rod])
            n = len(self.points[rod])
            cur = self.cur.s
            rec = IterationRecord(
                iteration=h["iteration"][-1], loss=h["loss"][-1], e=h["e"][-1], grad_norm=h["grad_norm"][-1],
                lr=h["lr"][-1], residual=h["residual"][-1], newton_iterations=h["newton_iterations"][-1],
                kappa0=cur.kappa[rod].cpu().numpy() / length, s_nodes=s_unit * length,
                curve=self.prob.nominal(cur.curve[rod:rod + 1])[0, :n].cpu().numpy() * length, points=self.points[rod],
                is_best=self.last_best[rod], trials=h["trials"][-1], rod=rod, load=h["level"][-1])
            for cb in self.callbacks:
                cb.on_iteration(rec)

    # -- stops ----------------------------------------------------------------------------------
    def stop(self, rods, reason: str, message: str) -> None:
        for rod in rods:
            rod = int(rod)
            if self.reason[rod] == "running":
                self.reason[rod], self.message[rod] = reason, message
                self.active[rod] = False
                level = f"load {self.load:.3g}: " if self.load < 1.0 else ""
                self.notes[rod](f"{level}stop: {reason}: {message}")

    def check(self, it: int, st: State, rules: str = "all") -> None:
        """The stop rules of rods st.idx after iteration it, in order: the levels (the discrepancy level, the
        loss threshold, the paper's threshold), then the stalls (rel_tol over `patience` iterations,
        max_iter). rules: "all", "level" or "stall" (Levenberg-Marquardt tests a first-order optimum between
        the two, so that a rod at one is reported so rather than as stalled)."""
        levels, stalls = rules in ("all", "level"), rules in ("all", "stall")
        rms = self.rms(st).tolist()
        length2 = (self.lengths[st.idx] ** 2).tolist()
        target = self.target_rms[st.idx].tolist()
        for row, rod in enumerate(st.idx.tolist()):
            if self.reason[rod] != "running":
                continue
            loss = float(st.loss[row]) * length2[row]
            rss = float(st.rss[row]) * length2[row]
            if levels and target[row] > 0 and rms[row] <= target[row]:
                self.stop([rod], "discrepancy", f"RMS residual {rms[row] * length2[row] ** 0.5:.3g} per coordinate "
                                                f"reached {self.discrepancy:g} x sigma = "
                                                f"{target[row] * length2[row] ** 0.5:.3g}")
            elif levels and loss <= self.loss_threshold:
                self.stop([rod], "loss_threshold", f"loss {loss:.3g} <= loss_threshold {self.loss_threshold:g}")
            elif (levels and isinstance(self.settings, PaperAdam) and it >= self.settings.min_iter
                  and 0.5 * rss < self.settings.half_sse_threshold):
                self.stop([rod], "paper_threshold", f"0.5 sum |r|^2 = {0.5 * rss:.3g} < "
                                                    f"{self.settings.half_sse_threshold:g} after {it} iterations "
                                                    "(Algorithm 1)")
            elif stalls and self.stalled(rod):
                self.stop([rod], "rel_tol", f"best loss improved by less than rel_tol={self.rel_tol:g} over "
                                            f"{self.settings.patience} iteration(s)")
            elif stalls and it >= self.max_iter:
                self.stop([rod], "max_iter", f"max_iter={self.max_iter} iterations reached")

    def stalled(self, rod: int) -> bool:
        """Whether rod's best loss has improved by at most rel_tol over the last `patience` iterations."""
        window = self.settings.patience
        losses = [self.stage_loss[rod], *self.history[rod]["loss"][self.stage_start[rod]:]]
        if self.stage_start[rod] == 0:
            losses = losses[1:]
        if self.rel_tol <= 0 or len(losses) <= window:
            return False
        old, new = min(losses[:-window]), min(losses)
        return old - new <= self.rel_tol * old

    def active_idx(self) -> torch.Tensor:
        return self.active.nonzero().flatten()


__all__ = ["Callback", "HISTORY_KEYS", "IterationRecord", "Run"]
