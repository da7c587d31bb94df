"""Per-target set-up of a design: what the data say about the rod, and where the design starts.

One fit per target (cached on the target) estimates what the data leave open (docs/physics.md §5): the rod
length, the clamp angle and sigma, and where the points sit; the same fit gives the direct baseline and the
shape the first solve starts from. Placement "auto" picks "project" for chord-length or unknown-length targets.
A design of many targets runs `prefit` first, which computes what it can of that for all the targets at once
and leaves it where `prepare` finds it (docs/results/cost.md, "Many targets in one call").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import nn

from ..baselines import direct_kappa0, direct_kappa0_batch, theory_kappa0, theory_kappa0_batch
from ..direct_space import direct_u0_space
from ..gradients import GRADIENTS
from ..scene import Gravity, frame_from_tangent
from ..surrogates import SURROGATES
from ..targets.base import Target
from ..targets.curvefit import fit_target, fit_targets, fit_thetas, in_order
from ..targets.curvefit_space import fit_target_space
from ..targets.fit import fit_theta_tangent, fit_theta_tangents
from ..targets.frame import frame_of
from .settings import INITS, OPTIMIZERS, PLACEMENTS


@dataclass
class Prepared:
    """One target, ready for the batch (physical units)."""

    target: Target  # with the estimated length, theta0 and stations filled in
    eta: float
    placement: str  # "fixed" | "project"
    init: str
    base: dict  # kind -> kappa0 (N,) or None
    weights: np.ndarray  # (n,) mean 1
    sigma: float | None  # given or estimated
    sigma_estimated: float | None
    target_rms: float  # the discrepancy level per residual component (0: none)
    guess: np.ndarray | None  # (N,) theta to start the first solve from
    length_source: str = "given"
    theta0_source: str = "given"
    error: str | None = None  # why the rod cannot be designed (its init failed)
    events: list = field(default_factory=list)
    clamp_frame: np.ndarray | None = None  # (3, 3) rows d1, d2, d3: a design in space (docs/physics.md §9)

    @property
    def length(self) -> float:
        return float(self.target.length)


def _strictly_increasing(target: Target) -> Target:
    """The theory baseline takes tangent angles between consecutive points: projected stations may tie (two
    points with one foot, or points past the tip), so nudge ties apart by 1e-9 S."""
    s = np.asarray(target.s, dtype=float)
    if np.all(np.diff(s) > 0):
        return target
    nudged = np.maximum.accumulate(s) + np.arange(len(s)) * (1e-9 * target.length / len(s))
    nudged *= min(1.0, target.length / nudged[-1])
    return replace(target, s=nudged)


def check_common(surrogate, init, gradient, max_iter, n_nodes, discrepancy, branch) -> None:
    """The arguments every target shares."""
    if isinstance(surrogate, str) and surrogate not in SURROGATES:
        raise ValueError(f"unknown surrogate {surrogate!r}; expected one of {sorted(SURROGATES)} or an nn.Module")
    if not isinstance(surrogate, (str, nn.Module)):
        raise ValueError(f"surrogate must be a name or an nn.Module, got {type(surrogate).__name__}")
    if init not in INITS:
        raise ValueError(f"unknown init {init!r}; expected one of {INITS}")
    if gradient not in GRADIENTS:
        raise ValueError(f"unknown gradient {gradient!r}; expected one of {GRADIENTS}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 0:
        raise ValueError(f"max_iter must be an integer >= 0, got {max_iter!r}")
    if isinstance(n_nodes, bool) or not isinstance(n_nodes, int) or n_nodes < 4:
        raise ValueError(f"n_nodes must be an integer >= 4, got {n_nodes!r}")
    if discrepancy is not None and not (math.isfinite(discrepancy) and discrepancy >= 0):
        raise ValueError(f"discrepancy must be None or a number >= 0, got {discrepancy!r}")
    if branch not in ("target", "loading"):
        raise ValueError(f"branch must be 'target' or 'loading', got {branch!r}")


def check_optimizer(optimizer) -> None:
    if isinstance(optimizer, str) and optimizer not in OPTIMIZERS:
        raise ValueError(f"unknown optimizer {optimizer!r}; expected one of {sorted(OPTIMIZERS)}")
    if not isinstance(optimizer, (str, *OPTIMIZERS.values())):
        raise ValueError(f"optimizer must be a name or one of {[c.__name__ for c in OPTIMIZERS.values()]}, "
                         f"got {type(optimizer).__name__}")


def check_target(target: Target, optimizer, placement, point_sigma) -> None:
    pts = np.asarray(target.points)
    bad = np.flatnonzero(~np.isfinite(pts).all(axis=1))
    if bad.size:
        raise ValueError(f"target.points has NaN or inf in rows {bad[:10].tolist()}")
    if not np.isfinite(target.s).all():
        raise ValueError("target.s has NaN or inf")
    check_optimizer(optimizer)
    if placement == "scale":
        raise ValueError("placement 'scale' is gone: one fitted factor on chord-length s stalls, and from a far "
                         "start it collapses every point onto the clamp; use placement='project' (each point at "
                         "its nearest point of the rod, docs/physics.md §5), which 'auto' picks for such targets")
    if placement not in PLACEMENTS:
        raise ValueError(f"unknown placement {placement!r}; expected one of {PLACEMENTS}")
    if point_sigma is not None:
        ps = np.asarray(point_sigma, dtype=float)
        if ps.shape != (target.n,) or not np.isfinite(ps).all() or (ps <= 0).any():
            raise ValueError(f"point_sigma must be {target.n} finite numbers > 0 (one per point), "
                             f"got shape {ps.shape}")


def _measurement(target: Target) -> tuple:
    """What a fit depends on: targets that share it (the same points at several eta) share their fits."""
    return (target.points.tobytes(), target.s.tobytes(), target.length, target.length_known, target.theta0,
            target.theta0_known, target.sigma)


def prefit(targets: list[Target], etas, init: str, baselines: bool, branch: str, theory_degree: int,
           n_nodes: int, cache: dict, effects=(Gravity(),)) -> None:
    """What `prepare` computes one target at a time, batched over the targets whose rod the data fix (exact s
    and a known length), and left where `prepare` finds it:
    - their fits (`rodnet.targets.curvefit.fit_targets`), cached on the targets, each the one `fit_target`
      gives alone;
    - the direct baseline and the first shape from those fits (`direct_kappa0_batch`), and, where the clamp
      angle is known too, the theory baseline (`fit_theta_tangents`, `theory_kappa0_batch`), in `cache`,
      each the one alone to round-off. A group whose batch fails is left to `prepare`, which says why."""
    fixed = [i for i, t in enumerate(targets) if t.dim == 2 and np.isfinite(t.points).all() and np.isfinite(t.s).all()
             and not t.needs_placement]
    kinds = {init, "theory", "direct"} if baselines else {init}
    if not ("direct" in kinds or branch == "target"):
        fixed = [i for i in fixed if not targets[i].theta0_known]
    fits = fit_targets([targets[i] for i in fixed])
    keys = {i: _measurement(targets[i]) for i in fixed}
    if "direct" in kinds:  # the direct baseline and the guess read the fit alone
        todo = [(i, f) for i, f in zip(fixed, fits) if ("direct", keys[i], etas[i]) not in cache]
        try:
            kappa0 = direct_kappa0_batch([f for _, f in todo], [etas[i] for i, _ in todo], n_nodes, effects)
        except (ValueError, np.linalg.LinAlgError):
            kappa0 = []
        for (i, _), k0 in zip(todo, kappa0):
            cache[("direct", keys[i], etas[i])] = k0
    if branch == "target":  # the first shape: theta of the fit on the nodes
        groups: dict = {}
        for i, f in zip(fixed, fits):
            groups.setdefault((f.basis.key, f.length), []).append((i, f))
        for (_, length), group in groups.items():
            thetas = fit_thetas([f for _, f in group], np.linspace(0.0, length, n_nodes))
            for (i, _), guess in zip(group, thetas):
                cache[("guess", keys[i])] = guess
    if "theory" in kinds:  # the theory baseline reads the target, which prepare changes unless theta0 is known
        _theory_batch([i for i in fixed if targets[i].theta0_known], targets, keys, etas, theory_degree, n_nodes,
                      cache, effects)


def _theory_batch(rows, targets, keys, etas, theory_degree, n_nodes, cache, effects) -> None:
    """The theory baseline of targets[rows] (exact, strictly increasing s; known length and clamp angle),
    batched over those measured at the same s: its theta fits and kappa0 in `cache`, as `prepare` keys them."""
    groups: dict = {}
    for i in rows:
        t = targets[i]
        key = ("theory", keys[i], theory_degree)
        if np.all(np.diff(t.s) > 0) and (key, etas[i]) not in cache:
            groups.setdefault((t.s.tobytes(), float(t.length)), {}).setdefault(key, []).append(i)
    for group in groups.values():
        first = [targets[idx[0]] for idx in group.values()]
        try:
            fits = fit_theta_tangents(np.stack([t.points for t in first]), first[0].s, first[0].length,
                                      theory_degree, np.array([t.theta0 for t in first]))
            pairs = [(key, fit, etas[i]) for (key, idx), fit in zip(group.items(), fits) for i in idx]
            kappa0 = theory_kappa0_batch([f for _, f, _ in pairs], [e for *_, e in pairs], n_nodes,
                                         effects=effects)
        except (ValueError, np.linalg.LinAlgError):
            continue
        for (key, fit, eta), k0 in zip(pairs, kappa0):
            cache[key], cache[(key, eta)] = fit, k0


def prepare(target: Target, eta: float, init: str, placement: str, point_sigma, baselines: bool,
            theory_degree: int, n_nodes: int, discrepancy, branch: str, note, optimizer="gauss_newton",
            cache: dict | None = None, effects=(Gravity(),), space: dict | None = None) -> Prepared:
    """Fit the target once, fill in what it leaves open, compute the baselines and the first shape.

    cache: fits by measurement, shared over the targets of one design call. effects: the scene's loads, in the
    target's units; both baselines carry them (`rodnet.baselines`, a follower along the fit's tip tangent).
    A target in space (points (n, 3)) goes to `prepare_space`; space: its rod's gravity, b2 and twist_ratio."""
    cache = {} if cache is None else cache
    check_target(target, optimizer, placement, point_sigma)
    if target.dim == 3:
        return prepare_space(target, eta, init, placement, point_sigma, n_nodes, discrepancy, branch, note, cache,
                             effects, space or {})
    needs_placement = target.needs_placement
    if placement == "auto":
        placement = "project" if needs_placement else "fixed"
    curve_fit, sigma_estimated = None, None
    length_source = "given" if target.length_known else "estimated"
    theta0_source = "given" if target.theta0_known else "estimated"
    key = _measurement(target)
    if needs_placement or not target.theta0_known or target.sigma is None:  # sigma unknown: the fit estimates it
        curve_fit = cache.get(("curve", key)) or cache.setdefault(("curve", key), fit_target(target))
        updates = {}
        frame = frame_of(target)  # the log speaks the user's units, as the summary line and metrics.json do
        if not target.length_known:
            updates.update(length=curve_fit.length, length_known=True)
            note(f"rod length estimated from the points: {frame.label(curve_fit.length)} (the polyline is "
                 f"{frame.label(float(target.s[-1]))} long); give the length to fix it")
        if not target.theta0_known:
            updates.update(theta0=curve_fit.theta0, theta0_known=True)
        if target.sigma is None:
            sigma_estimated = curve_fit.sigma
            note(f"sigma estimated from the fit residuals: {frame.length(sigma_estimated):.3g} {frame.unit}")
        if placement == "project":  # the feet in the points' order (`in_order`: a jumped foot held every later one)
            stations = in_order(curve_fit.stations / curve_fit.length) * curve_fit.length
            updates.update(s=np.minimum(np.maximum.accumulate(stations), curve_fit.length))
        target = replace(target, **updates)
    length = float(target.length)
    if point_sigma is None:
        weights = np.ones(target.n)
    else:
        ps = np.asarray(point_sigma, dtype=float)
        weights = np.mean(ps**2) / ps**2
    sigma = target.sigma if target.sigma is not None else sigma_estimated
    kinds = sorted({init, "theory", "direct"} if baselines else {init})
    theta_fit = curve_fit
    if theta_fit is None and ("direct" in kinds or branch == "target"):
        theta_fit = cache.get(("theta", key)) or cache.setdefault(("theta", key), fit_target(target))
    base, error, failures = {}, None, {}
    for kind in kinds:
        try:
            if kind == "theory":
                tk = ("theory", _measurement(target), theory_degree)
                if tk not in cache:
                    t = _strictly_increasing(target)
                    cache[tk] = fit_theta_tangent(t.points, t.s, t.length, theory_degree, t.theta0)
                base[kind] = cache[(tk, eta)].clone() if (tk, eta) in cache else \
                    theory_kappa0(cache[tk], eta, n_nodes, effects=effects)
            elif kind == "direct":
                dk = ("direct", key, eta)
                base[kind] = cache[dk].clone() if dk in cache else direct_kappa0(theta_fit, eta, n_nodes, effects)
            else:
                base[kind] = torch.zeros(n_nodes, dtype=torch.float64)
        except (ValueError, np.linalg.LinAlgError) as err:
            note(f"baseline {kind} failed: {err}")
            base[kind], failures[kind] = None, f"baseline {kind} failed: {err}"
        if base[kind] is not None and not bool(torch.isfinite(base[kind]).all()):
            note(f"baseline {kind} failed: it is not finite")
            base[kind] = None
    if base.get(init) is None:
        error = f"init={init!r}: the baseline gave no finite kappa0 ({failures.get(init, 'it is not finite')}); " \
                "try another init"
    target_rms = (discrepancy or 0.0) * (sigma or 0.0)
    if sigma_estimated is not None and curve_fit is not None and placement == "project":
        # an estimated sigma: stop where the smooth fit itself stands (its RMS normal residual), not at sigma,
        # which the estimate may put a little high; plus 5 %: on sharp shapes (letters) the fit bends more freely
        # than the design's surrogate can, and without it a design at 0.88 of the floor stalls short of the level
        target_rms = (discrepancy or 0.0) * 1.05 * math.sqrt(curve_fit.rss / max(curve_fit.n_obs, 1))
    guess = None
    if branch == "target" and theta_fit is not None:
        guess = cache[("guess", key)].copy() if ("guess", key) in cache else \
            np.asarray(theta_fit.theta(np.linspace(0.0, length, n_nodes)), dtype=float)
        if not np.isfinite(guess).all():
            guess = None
    return Prepared(target=target, eta=float(eta), placement=placement, init=init, base=base, weights=weights,
                    sigma=sigma, sigma_estimated=sigma_estimated, target_rms=target_rms, guess=guess,
                    length_source=length_source, theta0_source=theta0_source, error=error)


