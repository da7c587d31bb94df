"""Two non-iterative inverse designs and the paper's error metric.

- `theory_inverse`: the paper's theoretical framework (`eq:inverse_theory`, `eq:inverse_BC`, `eq:inverse_IC`):
  fit theta(s) by polynomial regression of a fixed degree, then solve a linear second-order boundary value
  problem for kappa0' and integrate it from the free end.
- `direct_inverse`: the statics shortcut of docs/physics.md §3, kappa0 = theta' - eta * Mbar with
  Mbar(s) = -int_s^S (x(t) - x(s)) dt = -int_s^S (S - t) cos(theta(t)) dt, on the target's noise-aware fit of
  theta (`rodnet.targets.curvefit.fit_target`, fitted once per target and cached).
- `evaluate_e`: solve the forward rod for a designed kappa0 and score it as the paper does.

Both inverses take the scene's `effects` (default gravity alone): every load the solver simulates is known in
closed form along a *given* shape (docs/physics.md §2.2). The force on the hanging part [s, S] is
N(s) = q (S - s) + P, with q the distributed dead load (gravity: (0, -weight)) and P the tip force: a dead
`TipForce` as it is, a `TipFollowerForce` along the target's own tip tangent (theta(S) of the fit). Then
V = Nx sin(theta) - Ny cos(theta), Mbar(s) = -int_s^S V dt, and kappa0 = theta' - eta Mbar.

A note on the two: for gravity alone the internal force is V = (S - s) cos(theta), T = (s - S) sin(theta)
for *any* curve theta (docs/physics.md §2), and kappa0' = theta'' - eta V then solves `eq:inverse_theory` with its
boundary conditions exactly. So on the same theta fit the two agree wherever the theory's boundary value
problem is well posed; what makes the paper's theory fragile is the fit (a fixed degree from noisy tangent
angles) and the ill-posed cases (below), not the formula.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch
from numpy.polynomial import legendre as L
from scipy.interpolate import CubicSpline

from .scene import Gravity, Scene
from .shooting import Solution, SolverOptions, solve
from .targets.base import Target
from .targets.curvefit import CurveFit, fit_curve, fit_target, fit_thetas
from .targets.fit import ThetaFit, fit_theta_auto, fit_theta_positions, fit_theta_tangent, legendre_basis
from .targets.geometry import Quadrature

THETA_SOURCES = ("tangent", "positions")
DIRECT_CHUNK = 128  # fits per pass of the batched direct baseline (its (chunk, quadrature nodes) arrays)
THEORY_CHUNK = 2**22  # floats of stacked theory least-squares problems per pass (32 MiB)


def _check_common(target: Target, eta: float, n_nodes: int) -> None:
    if not isinstance(target, Target):
        raise ValueError(f"target must be a rodnet.targets.Target, got {type(target).__name__}")
    if not (isinstance(eta, (int, float)) and math.isfinite(eta) and eta >= 0):
        raise ValueError(f"eta must be a finite number >= 0, got {eta!r}")
    if not (isinstance(n_nodes, (int, np.integer)) and n_nodes >= 2):
        raise ValueError(f"n_nodes must be an integer >= 2, got {n_nodes!r}")


def hanging_loads(effects, tip_angle: float) -> tuple[np.ndarray, np.ndarray]:
    """(q, P): the distributed dead load q (2,) and the tip force P (2,) of `effects` on a shape whose tip angle
    is tip_angle (a follower force points along (cos, sin) of it), both in units of rho*A*g."""
    q, tip, follower = _load_vectors(tuple(effects))
    return q.copy(), tip + follower * np.array([math.cos(tip_angle), math.sin(tip_angle)])


@lru_cache(maxsize=64)
def _load_vectors(effects: tuple) -> tuple[np.ndarray, np.ndarray, float]:
    """q (2,), the dead tip force (2,) and the follower tension of `effects` (frozen dataclasses, hashable),
    once per scene: building a Scene and its tensors cost more than the baseline's arithmetic."""
    loads = Scene(effects=effects).load_tensors(1, torch.float64, "cpu")
    return loads["q"].numpy(), loads["tip"].numpy(), float(loads["follower"])


@lru_cache(maxsize=64)
def _moment_quadrature(s_bytes: bytes, length: float) -> Quadrature:
    """The quadrature of `_hanging_moment` on stations s (N,) + [S]; the same for every rod of a length."""
    return Quadrature(np.append(np.frombuffer(s_bytes), length), length)


