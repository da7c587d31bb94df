"""What a design returns, and the one place where a design is scored against its target.

`DesignResult` is one rod's outcome; `design` on a sequence of targets returns `DesignResults`, a list of them
(indexable per target) with batch helpers. `curve_errors` computes e and e_clean for every caller: the
design, `assess` and the scripts. `finish` turns a finished batch into its results: the best of the optimiser's
iterate and the starts it computed, the verdicts (docs/design.md §5) and the result in the target's units.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from .. import curve_space
from ..curvature import GridCurvature
from ..curve import hermite_curve
from ..gradients import project_feet
from ..scene import Gravity, Scene
from ..shooting import Solution, SolverOptions, check_resolution, solve
from ..stability import verify_design
from ..targets.base import Target
from .problem import Problem, State, quiet_grid, solve_rows, take
from .run import Run
from .settings import CONVERGED_STOPS


def clean_distance(sol: Solution, eta, clean: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(b,) mean distance from clean points (b, n, 2) (mask (b, n): real points) to each rod's deformed curve,
    every point at its foot on the curve: from its nearest node, by `project_feet` (units of the solution)."""
    nodes = torch.stack((sol.x, sol.y), -1)  # (b, N, 2)
    length = float(sol.s[-1])
    start = torch.cdist(clean, nodes).argmin(-1).to(clean.dtype) * (length / (nodes.shape[1] - 1))
    feet = project_feet(sol, eta, clean, start, steps=6)
    dist = (hermite_curve(length / (nodes.shape[1] - 1), sol.x, sol.y, sol.theta, feet) - clean).norm(dim=-1)
    return (dist * mask).sum(1) / mask.sum(1)


def curve_errors(sol: Solution, points: np.ndarray, s_points: torch.Tensor, clean: np.ndarray | None,
                 length: float, eta: float, rod: int = 0) -> tuple[float, float | None, np.ndarray]:
    """e, e_clean and the curve at s_points for rod `rod` of a solution in the target's units.

    e = mean_i |Gamma(s_i) - Gamma_m,i| / S (the paper's metric); e_clean = mean distance from the clean
    points to the deformed curve / S (`clean_distance`), None without clean points.
    """
    n_nodes = sol.theta.shape[1]
    h = length / (n_nodes - 1)
    x, y, th = sol.x[rod:rod + 1], sol.y[rod:rod + 1], sol.theta[rod:rod + 1]
    s_q = torch.as_tensor(s_points, dtype=th.dtype, device=th.device).reshape(1, -1)
    curve = hermite_curve(h, x, y, th, s_q)[0].cpu().numpy()
    e = float(np.linalg.norm(curve - points, axis=1).mean() / length)
    e_clean = None
    if clean is not None:
        one = sol.rows(slice(rod, rod + 1))
        c = torch.as_tensor(clean, dtype=th.dtype, device=th.device)[None]
        e_clean = float(clean_distance(one, eta, c, torch.ones(c.shape[:2], dtype=torch.bool))[0]) / length
    return e, e_clean, curve