def _weights(target: Target, point_sigma) -> np.ndarray:
    if point_sigma is None:
        return np.ones(target.n)
    ps = np.asarray(point_sigma, dtype=float)
    return np.mean(ps**2) / ps**2


def _tip_force(effects) -> tuple:
    """The dead tip force (3,) of the effects, in rod weights (target units)."""
    tip = [0.0, 0.0, 0.0]
    for e in effects:
        if hasattr(e, "tip_dead"):
            tip = [a + b for a, b in zip(tip, e.tip_dead())]
    return tuple(tip)


def prepare_space(target: Target, eta: float, init: str, placement: str, point_sigma, n_nodes: int, discrepancy,
                  branch: str, note, cache: dict, effects, space: dict) -> Prepared:
    """`prepare` for a target in space (docs/physics.md §9): one smooth fit in space
    (`rodnet.targets.fit_target_space`) estimates the length, the clamp tangent and sigma where they are
    unknown and places every point; the direct inverse in space (`rodnet.direct_space.direct_u0_space`) on
    that fit is the direct baseline and, with its frames and moments, the shape the first solve starts from.
    The paper's theory baseline is planar: a design in space has none (init="theory" is refused)."""
    if init == "theory":
        raise ValueError("init='theory' is the paper's planar baseline; a target in space (points (n, 3)) starts "
                         "from init='direct', 'zero' or 'random'")
    needs_placement = target.needs_placement
    if placement == "auto":
        placement = "project" if needs_placement else "fixed"
    length_source = "given" if target.length_known else "estimated"
    tangent_source = "given" if target.clamp_tangent_known else "estimated"
    key = ("space",) + _measurement(target) + (target.clamp_tangent.tobytes(), target.clamp_tangent_known)
    fit = cache.get(("curve", key)) or cache.setdefault(("curve", key), fit_target_space(target))
    frame = frame_of(target)
    updates, sigma_estimated = {}, None
    if not target.length_known:
        updates.update(length=fit.length, length_known=True)
        note(f"rod length estimated from the points: {frame.label(fit.length)} (the polyline is "
             f"{frame.label(float(target.s[-1]))} long); give the length to fix it")
    if not target.clamp_tangent_known:
        updates.update(clamp_tangent=np.asarray(fit.tangent, dtype=float), clamp_tangent_known=True)
        note(f"clamp tangent estimated from the points: ({', '.join(f'{v:.4f}' for v in fit.tangent)})")
    if target.sigma is None:
        sigma_estimated = float(fit.sigma)
        note(f"sigma estimated from the fit residuals: {frame.length(sigma_estimated):.3g} {frame.unit}")
    if placement == "project":
        stations = in_order(fit.stations / fit.length) * fit.length
        updates.update(s=np.minimum(np.maximum.accumulate(stations), fit.length))
    target = replace(target, **updates)
    length = float(target.length)
    clamp_frame = frame_from_tangent(torch.as_tensor(target.clamp_tangent, dtype=torch.float64)).numpy()
    sigma = target.sigma if target.sigma is not None else sigma_estimated
    base, error, guess = {}, None, None
    try:
        inv = direct_u0_space(lambda q: tuple(torch.as_tensor(v)[None] for v in fit.derivatives(q.numpy())), eta,
                              length, n_nodes=n_nodes, b2=space.get("b2", 1.0),
                              twist_ratio=space.get("twist_ratio", 2.0 / 3.0),
                              gravity=space.get("gravity", (0.0, -1.0, 0.0)), tip=_tip_force(effects),
                              clamp_frame=torch.as_tensor(clamp_frame))
        base["direct"] = inv.u0[0].to(torch.float64)
        if branch == "target":
            guess = torch.cat((inv.frame[0].transpose(-1, -2).flatten(-2), inv.m[0]), -1).numpy()
    except (ValueError, np.linalg.LinAlgError) as err:
        note(f"baseline direct failed: {err}")
        base["direct"] = None
    if base["direct"] is not None and not bool(torch.isfinite(base["direct"]).all()):
        note("baseline direct failed: it is not finite")
        base["direct"], guess = None, None
    if init == "zero":
        base["zero"] = torch.zeros(n_nodes, 3, dtype=torch.float64)
    elif init == "random":
        base["random"] = torch.zeros(n_nodes, 3, dtype=torch.float64)
    if base.get(init) is None:
        error = f"init={init!r}: the direct inverse in space gave no finite u0; try init='zero'"
    target_rms = (discrepancy or 0.0) * (sigma or 0.0)
    if sigma_estimated is not None and placement == "project":  # as in the plane: where the smooth fit stands
        target_rms = (discrepancy or 0.0) * 1.05 * math.sqrt(fit.rss / max(fit.n_obs, 1))
    return Prepared(target=target, eta=float(eta), placement=placement, init=init, base=base,
                    weights=_weights(target, point_sigma), sigma=sigma, sigma_estimated=sigma_estimated,
                    target_rms=target_rms, guess=guess, length_source=length_source, theta0_source=tangent_source,
                    error=error, clamp_frame=clamp_frame)


__all__ = ["Prepared", "check_common", "check_optimizer", "check_target", "prefit", "prepare", "prepare_space"]