def _hanging_moment(fit: ThetaFit | CurveFit, s: np.ndarray, effects=(Gravity(),)) -> np.ndarray:
    """Mbar(s) = -int_s^S V(t) dt at sorted s (N,), V = Nx sin(theta) - Ny cos(theta), N(t) = q (S - t) + P: the
    moment of the hanging part and its loads (docs/physics.md §2.2, §3.1). Gravity alone: -int (S - t) cos."""
    length = fit.length
    q, tip = hanging_loads(effects, float(fit.theta(np.array([length]))[0]))
    quad = _moment_quadrature(np.ascontiguousarray(s, dtype=np.float64).tobytes(), float(length))
    t = quad.nodes
    theta = fit.theta(t)
    nx, ny = q[0] * (length - t) + tip[0], q[1] * (length - t) + tip[1]
    cum = quad.cumulative(nx * np.sin(theta) - ny * np.cos(theta))
    return -(cum[-1] - cum[:-1])


def direct_kappa0(fit: ThetaFit | CurveFit, eta: float, n_nodes: int, effects=(Gravity(),)) -> torch.Tensor:
    """kappa0 = theta' - eta * Mbar on N uniform nodes over [0, S], S = fit.length, from a theta fit (anything
    with .theta(s, derivative) and .length) under `effects` (`_hanging_moment`); (N,) float64."""
    s = np.linspace(0.0, fit.length, n_nodes)
    return torch.from_numpy(fit.theta(s, 1) - eta * _hanging_moment(fit, s, effects))


def direct_kappa0_batch(fits: list[CurveFit], etas, n_nodes: int, effects=(Gravity(),)) -> list[torch.Tensor]:
    """`direct_kappa0` of many smooth fits at once, eta per fit: kappa0 (N,) float64 each.

    Fits of one basis and length share their basis matrices on the nodes and the moment's quadrature
    (memoised), so theta and theta' of all of them are one stacked product each."""
    etas = np.asarray(etas, dtype=np.float64).reshape(-1)
    groups: dict = {}
    for i, f in enumerate(fits):
        groups.setdefault((f.basis.key, float(f.length)), []).append(i)
    out: list = [None] * len(fits)
    for (_, length), group in groups.items():
        s = np.linspace(0.0, length, n_nodes)
        quad = _moment_quadrature(s.tobytes(), length)
        t = quad.nodes
        for k in range(0, len(group), DIRECT_CHUNK):
            idx = group[k:k + DIRECT_CHUNK]
            part = [fits[i] for i in idx]
            loads = [hanging_loads(effects, float(tip)) for tip in fit_thetas(part, np.array([length]))[:, 0]]
            q, tips = loads[0][0], np.stack([load[1] for load in loads])
            th = fit_thetas(part, t)
            nx, ny = q[0] * (length - t) + tips[:, :1], q[1] * (length - t) + tips[:, 1:]
            cum = quad.cumulative(nx * np.sin(th) - ny * np.cos(th))
            kappa0 = fit_thetas(part, s, 1) + etas[idx, None] * (cum[:, -1:] - cum[:, :-1])
            for i, k0 in zip(idx, kappa0):
                out[i] = torch.from_numpy(k0)
    return out


def direct_inverse(target: Target, eta: float, n_nodes: int = 101, degree: int | None = None,
                   fit: ThetaFit | CurveFit | None = None, degrees=None, effects=(Gravity(),)) -> torch.Tensor:
    """The direct statics inverse (docs/physics.md §3): kappa0 (N,) float64 on N uniform nodes over [0, S],
    S = target.length.

    theta(s) is the target's fit (`fit_target`, cached in target.meta): at its exact s a penalised Legendre
    series, smoothed by robust UBRE when target.sigma > 0 is known and robust GCV otherwise; at chord-length s a
    P-spline with every point at its foot (docs/physics.md §5). A target whose length is unknown is fitted
    with S = target.length and theta0 = target.theta0 taken as known, since that is the rod the kappa0 is
    for (the design estimates them with `fit_target` first). degree: a fixed-degree `fit_theta_positions`
    instead; degrees: the largest is the Legendre degree of the fit (`fit_theta_auto`). A ready `fit` can be
    passed instead. effects: the scene's loads (module note; a follower force along the fit's tip tangent).
    """
    _check_common(target, eta, n_nodes)
    if fit is None:
        chord = target.s_is_chord
        if degree is not None:
            fit = fit_theta_positions(target.points, target.s, target.length, degree, target.theta0,
                                      fit_scale=chord)
        elif degrees is not None:
            fit = fit_theta_auto(target.points, target.s, target.length, target.theta0, target.sigma,
                                 s_is_chord=chord, degrees=degrees)
        elif target.length_known:
            fit = fit_target(target)
        else:
            fit = fit_curve(target.points, target.s, target.length, target.theta0, target.sigma,
                            placement="project")
    return direct_kappa0(fit, eta, n_nodes, effects)


