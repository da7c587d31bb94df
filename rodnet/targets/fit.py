"""Fixed-degree fits of the tangent angle theta(s) from measured points, as a Legendre series in u = 2 s / S - 1.

Why Legendre on the normalised arc length: the monomial basis the paper uses has a condition number that grows
like ~4^degree on [0, 1]; Legendre polynomials are orthogonal there, so degrees 20-40 stay well conditioned
and the derivatives theta', ..., theta'''' are exact polynomial derivatives.

Two ways to fit a given degree, both with the clamp angle theta(0) = theta0 imposed when it is known:
- `fit_theta_tangent`: the paper's route (`rodnet.baselines.theory_inverse`). Tangent angles at the points
  from cubic splines x(s), y(s), then linear least squares. Fast, but the angles carry noise ~ sigma sqrt(2) / h.
- `fit_theta_positions`: nonlinear least squares on the positions, Gamma(s_i) = int_0^{s_i} (cos, sin)(theta),
  by Levenberg-Marquardt with the exact Jacobian; optionally one scale factor on the s_i as well.
The fit whose smoothness is chosen from the noise is `rodnet.targets.curvefit.fit_target` (one per target,
cached); `fit_theta_auto` is the same fit on bare arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import legendre as L
from scipy.interpolate import CubicSpline
from scipy.optimize import least_squares

from .curvefit import CurveFit, fit_curve, smooth_tangent_angles
from .geometry import Quadrature, positions_from_theta
from .legendre import legder, legendre_matrix


def legendre_basis(s: np.ndarray, length: float, degree: int, derivative: int = 0) -> np.ndarray:
    """d^k/ds^k of P_j(2 s / S - 1) for j = 0..degree at s (m,); returns (m, degree + 1), read-only."""
    u = 2.0 * np.asarray(s, dtype=np.float64) / length - 1.0
    if derivative == 0:
        return legendre_matrix(u, degree)
    return legendre_matrix(u, degree, derivative) * (2.0 / length) ** derivative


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
        c = legder(self.coef, derivative) * (2.0 / self.length) ** derivative if derivative else self.coef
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

    The branch is chosen so that the first angle is nearest theta0 when it is given. smooth=True takes the
    angles of a penalised smooth curve clamped at the origin instead (`smooth_tangent_angles`, its weight by
    robust GCV): the start of the positions fit, where raw spline angles of noisy points
    (noise ~ sigma sqrt(2) / h) would mislead it.
    """
    ds = np.diff(s)
    if np.any(ds <= 0):
        raise ValueError("s must be strictly increasing to take tangent angles")
    if smooth:
        return smooth_tangent_angles(points, s, float(s[-1]), theta0)
    dx = CubicSpline(s, points[:, 0]).derivative()(s)
    dy = CubicSpline(s, points[:, 1]).derivative()(s)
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


def fit_theta_tangents(points, s, length: float, degree: int, theta0=None) -> list[ThetaFit]:
    """`fit_theta_tangent` (smooth=False, the paper's route) for B point sets (B, n, 2) at the same s on rods
    of the same length, theta0 (B,) or None: one spline solve and one least-squares solve for all, so each fit
    is the one alone to round-off (the splines and the least squares see several right-hand sides at once)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 3:
        raise ValueError(f"points must be (B, n, 2), got {points.shape}")
    for p in points:
        _check(p, s, length, degree)
    s = np.asarray(s, dtype=np.float64)
    if np.any(np.diff(s) <= 0):
        raise ValueError("s must be strictly increasing to take tangent angles")
    nb, n, _ = points.shape
    d = CubicSpline(s, points.transpose(1, 0, 2).reshape(n, 2 * nb)).derivative()(s).reshape(n, nb, 2)
    angles = np.unwrap(np.arctan2(d[:, :, 1], d[:, :, 0]), axis=0)  # (n, B)
    if theta0 is not None:
        theta0 = np.asarray(theta0, dtype=np.float64)
        angles += 2.0 * math.pi * np.round((theta0 - angles[0]) / (2.0 * math.pi))
    basis, _ = _design(s, length, degree, None if theta0 is None else 0.0)
    rhs = angles - (0.0 if theta0 is None else theta0[None, :])
    c, *_ = np.linalg.lstsq(basis, rhs, rcond=None)  # (p, B)
    rss = ((basis @ c - rhs) ** 2).sum(0)
    return [ThetaFit(_coef(c[:, b], degree, None if theta0 is None else float(theta0[b])), float(length), 1.0,
                     float(rss[b]), n, basis.shape[1], "tangent") for b in range(nb)]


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


def fit_theta_auto(points, s, length: float, theta0: float | None = None, sigma: float | None = None,
                   s_is_chord: bool = False, degrees=None) -> CurveFit:
    """The noise-aware fit of `rodnet.targets.curvefit.fit_curve` on bare arrays (not cached: `fit_target` is
    the cached one for a `Target`).

    Points at exact arc lengths s: placement "fixed", a penalised Legendre series. At chord-length s
    (s_is_chord): placement "project", a P-spline, every point moved to its foot. The rod `length` is given.
    The smoothing: robust UBRE when sigma > 0 is known, robust GCV when it is None or 0
    (`rodnet.targets.smoothing`). degrees: the largest is the Legendre degree (default `default_degree`).
    """
    if sigma is not None and not (math.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"sigma must be None or a finite number >= 0, got {sigma!r}")
    degree = None if degrees is None else int(max(degrees))
    return fit_curve(points, s, length, theta0, sigma, placement="project" if s_is_chord else "fixed",
                     degree=degree)