@dataclass
class DesignResult:
    """The best iterate of a design and how the run went.

    kappa0 (N,) on the uniform nodes s (N,) over [0, S]; curve (n, 2) the deformed positions at the measured
    points' placed s_points (n,); solution the forward `Solution` (B = 1). e is the paper's metric against
    the measured points; e_clean the mean distance from the clean points to the deformed curve / S (None
    without clean points); e_init the initial design's e; e_theory, e_direct the baselines' own scores
    (`evaluate_e`, None when their forward solve fails). history: one list per quantity, one entry per
    iteration (0 = initial). converged describes the returned design, `chosen` says whose it is, and
    learned_converged whether the optimiser's own best iterate converged. stable, reached:
    `rodnet.verify_design`'s verdicts, whether the designed shape is a stable equilibrium and whether
    quasi-static loading from eta = 0 ends on it, i.e. whether the rod actually hangs in it (docs/physics.md
    §3); warning says what fails (None when both hold).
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
    learned_converged: bool = False  # whether the optimiser's own best iterate converged (= converged for "iterate")
    e_learned: float | None = None  # the optimiser's own best iterate's e (= e for "iterate"; None: no optimiser)
    strict_method: bool = False  # the optimiser's own result was returned, never a baseline
    continuation_stages: int = 0  # load levels below the full load the design walked through (0: none)
    surrogate: str = ""
    optimizer: str = ""
    eta: float = 0.0
    sigma: float | None = None
    n_points: int = 0
    n_parameters: int = 0
    failed: bool = False  # the rod never had a converged forward solve (its initial design failed)
    rod: int = 0  # its index in the batch
    dim: int = 2  # 3: a design in space, kappa0 the rest Darboux vector u0 (N, 3), curve (n, 3)
    clamp_frame: torch.Tensor | None = None  # (3, 3) rows d1, d2, d3 of the clamp (in space)
    gravity: tuple = (0.0, -1.0, 0.0)  # the unit direction of gravity the design was made for
    b2: float = 1.0  # B2 / B1 (in space)
    twist_ratio: float = 2.0 / 3.0  # C / B1 (in space)




class DesignResults(list):
    """The `DesignResult` of every target of a batched design, in input order (a list, indexable per target)."""

    wall_time_s: float = 0.0

    @property
    def kappa0(self) -> torch.Tensor:
        """(B, N) designed kappa0 of every rod (on each rod's own nodes over [0, S_b])."""
        return torch.stack([r.kappa0 for r in self])

    @property
    def n_failed(self) -> int:
        return sum(r.failed for r in self)

    def rows(self) -> list[dict]:
        """One dict per target (for tables and CSV)."""
        keys = ("e", "e_clean", "e_init", "e_theory", "e_direct", "loss", "iterations", "converged", "failed",
                "stop_reason", "chosen", "eta", "placement", "optimizer", "surrogate")
        return [{k: getattr(r, k) for k in keys} for r in self]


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
    s_pts = torch.as_tensor(target.s, **kw).clamp(0.0, length)
    sol = solve(kappa0[None], scene, options=solver_options)
    e, e_clean, curve = curve_errors(sol, target.points, s_pts, target.clean, length, float(eta))
    loss = float(np.square(curve - target.points).sum(-1).mean())
    ok = bool(sol.converged[0])
    history = dict(iteration=[0], loss=[loss], e=[e], grad_norm=[float("nan")], lr=[0.0],
                   residual=[float(sol.residual[0])], newton_iterations=[int(sol.iterations[0])], trials=[1])
    return DesignResult(
        kappa0=kappa0.cpu(), s=torch.linspace(0.0, length, n, **kw).cpu(), curve=torch.from_numpy(curve),
        s_points=s_pts.cpu(), solution=sol, history=history, e=e, e_clean=e_clean, e_init=e,
        e_theory=e if label == "theory" else None, e_direct=e if label == "direct" else None, loss=loss,
        iterations=0, best_iteration=0, converged=ok, stop_reason=label,
        message=f"{label} kappa0 scored without optimisation", interrupted=False,
        wall_time_s=time.perf_counter() - t_start, placement="fixed", reached=ok,
        reach_distance=0.0 if ok else float("inf"), surrogate=label, optimizer="none", eta=float(eta),
        sigma=target.sigma, n_points=target.n, n_parameters=n)


# -- a batch's results ---------------------------------------------------------------------------------------------
EXACT_RMS = 1e-9  # an RMS residual per coordinate at or below this fraction of S meets exact data (docs/design.md §5)
LACK_OF_FIT = 1.5  # an RMS residual over this many sigma is a model that does not fit the data


def finish(prep, rods, prob: Problem, run: Run, settings, sur_name, n_params, guess, baselines, init, keep_remainder,
           verify, t_start, interrupted, strict: bool = False, stages: int = 0) -> list[DesignResult]:
    """Per rod: the best of {best iterate, initial, theory, direct} (the best iterate alone when `strict`), its
    verdicts, in the target's units. `converged` describes the returned design; `learned_converged` the
    optimiser's own best iterate."""
    b = len(prep)
    everyone = torch.arange(b)
    best = run.best.state(everyone)
    initial = run.initial.state(everyone)
    candidates = _candidates(prep, prob, run, guess, baselines, init, keep_remainder, initial)
    chosen = ["iterate"] * b
    # the pick starts as the best iterate (a copy of run.best's rows, which _assign overwrites: keep its own e)
    pick, best_e, best_ok = best, best.e.clone(), best.ok.clone()
    key = "loss" if prob.q > 1 else "e"  # robust designs compare their expected loss, others e
    learned = _verdicts(prep, prob, run, best, [True] * b)
    meets = [v[0] for v in learned]  # does the design picked so far meet its verdict?
    for name, cand in ({} if strict else candidates).items():
        cand_meets = [v[0] for v in _verdicts(prep, prob, run, cand, [False] * b, resolve=False)]
        for i in range(b):
            # a start replaces the pick where it scores better, but never a converged pick by one that is not
            # (a baseline a hair lower in e whose RMS residual misses the discrepancy level the iterate met)
            if bool(cand.ok[i]) and (not bool(pick.ok[i]) or float(getattr(cand, key)[i])
                                     < float(getattr(pick, key)[i]) * (1.0 - 1e-12)) and (cand_meets[i]
                                                                                          or not meets[i]):
                _assign(pick, i, cand, i)
                chosen[i], meets[i] = name, cand_meets[i]
    converged = _verdicts(prep, prob, run, pick, [c == "iterate" for c in chosen])
    for i in range(b):
        if chosen[i] != "iterate":
            run.notes[i](f"the {chosen[i]} design scores better (e = {float(pick.e[i]):.4g}) than the optimiser's "
                         f"best iterate (e = {float(best_e[i]):.4g}); returning it (chosen: {chosen[i]}, "
                         f"learned_converged: {str(learned[i][0]).lower()})")
        if not converged[i][0] and converged[i][1]:
            run.notes[i](converged[i][1])
        elif chosen[i] != "iterate" and not learned[i][0] and learned[i][1]:
            run.notes[i](f"the optimiser's own design is {learned[i][1]}")
    verdict = None
    live = pick.ok.nonzero().flatten()
    nominal = _nominal_solution(pick.solution, prob)  # (B rows) the solve at the nominal eta
    if verify and live.numel():
        verdict = verify_design(pick.kappa[live], prob.nominal_scene(live), take(nominal, live))
    clean_e = _clean_errors(prep, nominal, prob)
    rows_of = {rod: row for row, rod in enumerate(live.tolist())}  # rod -> its row among the verified
    warnings_of = _warnings_of(None if verdict is None else verdict["warning"], live.numel())
    results = []
    for i, p in enumerate(prep):
        length = p.length
        failed = p.error is not None or run.reason[i] == "init_failed"
        ok = bool(pick.ok[i]) and not failed
        v = dict(stable=None, reached_by_loading=None, loading_distance=None, min_eigenvalue=None, warning=None)
        if verdict is not None and ok:
            row = rows_of[i]
            v = {k: (val[row] if isinstance(val, list) else val) for k, val in verdict.items()
                 if k != "warning"}
            v["warning"] = warnings_of.get(row)
            if v["warning"]:
                run.notes[i](f"warning: {v['warning']}", echo=False)
        kmax = pick.kappa[i].reshape(prob.s_nodes.numel(), -1).norm(dim=-1).max()
        coarse = check_resolution(float(kmax) / length, length, prob.s_nodes.numel(), prob.options.method)
        if coarse and ok:
            v["warning"] = coarse if not v["warning"] else f"{v['warning']}; {coarse}"
            run.notes[i](f"warning: {coarse}", echo=False)  # in the result's warning: no UserWarning as well
        n = p.target.n
        sol = _physical(take(nominal, torch.tensor([i])), length)
        s_points = prob.nominal(pick.stations[i:i + 1])[0, :n] * length
        e_clean = float(clean_e[i]) if ok and p.target.clean is not None else None
        h = run.history[i]
        e_theory, e_direct = (float(candidates[k].e[i]) if k in candidates and bool(candidates[k].ok[i]) else None
                              for k in ("theory", "direct"))
        reach = v["loading_distance"]
        results.append(DesignResult(
            kappa0=(pick.kappa[i] / length).cpu(), s=(prob.s_nodes * length).cpu(),
            curve=(prob.nominal(pick.curve[i:i + 1])[0, :n] * length).cpu(), s_points=s_points.cpu(), solution=sol,
            history=h,
            e=float(pick.e[i]) if ok else math.nan, e_clean=e_clean,
            e_init=float(initial.e[i]) if bool(initial.ok[i]) else math.nan, e_theory=e_theory, e_direct=e_direct,
            loss=float(pick.loss[i]) * length**2, iterations=h["iteration"][-1] if h["iteration"] else 0,
            best_iteration=run.best_iteration[i], converged=converged[i][0] and not failed,
            learned_converged=learned[i][0] and not failed, stop_reason=run.reason[i],
            e_learned=float(best_e[i]) if bool(best_ok[i]) and not failed else math.nan,
            message=run.message[i], wall_time_s=time.perf_counter() - t_start, interrupted=interrupted,
            placement=p.placement, reached=v["reached_by_loading"],
            reach_distance=None if reach is None else reach * length, stable=v["stable"],
            min_eigenvalue=v["min_eigenvalue"], warning=v["warning"], surrogate=sur_name, optimizer=settings.name,
            eta=p.eta, sigma=p.sigma, n_points=n, n_parameters=n_params, sigma_estimated=p.sigma_estimated,
            length=length, length_source=p.length_source, theta0=float(p.target.theta0),
            theta0_source=p.theta0_source, chosen=chosen[i], failed=failed, rod=rods[i], strict_method=strict,
            continuation_stages=stages, dim=prob.dim,
            clamp_frame=None if p.clamp_frame is None else torch.as_tensor(p.clamp_frame).clone(),
            gravity=prob.gravity, b2=prob.space.get("b2", 1.0), twist_ratio=prob.twist_ratio))
    for r in results:
        for cb in run.all_callbacks:
            if hasattr(cb, "on_end"):
                cb.on_end(r)
    return results


def _candidates(prep, prob: Problem, run: Run, guess, baselines, init, keep_remainder, initial) -> dict:
    """The starts a design compares with its best iterate, scored alike: the initial design and, with
    `baselines`, the theory and direct ones (solved from the shape guess, or cold, with the same placement)."""
    b = len(prep)
    everyone = torch.arange(b)
    candidates = {"initial": initial}
    if not baselines:
        return candidates
    for kind in ("theory", "direct"):
        have = torch.tensor([p.base.get(kind) is not None for p in prep])
        if kind == init and keep_remainder:
            candidates[kind] = initial  # the initial design is this baseline itself
            continue
        kap = torch.stack([(p.base[kind] if p.base.get(kind) is not None
                            else torch.zeros(prob.s_nodes.numel(), *(() if prob.dim == 2 else (3,)),
                                             dtype=torch.float64)).to(prob.points) * p.length
                           for p in prep])
        sel = have.nonzero().flatten()
        if sel.numel() == 0:
            continue
        st = prob.score(sel, kappa=kap[sel], init="cold" if guess is None else guess[sel])
        if sel.numel() == b:  # every rod has this baseline: the score's rows are the rods
            candidates[kind] = st
            continue
        full = run.initial.state(everyone)  # a template (a copy); rows without a score are marked not ok
        full.ok = torch.zeros(b, dtype=torch.bool)
        for row, rod in enumerate(sel.tolist()):
            if bool(st.ok[row]):
                _assign(full, rod, st, row)
        candidates[kind] = full
    return candidates


def _verdicts(prep, prob: Problem, run: Run, st: State, own: list[bool],
              resolve: bool = True) -> list[tuple[bool, str | None]]:
    """(converged, why not) of each rod's design st. Converged: a converged solve that meets the discrepancy
    level, or the model's resolution (`resolution`: exact data met), or, for the optimiser's own iterate (own),
    a converged stop; never with an RMS residual over LACK_OF_FIT sigma (the given sigma, or the smooth fit's
    estimate: the data's own noise), unless at the resolution (docs/design.md §5)."""
    rms = run.rms(st)
    out = []
    for i, p in enumerate(prep):
        ok = bool(st.ok[i]) and p.error is None and run.reason[i] != "init_failed"
        level, r = float(run.target_rms[i]), float(rms[i])
        meets = level > 0 and r <= level
        loop = own[i] and run.reason[i] in CONVERGED_STOPS
        exact = ok and not meets and r <= EXACT_RMS
        sigma = (p.sigma or 0.0) / p.length
        if ok and resolve and not (meets or loop or exact) and not (sigma and r > LACK_OF_FIT * sigma):
            # resolve=False: no re-solve (EXACT_RMS alone). A residual over LACK_OF_FIT sigma is never excused by
            # the resolution: a design the grid cannot resolve (a large N vs 2N - 1 difference) has not met data
            # whose noise is known
            exact = r <= float(resolution(prob, st, torch.tensor([i]))[0])
        length = p.length
        if not ok:
            out.append((False, None))
        elif not (meets or loop or exact):
            stop = run.reason[i] if own[i] else f"a baseline, and the optimiser's stop was {run.reason[i]}"
            out.append((False, None if run.reason[i] == "interrupted" else
                        f"not converged: the stop ({stop}) is neither a first-order optimum nor the discrepancy "
                        "level" + (f" (RMS residual {r * length:.3g} > {level * length:.3g})" if level > 0 else "")))
        elif sigma and r > LACK_OF_FIT * sigma and not exact:
            source = "estimated from the smooth fit" if p.sigma_estimated is not None else "given"
            out.append((False, f"not converged: lack of fit: the RMS residual {r * length:.3g} is "
                               f"{r / sigma:.1f} x the data's noise {sigma * length:.3g} ({source}) at the stop "
                               f"({run.reason[i]}); likely causes: loads or a clamp angle other than the data's, "
                               "a surrogate too coarse for the shape (surrogate.degree, solver.n_nodes), or "
                               "points that are not on the rod"))
        else:
            out.append((True, None))
    return out


def resolution(prob: Problem, st: State, rows: torch.Tensor) -> torch.Tensor:
    """(r,) the model's own resolution for the designs of rows (unit frame): EXACT_RMS, or twice the RMS
    difference at the points between the design's solve on N nodes and a re-solve of the same kappa0 on 2N - 1
    (the forward discretisation error; RK4's error on 2N - 1 nodes is a sixteenth of it), whichever is larger.
    rows: rod indices, each among st.idx (st may hold the whole batch or a few rods)."""
    n = prob.s_nodes.numel()
    fine = 2 * n - 1
    at = {rod: k for k, rod in enumerate(st.idx.tolist())}
    pos = torch.tensor([at[rod] for rod in rows.tolist()], dtype=torch.long, device=st.idx.device)
    kappa = st.kappa[pos]
    sol = take(st.solution, solve_rows(pos, st.q))
    if prob.dim == 3:
        return _resolution_space(prob, st, rows, pos, kappa, sol)
    u = torch.linspace(0.0, 1.0, fine, dtype=kappa.dtype)
    guess = torch.stack([torch.from_numpy(np.interp(u.numpy(), prob.s_nodes.cpu().numpy(), th.cpu().numpy()))
                         for th in sol.theta]).to(kappa)
    scene = prob.scene(rows)
    with quiet_grid():
        again = solve(GridCurvature(prob.expand(kappa), 1.0), scene, n_nodes=fine,
                      options=replace(prob.options, segments=None), init=guess)
    stations = st.stations[pos].reshape(rows.numel() * st.q, -1)
    curve = hermite_curve(1.0 / (fine - 1), again.x, again.y, again.theta, stations).reshape(rows.numel(), -1, 2)
    w = prob.residual_weights(rows) > 0
    diff = ((curve - st.curve[pos]).square().sum(-1) * w).sum(1) / (2.0 * w.sum(1))
    res = 2.0 * diff.sqrt()
    return torch.where(again.converged.view(rows.numel(), -1).all(1), res.clamp(min=EXACT_RMS),
                       torch.full_like(res, EXACT_RMS))


def _resolution_space(prob: Problem, st: State, rows, pos, kappa, sol: Solution) -> torch.Tensor:
    """`resolution` in space: the same re-solve on 2N - 1 nodes, u0 read off the same cubic between nodes
    (`GridCurvature`, as the solve reads it), started from the coarse solve's frames and moments."""
    n = prob.s_nodes.numel()
    fine = 2 * n - 1
    u = torch.linspace(0.0, 1.0, fine, dtype=kappa.dtype)
    rows_u = prob.expand(kappa)
    grid = GridCurvature(rows_u.transpose(1, 2).reshape(-1, n), 1.0)(u).reshape(rows_u.shape[0], 3, fine)
    grid = grid.transpose(1, 2)
    coarse = torch.cat((sol.frame.transpose(-1, -2).flatten(-2), sol.m), -1)  # (r, N, 12)
    guess = coarse[:, torch.arange(fine) // 2]
    with quiet_grid():
        again = solve(grid, prob.scene(rows), options=replace(prob.options, segments=None), init=guess)
    stations = st.stations[pos].reshape(rows.numel() * st.q, -1)
    curve = curve_space.space_curve(again.positions, stations, 1.0 / (fine - 1)).reshape(rows.numel(), -1, 3)
    w = prob.residual_weights(rows) > 0
    diff = ((curve - st.curve[pos]).square().sum(-1) * w).sum(1) / (3.0 * w.sum(1))
    res = 2.0 * diff.sqrt()
    return torch.where(again.converged.view(rows.numel(), -1).all(1), res.clamp(min=EXACT_RMS),
                       torch.full_like(res, EXACT_RMS))


def _assign(dst, i: int, src, j: int) -> None:
    """Row i of State dst becomes row j of State src (its solves included)."""
    for f in ("kappa", "stations", "curve", "residual", "rss", "loss", "e", "ok"):
        getattr(dst, f)[i] = getattr(src, f)[j]
    di, sj = solve_rows(torch.tensor([i]), dst.q), solve_rows(torch.tensor([j]), src.q)
    for f in vars(dst.solution):
        if f != "s" and getattr(dst.solution, f) is not None:
            getattr(dst.solution, f)[di] = getattr(src.solution, f)[sj]


def _nominal_solution(sol: Solution, prob: Problem) -> Solution:
    """The solve of every design at its nominal eta (robust designs hold q solves per design)."""
    if prob.q == 1:
        return sol
    return take(sol, torch.arange(sol.theta.shape[0] // prob.q) * prob.q + prob.nominal_q)


def _clean_errors(prep, nominal: Solution, prob: Problem) -> torch.Tensor:
    """e_clean of every rod (unit frame: the distance / S), batched `clean_distance`; nan without clean points."""
    b = len(prep)
    have = [i for i, p in enumerate(prep) if p.target.clean is not None]
    out = torch.full((b,), math.nan, dtype=prob.points.dtype)
    if not have:
        return out
    idx = torch.tensor(have)
    n_max = max(prep[i].target.n for i in have)
    clean = torch.zeros(len(have), n_max, prob.dim, dtype=prob.points.dtype)
    mask = torch.zeros(len(have), n_max, dtype=torch.bool)
    for row, i in enumerate(have):
        n = prep[i].target.n
        clean[row, :n] = torch.as_tensor(prep[i].target.clean, dtype=clean.dtype) / prep[i].length
        mask[row, :n] = True
    sol = take(nominal, idx)
    out[idx] = (clean_distance(sol, prob.eta[idx], clean, mask) if prob.dim == 2 else
                curve_space.clean_distance(sol.positions, clean, mask, 1.0 / (prob.s_nodes.numel() - 1)))
    return out


def _warnings_of(text: str | None, n: int) -> dict[int, str]:
    """Each row's part of verify_design's joined warning ("rod r: ..." per rod when n > 1), by row."""
    if not text:
        return {}
    if n == 1:
        return {0: text}
    out = {}
    for part in text.split(" | "):
        head, sep, rest = part.partition(": ")
        if sep and head.startswith("rod ") and head[4:].isdigit():
            out.setdefault(int(head[4:]), rest)
    return out


def _physical(sol: Solution, length: float) -> Solution:
    """A unit-frame solution in the target's units (s, x, y times S; M times S^2; V, T times S; kappa0 / S)."""
    if length == 1.0:
        return sol
    if sol.model == "spatial":  # frames unchanged; m times S^2, n times S; u0 / S
        starts = sol.starts.clone()
        starts[..., 9:] *= length**2
        return replace(sol, s=sol.s * length, M=sol.M * length**2, V=sol.V * length, T=sol.T * length,
                       x=sol.x * length, y=sol.y * length, z=sol.z * length, kappa0=sol.kappa0 / length,
                       starts=starts, m=sol.m * length**2, n=sol.n * length)
    starts = sol.starts.clone()
    starts[..., 1] *= length**2
    if starts.shape[-1] == 4:
        starts[..., 2:] *= length
    return Solution(s=sol.s * length, theta=sol.theta, M=sol.M * length**2, V=sol.V * length, T=sol.T * length,
                    x=sol.x * length, y=sol.y * length, residual=sol.residual, iterations=sol.iterations,
                    converged=sol.converged, load_steps=sol.load_steps, kappa0=sol.kappa0 / length, starts=starts,
                    newton_blocks=sol.newton_blocks)


__all__ = ["DesignResult", "DesignResults", "EXACT_RMS", "assess", "clean_distance", "curve_errors", "finish",
           "resolution"]
