"""Smooth fits of the tangent angle theta(s) from measured points, as a Legendre series in u = 2 s / S - 1.

Why Legendre on the normalised arc length: the monomial basis the paper uses has a condition number that grows
like ~4^degree on [0, 1]; Legendre polynomials are orthogonal there, so degrees 20-40 stay well conditioned
and the derivatives theta', ..., theta'''' are exact polynomial derivatives.

Two ways to fit, both with the clamp angle theta(0) = theta0 imposed when it is known:
- `fit_theta_tangent`: the paper's route. Tangent angles at the points from cubic splines x(s), y(s), then
  linear least squares. Fast, but the angles carry noise ~ sigma * sqrt(2) / h, so it amplifies noise.
- `fit_theta_positions`: nonlinear least squares on the positions, Gamma(s_i) = int_0^{s_i} (cos, sin)(theta),
  by Levenberg-Marquardt with the exact Jacobian. Optionally one scale factor on the s_i is fitted as well,
  which removes the drift that chord-length s_i of noisy points carry (docs/physics.md §5).
`fit_theta_auto` picks the degree of a positions fit from the noise: the discrepancy principle when sigma is
known, generalised cross-validation (GCV) when it is not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.polynomial import legendre as L
from scipy.interpolate import CubicSpline, make_smoothing_spline
from scipy.optimize import least_squares

from .geometry import Quadrature, positions_from_theta


def legendre_basis(s: np.ndarray, length: float, degree: int, derivative: int = 0) -> np.ndarray:
    """d^k/ds^k of P_j(2 s / S - 1) for j = 0..degree at s (m,); returns (m, degree + 1)."""
    u = 2.0 * np.asarray(s, dtype=np.float64) / length - 1.0
    if derivative == 0:
        return L.legvander(u, degree)
    if derivative > degree:
        return np.zeros((u.size, degree + 1))
    lower = L.legder(np.eye(degree + 1), derivative, axis=0)  # (degree+1-k, degree+1)
    return L.legvander(u, degree - derivative) @ lower * (2.0 / length) ** derivative


@dataclass(frozen=True)
class ThetaFit:
    """theta(s) = sum_j coef[j] P_j(2 s / S - 1) on [0, S].

    scale: the factor the measured s_i were multiplied by to place the points on the fitted curve (1 when s
    was used as given). rss: residual sum of squares of the fit (positions, or angles for a tangent fit) over
    n_obs scalar residuals with n_params free parameters (stations included when they were fitted).
    """

    coef: np.ndarray
    length: float
    scale: float = 1.0
    rss: float = 0.0
    n_obs: int = 0
    n_params: int = 0
    kind: str = "positions"
    stations: np.ndarray | None = None  # (n,) fitted arc-length positions of the points, when fitted

    @property
    def degree(self) -> int:
        return len(self.coef) - 1

    def theta(self, s, derivative: int = 0) -> np.ndarray:
        """theta or its derivative of order `derivative` at s (m,); returns (m,)."""
        c = L.legder(self.coef, derivative) * (2.0 / self.length) ** derivative if derivative else self.coef
        return L.legval(2.0 * np.asarray(s, dtype=np.float64) / self.length - 1.0, c)

    def positions(self, s) -> np.ndarray:
        """Gamma(s) (m, 2) of the fitted curve clamped at the origin, at s (m,) >= 0 in any order."""
        return positions_from_theta(self.theta, s, self.length)


def _design(s: np.ndarray, length: float, degree: int, theta0: float | None):
    """Basis (m, p) and offset (m,) with theta = offset + basis @ c; theta(0) = theta0 built in if given."""
    full = legendre_basis(s, length, degree)
    if theta0 is None:
        return full, np.zeros(len(s))
    at_clamp = (-1.0) ** np.arange(1, degree + 1)  # P_j(-1)
    return full[:, 1:] - at_clamp, np.full(len(s), float(theta0))


def _coef(c: np.ndarray, degree: int, theta0: float | None) -> np.ndarray:
    if theta0 is None:
        return np.asarray(c, dtype=np.float64).copy()
    at_clamp = (-1.0) ** np.arange(1, degree + 1)
    return np.concatenate(([theta0 - float(at_clamp @ c)], c))


def _free(coef: np.ndarray, theta0: float | None) -> np.ndarray:
    return coef.copy() if theta0 is None else coef[1:].copy()


def _check(points, s, length, degree):
    points = np.asarray(points, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2 or s.shape != (len(points),):
        raise ValueError(f"points must be (n, 2) and s (n,), got {points.shape} and {s.shape}")
    if not (isinstance(degree, (int, np.integer)) and degree >= 1):
        raise ValueError(f"degree must be an integer >= 1, got {degree!r}")
    if not length > 0:
        raise ValueError(f"length must be > 0, got {length!r}")
    return points, s


def tangent_angles(points: np.ndarray, s: np.ndarray, theta0: float | None = None,
                   smooth: bool = False) -> np.ndarray:
    """Unwrapped tangent angles (n,) at the points from cubic splines x(s), y(s) (as the paper's code).

    The branch is chosen so that the first angle is nearest theta0 when it is given. smooth=True uses
    smoothing splines with a GCV-chosen penalty instead (scipy's make_smoothing_spline): the start of the
    positions fit, where raw spline angles of noisy points (noise ~ sigma sqrt(2) / h) would mislead it.
    """
    ds = np.diff(s)
    if np.any(ds <= 0):
        raise ValueError("s must be strictly increasing to take tangent angles")
    spline = make_smoothing_spline if smooth else CubicSpline
    dx = spline(s, points[:, 0]).derivative()(s)
    dy = spline(s, points[:, 1]).derivative()(s)
    angles = np.unwrap(np.arctan2(dy, dx))
    if theta0 is not None:
        angles += 2.0 * math.pi * round((theta0 - angles[0]) / (2.0 * math.pi))
    return angles


def fit_theta_tangent(points, s, length: float, degree: int, theta0: float | None = None,
                      smooth: bool = False) -> ThetaFit:
    """Linear least-squares Legendre fit of degree `degree` to the tangent angles of the points
    (`tangent_angles`; smooth=False is the paper's route)."""
    points, s = _check(points, s, length, degree)
    angles = tangent_angles(points, s, theta0, smooth)
    basis, offset = _design(s, length, degree, theta0)
    c, *_ = np.linalg.lstsq(basis, angles - offset, rcond=None)
    rss = float(((basis @ c + offset - angles) ** 2).sum())
    return ThetaFit(_coef(c, degree, theta0), float(length), 1.0, rss, len(s), basis.shape[1], "tangent")


def fit_theta_positions(points, s, length: float, degree: int, theta0: float | None = None,
                        fit_scale: bool = False, init: ThetaFit | None = None,
                        sorted_ok: bool = True, angles: np.ndarray | None = None) -> ThetaFit:
    """Levenberg-Marquardt fit of theta (degree `degree`) to the positions, the clamp at the origin.

    Residuals: Gamma(scale * s_i) - points_i for all n points and both axes (2n residuals). With fit_scale the
    factor `scale` on s_i is a free parameter (start: S / s_n), else it is 1. `init` warm-starts from another
    fit (its coefficients are padded or cut to `degree`); a fit to smoothed tangent angles (`angles`, computed
    when not given) is the other start, and the better of the two is used. That needs increasing s; pass
    sorted_ok=False with stations in any order and an `init`.
    """
    points, s = _check(points, s, length, degree)
    if not sorted_ok:
        order = np.argsort(s, kind="stable")
        points, s = points[order], s[order]
    starts = []
    if init is not None:
        starts.append((init.coef, init.scale if fit_scale else 1.0))
    if sorted_ok and np.all(np.diff(s) > 0):
        if angles is None:
            angles = tangent_angles(points, s, theta0, smooth=True)
        basis, offset = _design(s, length, min(degree, max(1, len(s) // 3)), theta0)
        c, *_ = np.linalg.lstsq(basis, angles - offset, rcond=None)
        coef = _coef(c, basis.shape[1] - (theta0 is None), theta0)
        starts.append((coef, length / s[-1] if fit_scale else 1.0))
    if not starts:
        raise ValueError("fit_theta_positions needs increasing s or an init to start from")
    n_c = degree + (0 if theta0 is not None else 1)

    def start_vector(coef0, scale0):
        coef0 = np.pad(coef0, (0, max(0, degree + 1 - len(coef0))))[: degree + 1]
        if theta0 is not None:
            coef0 = _coef(coef0[1:], degree, theta0)
        x0 = _free(coef0, theta0)
        return np.append(x0, scale0) if fit_scale else x0

    fixed = {}  # with s fixed the quadrature and the basis at its nodes never change: build them once

    def model(x):
        scale = x[n_c] if fit_scale else 1.0
        st = scale * s
        if fit_scale or not fixed:
            quad = Quadrature(np.maximum(st, 0.0), length)
            fixed.update(quad=quad, design=_design(quad.nodes, length, degree, theta0))
        quad, (basis, offset) = fixed["quad"], fixed["design"]
        th = offset + basis @ x[:n_c]
        cos, sin = np.cos(th), np.sin(th)
        xy = quad.cumulative(np.stack((cos, sin)))  # (2, n)
        resid = (xy.T - points).ravel()
        jx = quad.cumulative((-sin)[None, :] * basis.T)  # (p, n)
        jy = quad.cumulative(cos[None, :] * basis.T)
        jac = np.stack((jx.T, jy.T), axis=1).reshape(2 * len(s), n_c)
        if fit_scale:
            b_at, off_at = _design(st, length, degree, theta0)
            th_at = off_at + b_at @ x[:n_c]
            jl = np.stack((s * np.cos(th_at), s * np.sin(th_at)), axis=1).reshape(-1, 1)
            jac = np.hstack((jac, jl))
        return resid, jac

    cache = {}

    def fun(x):
        cache["x"], (cache["r"], cache["j"]) = x.copy(), model(x)
        return cache["r"]

    def jac(x):
        if "x" not in cache or not np.array_equal(cache["x"], x):
            fun(x)
        return cache["j"]

    # Why two starts: a warm start from the previous degree is usually best, but after a poor fit (sharp
    # features a low degree cannot follow) the tangent-angle fit at this degree is the safer one.
    candidates = [start_vector(c0, l0) for c0, l0 in starts]
    x0 = min(candidates, key=lambda x: float((fun(x) ** 2).sum()))
    method = "lm" if 2 * len(s) >= len(x0) else "trf"
    res = least_squares(fun, x0, jac=jac, method=method, xtol=1e-15, ftol=1e-15, gtol=1e-15,
                        max_nfev=50 * len(x0) if method == "lm" else 100, x_scale="jac")
    x = res.x
    scale = float(x[n_c]) if fit_scale else 1.0
    rss = float((res.fun**2).sum())
    return ThetaFit(_coef(x[:n_c], degree, theta0), float(length), scale, rss, 2 * len(s), len(x0),
                    "positions")


def project_stations(fit: ThetaFit, points: np.ndarray, stations: np.ndarray, steps: int = 3) -> np.ndarray:
    """Arc-length positions (n,) of the points' feet on the fitted curve, by Newton steps from `stations`.

    Each step moves s_i by t.r / (1 - kappa n.r) (r = point - Gamma(s_i), t and n the curve's unit tangent
    and normal, kappa its curvature): the stationarity condition of |r|^2 along the curve. Stations stay in
    [0, S].
    """
    s = np.clip(np.asarray(stations, dtype=np.float64).copy(), 0.0, fit.length)
    for _ in range(steps):
        r = points - fit.positions(s)
        th, kap = fit.theta(s), fit.theta(s, 1)
        tr = np.cos(th) * r[:, 0] + np.sin(th) * r[:, 1]
        nr = -np.sin(th) * r[:, 0] + np.cos(th) * r[:, 1]
        denom = 1.0 - kap * nr
        step = np.where(denom > 0.5, tr / np.where(denom > 0.5, denom, 1.0), tr)
        s = np.clip(s + step, 0.0, fit.length)
    return s


def fit_theta_projected(points, s, length: float, degree: int, theta0: float | None = None,
                        init: ThetaFit | None = None, rounds: int = 4,
                        angles: np.ndarray | None = None) -> ThetaFit:
    """Positions fit that also places every point along the curve (orthogonal distance regression).

    For chord-length s_i of noisy points, whose tangential errors do not telescope on a strongly curved
    curve, the measured s_i are only a start: a scale-fitted fit, then `rounds` alternations of projecting
    the points onto the curve (`project_stations`) and refitting theta at those stations. The n stations
    count as free parameters, so a fit at the noise floor leaves rss ~ sigma^2 (n - p) (normal noise only).
    """
    points, s = _check(points, s, length, degree)
    fit = fit_theta_positions(points, s, length, degree, theta0, fit_scale=True, init=init, angles=angles)
    stations = np.clip(fit.scale * s, 0.0, length)
    for _ in range(rounds):
        stations = project_stations(fit, points, stations)
        fit = fit_theta_positions(points, stations, length, degree, theta0, init=fit, sorted_ok=False)
    rss = float(((fit.positions(stations) - points) ** 2).sum())
    return replace(fit, rss=rss, n_params=fit.n_params + len(s), stations=stations, kind="projected")


def _significant_successor(fit: ThetaFit, higher: list[ThetaFit], sigma: float) -> ThetaFit:
    """The accepted fit, or a higher-degree one whose rss drop is more than noise could explain.

    Why: the margin in the discrepancy test can accept a degree one short of the curve's (its rss sits just
    above the noise level). k extra parameters that only fit noise lower rss by ~ sigma^2 chi2_k; a drop
    beyond sigma^2 (k + 4 sqrt(2 k)) is signal, so that degree is taken instead.
    """
    chosen = fit
    for cand in higher:
        k = cand.n_params - chosen.n_params
        if k > 0 and chosen.rss - cand.rss > sigma**2 * (k + 4.0 * math.sqrt(2.0 * k)):
            chosen = cand
    return chosen


def fit_theta_auto(points, s, length: float, theta0: float | None = None, sigma: float | None = None,
                   s_is_chord: bool = False, degrees=None) -> ThetaFit:
    """A positions fit whose degree is chosen from the noise.

    - sigma > 0 known: the discrepancy principle, the lowest degree whose rss reaches the noise level:
      rss <= sigma^2 (dof + 2 sqrt(2 dof)), dof = n_obs - n_params, i.e. the expected rss of a fit at the
      noise floor plus two standard deviations of its chi-square spread (so that one unlucky draw does not
      push the degree up), then up to three higher degrees are taken if their rss drop is significant
      (`_significant_successor`).
    - sigma unknown (None) or 0 (clean data), or when no degree reaches the noise level: the degree with the
      smallest GCV score n_obs * rss / (n_obs - n_params)^2; with clean data this is where rss stops falling.
    With chord-length s (s_is_chord) every point's station is fitted too (`fit_theta_projected`).
    degrees: candidate degrees in increasing order (default 2 .. min(40, n / 3)).
    """
    points, s = _check(points, s, length, 1)
    degrees = list(range(2, max(3, min(40, len(s) // 3)) + 1) if degrees is None else degrees)
    if sigma is not None and not (math.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"sigma must be None or a finite number >= 0, got {sigma!r}")
    best, best_score, since_best, fit = None, math.inf, 0, None
    angles = tangent_angles(points, s, theta0, smooth=True)

    def fit_at(d, init):
        if s_is_chord:
            return fit_theta_projected(points, s, length, d, theta0, init=init, angles=angles)
        return fit_theta_positions(points, s, length, d, theta0, init=init, angles=angles)

    for i, d in enumerate(degrees):
        fit = fit_at(d, fit)
        dof = max(fit.n_obs - fit.n_params, 1)
        if sigma and fit.rss <= sigma**2 * (dof + 2.0 * math.sqrt(2.0 * dof)):
            return _significant_successor(fit, [fit_at(e, fit) for e in degrees[i + 1:i + 4]], sigma)
        score = fit.n_obs * fit.rss / dof**2
        if score < best_score:
            best, best_score, since_best = fit, score, 0
        else:
            since_best += 1
            if since_best >= 6:  # GCV has turned up for good: the noise (or round-off) floor is passed
                break
    return best