def theory_inverse(target: Target, eta: float, degree: int = 11, n_nodes: int = 101,
                   theta_from: str = "tangent", modes: int | None = None,
                   regularization: float = 1e-9, effects=(Gravity(),)) -> torch.Tensor:
    """The paper's theoretical framework: kappa0 (N,) float64 on N uniform nodes over [0, S].

    1. theta(s): Legendre polynomial regression of degree `degree` on target.s, with theta(0) = target.theta0,
       from the tangent angles of the points (`theta_from="tangent"`, the paper's route) or by least squares
       on the positions (`"positions"`).
    2. With u = kappa0', solve `eq:inverse_theory`,
           theta' u'' - theta'' u' + theta'^3 u = theta' theta'''' - theta'' theta'''
                - theta'' (eta cos(theta) - theta'^3) - 2 eta theta'^2 sin(theta),
       with `eq:inverse_BC` u(0) = theta''(0) - eta S cos(theta(0)), u(S) = theta''(S) (the paper writes
       eta cos(theta0) for S = 1), and integrate with `eq:inverse_IC` kappa0(S) = theta'(S).
       The sign of the last term is +2 eta theta'^2 sin(theta) once moved to the left, not the paper's -2:
       re-deriving it from `eq:ODE` (T' = sin(theta) - V theta') gives +, and only + is solved by the exact
       kappa0 of a known rod (tests/test_baselines.py checks this against the forward solver).
    3. Under other loads (`effects`) the same elimination with a distributed load q = (qx, qy) gives
           theta' u'' - theta'' u' + theta'^3 u = theta' theta'''' - theta'' theta''' + theta'^3 theta''
                - eta (2 g_t theta'^2 - g_n theta''),
       g_n = qy cos(theta) - qx sin(theta), g_t = -qx cos(theta) - qy sin(theta) (gravity: g_n = -cos, g_t = sin,
       the equation above); a tip force P only moves the boundary conditions, u = theta'' - eta V at both ends
       with V = Nx sin(theta) - Ny cos(theta), N(s) = q (S - s) + P (a follower's P along the fit's tip tangent).

    How it stays finite where theta' ~ 0: the printed equation comes from dividing by theta' (to eliminate T);
    we never divide. u is a Legendre series with `modes` terms, and the equation is imposed in its
    multiplied-out form above at oversampled Chebyshev points by least squares, with each row scaled to unit
    size. Where theta' = 0 the row degenerates to the first-order condition -theta''(u' - theta''' - eta cos)
    = 0, which the exact solution satisfies, instead of blowing up. A Tikhonov term `regularization` * |c|
    on the series coefficients (relative to the equilibrated rows) keeps the least-squares problem full rank
    where theta' and theta'' vanish together (straight stretches) and when theta(S) - theta(0) is a multiple
    of pi: then the two boundary conditions do not fix the tip-load component of the force (a cos(theta) +
    b sin(theta) solves the homogeneous equation), the framework itself is ill-posed, and the minimum-norm
    answer it returns is generally wrong (e.g. a full circle).
    """
    _check_common(target, eta, n_nodes)
    if theta_from not in THETA_SOURCES:
        raise ValueError(f"theta_from must be one of {THETA_SOURCES}, got {theta_from!r}")
    if theta_from == "tangent":
        fit = fit_theta_tangent(target.points, target.s, target.length, degree, target.theta0)
    else:
        fit = fit_theta_positions(target.points, target.s, target.length, degree, target.theta0)
    return theory_kappa0(fit, eta, n_nodes, modes, regularization, effects)


def theory_kappa0(fit: ThetaFit, eta: float, n_nodes: int, modes: int | None = None,
                  regularization: float = 1e-9, effects=(Gravity(),)) -> torch.Tensor:
    """Solve `eq:inverse_theory` + `eq:inverse_BC` + `eq:inverse_IC` for a theta fit; see `theory_inverse`."""
    return theory_kappa0_batch([fit], [eta], n_nodes, modes, regularization, effects)[0]


def _modes(fits: list[ThetaFit], etas: np.ndarray, modes: int | None) -> np.ndarray:
    """The Legendre terms p of each fit's u = kappa0' (`theory_inverse`): more for more turning and load."""
    if modes:
        return np.full(len(fits), int(modes))
    out = np.zeros(len(fits), dtype=np.int64)
    for key, idx in _groups(fits).items():
        length, degree = key
        probe = np.linspace(0.0, length, 2001)
        turning = np.abs(_thetas([fits[i] for i in idx], probe, 1)).mean(1) * length  # each fit's total turning
        sqrt_load = np.sqrt(etas[idx] * length**3)
        out[idx] = [int(min(400, 40 + 2 * degree + 2 * t + 2 * w)) for t, w in zip(turning, sqrt_load)]
    return out


def _groups(fits, extra=None) -> dict:
    """Indices of the fits by (length, degree) (and extra[i] when given)."""
    groups: dict = {}
    for i, f in enumerate(fits):
        key = (float(f.length), f.degree) + (() if extra is None else (int(extra[i]),))
        groups.setdefault(key, []).append(i)
    return groups


def _thetas(fits: list, s: np.ndarray, k: int) -> np.ndarray:
    """d^k theta / ds^k of B fits of one length and degree at s (m,): (B, m); `ThetaFit`s (Legendre series)
    through the memoised basis, anything else with .theta(s, derivative) one at a time."""
    if all(isinstance(f, ThetaFit) for f in fits):
        coef = np.stack([f.coef for f in fits])[:, :, None]
        return np.matmul(legendre_basis(s, fits[0].length, fits[0].degree, k), coef)[:, :, 0]
    return np.stack([np.asarray(f.theta(s, k), dtype=np.float64) for f in fits])


def theory_kappa0_batch(fits: list[ThetaFit], etas, n_nodes: int, modes: int | None = None,
                        regularization: float = 1e-9, effects=(Gravity(),)) -> list[torch.Tensor]:
    """`theory_kappa0` of many theta fits at once, eta per fit: kappa0 (N,) float64 each.

    Fits of one length, degree and number of modes p share their collocation points and bases, and their
    least-squares problems, (4 p + 2, p) each, are solved stacked (one QR for each, in C), so each kappa0 is
    the one of the fit alone to round-off. Why QR and not numpy's lstsq (an SVD): the regularisation rows
    keep every problem full rank, where QR gives the same solution at a third of the cost."""
    etas = np.asarray(etas, dtype=np.float64).reshape(-1)
    out: list = [None] * len(fits)
    for (length, _, p), idx in _groups(fits, _modes(fits, etas, modes)).items():
        chunk = max(1, THEORY_CHUNK // (4 * p * p))  # the stacked problems' size in floats, at most about this
        for k in range(0, len(idx), chunk):
            rows = idx[k:k + chunk]
            for i, kappa0 in zip(rows, _theory_group([fits[i] for i in rows], etas[rows], length, p, n_nodes,
                                                     regularization, effects)):
                out[i] = torch.from_numpy(kappa0)
    return out


def _theory_group(fits, etas, length, p, n_nodes, regularization, effects) -> np.ndarray:
    """`theory_kappa0_batch` for B fits of one length and degree with p modes: kappa0 (B, N).

    The least-squares problems are built in place as [A b] (B, 4 p + 2, p + 1): the collocation rows, each
    scaled to unit size, the two boundary rows, the regularisation rows."""
    m, nb = 3 * p, len(fits)
    sc = 0.5 * length * (1.0 - np.cos(np.pi * (np.arange(m) + 0.5) / m))  # Chebyshev points in (0, S)
    th = [_thetas(fits, sc, k) for k in range(5)]  # (B, m) each
    b0, b1, b2 = (legendre_basis(sc, length, p - 1, k) for k in range(3))
    t1, t2 = th[1][:, :, None], th[2][:, :, None]
    aug = np.zeros((nb, m + 2 + p, p + 1))
    op = aug[:, :m, :p]
    np.multiply(t1, b2, out=op)
    op -= t2 * b1
    op += t1**3 * b0  # (B, m, p)
    ends = np.array([0.0, length])
    th_ends = np.stack([_thetas(fits, ends, k) for k in range(3)])  # (3, B, 2)
    loads = [hanging_loads(effects, float(tip)) for tip in th_ends[0, :, 1]]
    qx, qy = loads[0][0]
    tip = np.stack([load[1] for load in loads])  # (B, 2)
    g_n = qy * np.cos(th[0]) - qx * np.sin(th[0])
    g_t = -qx * np.cos(th[0]) - qy * np.sin(th[0])
    rhs = (th[1] * th[4] - th[2] * th[3] + th[2] * th[1] ** 3
           - etas[:, None] * (2.0 * g_t * th[1] ** 2 - g_n * th[2]))
    row = np.abs(op).max(axis=2)
    row = np.maximum(row, 1e-12 * row.max(axis=1, keepdims=True))
    op /= row[:, :, None]
    aug[:, :m, p] = rhs / row
    bc_op = legendre_basis(ends, length, p - 1)
    nx = qx * (length - ends)[None, :] + tip[:, :1]
    ny = qy * (length - ends)[None, :] + tip[:, 1:]
    bc_rhs = th_ends[2] - etas[:, None] * (nx * np.sin(th_ends[0]) - ny * np.cos(th_ends[0]))
    bc_w = 1e3 * np.abs(bc_op).max()
    aug[:, m:m + 2, :p], aug[:, m:m + 2, p] = bc_w * bc_op, bc_w * bc_rhs
    aug[:, m + 2:, :p] = regularization * np.eye(p)
    if regularization > 0:  # full rank: [A b] = Q R, c = R^-1 (Q^T b)
        r = np.linalg.qr(aug, mode="r")
        c = np.linalg.solve(r[:, :p, :p], r[:, :p, p:])[:, :, 0]
    else:  # the minimum-norm least-squares solution, one at a time
        c = np.stack([np.linalg.lstsq(ai[:, :p], ai[:, p], rcond=None)[0] for ai in aug])
    anti = L.legint(c.T) * (0.5 * length)  # (p + 1, B): antiderivative in s of u = sum c_j P_j(u(s))
    u_of = 2.0 * np.linspace(0.0, length, n_nodes) / length - 1.0
    return th_ends[1][:, 1:] - (L.legval(1.0, anti)[:, None] - L.legval(u_of, anti))


@dataclass
class Evaluation:
    """The paper's score of a design, and the truth when it is known.

    e: mean_i |Gamma(s_i) - Gamma_m,i| / S against the measured points (index-matched, the paper's metric).
    e_clean: mean distance from the clean points to the deformed curve / S (None without clean points).
    converged: whether the forward solve found the equilibrium. solution: the forward `Solution`.
    """

    e: float
    e_clean: float | None
    converged: bool
    solution: Solution


def evaluate_e(kappa0: torch.Tensor, target: Target, eta: float, n_nodes: int | None = None,
               options: SolverOptions | None = None, effects=(Gravity(),)) -> Evaluation:
    """Solve the rod with natural curvature kappa0 (N,) on uniform nodes over [0, S] and score it.

    The scene is `effects` (default gravity alone) with eta, S = target.length and clamp angle target.theta0 at
    the origin.
    n_nodes: the forward grid; kappa0 is interpolated onto it (cubic) when it differs from N.
    e and e_clean are the design's own scores (`rodnet.inverse.result.curve_errors`: Gamma(s_i) by cubic Hermite
    interpolation at s_i clipped to [0, S], e_clean with every clean point at its foot on the deformed curve),
    so a baseline and a design are scored alike.
    """
    # imported here, not at the top: rodnet.inverse imports this module (for its baselines)
    from .inverse.result import curve_errors

    _check_common(target, eta, 2 if n_nodes is None else n_nodes)
    kappa0 = torch.as_tensor(kappa0, dtype=torch.float64)
    if kappa0.ndim != 1 or kappa0.numel() < 2:
        raise ValueError(f"kappa0 must have shape (N,) with N >= 2, got {tuple(kappa0.shape)}")
    length = target.length
    if n_nodes is not None and n_nodes != kappa0.numel():
        grid = np.linspace(0.0, length, kappa0.numel())
        kappa0 = torch.from_numpy(CubicSpline(grid, kappa0.numpy())(np.linspace(0.0, length, n_nodes)))
    sol = solve(kappa0[None], Scene(eta=float(eta), length=length, theta0=target.theta0,
                                   effects=tuple(effects)), options=options)
    s_points = torch.from_numpy(np.clip(np.asarray(target.s, dtype=np.float64), 0.0, length))
    e, e_clean, _ = curve_errors(sol, np.asarray(target.points), s_points, target.clean, length, float(eta))
    return Evaluation(e=e, e_clean=e_clean, converged=bool(sol.converged[0]), solution=sol)
