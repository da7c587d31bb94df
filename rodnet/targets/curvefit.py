"""Orthogonal-distance fit of a smooth curve to measured points whose positions along the rod are unknown.

This is how rodnet reads real data (a traced photo, a scan, a point file): the points come in order, but the
arc length of each one is unknown (their chord length carries the noise, docs/physics.md §5), the rod length
may be unknown (the noisy polyline is longer than the rod), and so may the noise level and the clamp angle.

`fit_curve(points, ...)` fits the tangent angle theta(s) of a curve clamped at the first point and returns a
`CurveFit`: the curve, every point's *station* (the arc length of its foot on the fitted curve), the rod length
(given, or estimated with the last point taken as the free end), the clamp angle theta(0) (given or
estimated), and the noise level estimated from the residuals.

The model. theta(u) = sum_j c_j B_j(u) is a cubic B-spline in u = s / L on `knots` uniform intervals, with a
second-difference penalty lam * |D2 c|^2 (a P-spline): it bends as sharply as the data ask (corners of
handwriting) without the ringing of a global polynomial. The positions are
Gamma(s) = L * int_0^{s/L} (cos theta, sin theta) du, integrated by 4-point Gauss-Legendre panels on a uniform
u-grid and read off at the stations by cubic Hermite interpolation (exact tangent), so the cost does not grow
with the number of points beyond one interpolation per point.

The fit. Gauss-Newton on the *normal* residuals rho_i = n_i . (Gamma(s_i) - p_i): with every station at its
point's foot the tangential residual is zero, and its derivative with respect to the station vanishes, so the
reduced Jacobian is n_i . dGamma(s_i)/dc (variable projection). After each step the stations are moved to the
new feet by Newton steps along the curve. The last point, when the length is estimated, stays at the free end
s = L and keeps both residual components, which fixes L. At every Gauss-Newton step the smoothing weight lam
is chosen on the linearised problem: by generalised cross-validation (GCV) when sigma is unknown, by the
discrepancy principle when it is known. Finally sigma_hat^2 = rss / (m - edf), with edf the trace of the hat
matrix: the normal residuals of a fit at the noise floor carry sigma^2 each.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline

GAUSS_X, GAUSS_W = np.polynomial.legendre.leggauss(4)
PENALTY_ORDER = 3  # differences of the coefficients penalised: theta quadratic in s costs nothing
GCV_GAMMA = 1.4  # the robust GCV factor (Kim and Gu 2004): plain GCV (1.0) now and then undersmooths
LAMBDAS = np.logspace(-9.0, 3.0, 37)  # smoothing weights tried, relative to trace(J^T J) / trace(P)


@dataclass(frozen=True)
class CurveFit:
    """theta(s) = sum_j coef[j] B_j(s / length), a cubic B-spline on `knots` (in u = s / L).

    stations: (n,) arc length of each point's foot on the curve; length: the rod length L (given or estimated,
    `length_estimated`); sigma: the per-axis noise level estimated from the normal residuals (rss over m
    residuals with edf effective parameters); lam: the smoothing weight chosen; iterations: Gauss-Newton steps.
    """

    coef: np.ndarray
    knots: np.ndarray
    length: float
    stations: np.ndarray
    sigma: float
    rss: float
    n_obs: int
    edf: float
    lam: float
    length_estimated: bool
    theta0_estimated: bool
    iterations: int
    kind: str = "curve"

    @property
    def scale(self) -> float:  # ThetaFit compatibility: the stations are fitted, not scaled
        return 1.0

    def theta(self, s, derivative: int = 0) -> np.ndarray:
        """theta or its derivative of order `derivative` (d/ds) at s (m,) in [0, L]; returns (m,)."""
        u = np.clip(np.asarray(s, dtype=np.float64) / self.length, 0.0, 1.0)
        return BSpline(self.knots, self.coef, 3, extrapolate=False)(u, nu=derivative) / self.length**derivative

    @property
    def theta0(self) -> float:
        return float(self.coef[0])

    def positions(self, s) -> np.ndarray:
        """Gamma(s) (m, 2) of the fitted curve clamped at the origin, at s (m,) in [0, L] in any order."""
        grid = _Grid(self.knots, 2048)
        g, _ = grid.integrate(self.coef, jacobian=False)
        return self.length * grid.hermite(np.asarray(s, dtype=np.float64) / self.length, g, self.coef)[0]


class _Grid:
    """The u-grid on [0, 1]: basis values at Gauss nodes and grid nodes, cumulative integrals, interpolation."""

    def __init__(self, knots: np.ndarray, panels: int):
        self.knots, self.m = knots, panels
        self.h = 1.0 / panels
        edges = np.linspace(0.0, 1.0, panels + 1)
        self.nodes = ((0.5 * self.h) * GAUSS_X[None, :] + 0.5 * (edges[:-1, None] + edges[1:, None])).ravel()
        self.w = np.tile(0.5 * self.h * GAUSS_W, panels)
        nb = len(knots) - 4
        self.basis_q = BSpline(knots, np.eye(nb), 3, extrapolate=False)(self.nodes)  # (Q, nb)
        self.basis_g = BSpline(knots, np.eye(nb), 3, extrapolate=False)(edges)  # (M + 1, nb)
        self.edges = edges

    def _cumulative(self, f: np.ndarray) -> np.ndarray:
        """int_0^{u_k} f for f at the Gauss nodes, (Q, ...) -> (M + 1, ...)."""
        per = (f * self.w.reshape(-1, *([1] * (f.ndim - 1)))).reshape(self.m, 4, *f.shape[1:]).sum(1)
        return np.concatenate((np.zeros((1, *f.shape[1:])), np.cumsum(per, axis=0)), axis=0)

    def integrate(self, coef: np.ndarray, jacobian: bool = True):
        """G (M + 1, 2) = int_0^u (cos, sin) theta, and dG/dc (M + 1, 2, nb) when asked."""
        th = self.basis_q @ coef
        c, s = np.cos(th), np.sin(th)
        g = self._cumulative(np.stack((c, s), axis=1))
        if not jacobian:
            return g, None
        dg = self._cumulative(np.stack((-s[:, None] * self.basis_q, c[:, None] * self.basis_q), axis=1))
        return g, dg

    def hermite(self, u: np.ndarray, g: np.ndarray, coef: np.ndarray, dg: np.ndarray | None = None):
        """Cubic Hermite interpolation of G (and dG/dc) at u (n,) in [0, 1], with G' = (cos, sin) theta."""
        u = np.clip(u, 0.0, 1.0)
        k = np.minimum((u / self.h).astype(np.int64), self.m - 1)
        t = u / self.h - k
        t2, t3 = t * t, t * t * t
        h00, h10, h01, h11 = 2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2
        thg = self.basis_g @ coef
        dgk = np.stack((np.cos(thg), np.sin(thg)), axis=1)  # G' at the grid nodes
        pos = (h00[:, None] * g[k] + (self.h * h10)[:, None] * dgk[k] + h01[:, None] * g[k + 1]
               + (self.h * h11)[:, None] * dgk[k + 1])
        if dg is None:
            return pos, None
        ddg = np.stack((-np.sin(thg)[:, None] * self.basis_g, np.cos(thg)[:, None] * self.basis_g), axis=1)
        jac = (h00[:, None, None] * dg[k] + (self.h * h10)[:, None, None] * ddg[k] + h01[:, None, None] * dg[k + 1]
               + (self.h * h11)[:, None, None] * ddg[k + 1])
        return pos, jac  # (n, 2), (n, 2, nb)


def _penalty(nb: int) -> np.ndarray:
    d = np.diff(np.eye(nb), n=PENALTY_ORDER, axis=0)
    return d.T @ d


def _project(spline: BSpline, dspline: BSpline, grid: _Grid, g, coef, length, points, u, steps: int = 3):
    """Move stations u to the feet of the points on the curve by Newton steps along it (stay in [0, 1])."""
    for _ in range(steps):
        pos = length * grid.hermite(u, g, coef)[0]
        th, kap = spline(u), dspline(u) / length
        r = points - pos
        tr = np.cos(th) * r[:, 0] + np.sin(th) * r[:, 1]
        nr = -np.sin(th) * r[:, 0] + np.cos(th) * r[:, 1]
        denom = 1.0 - kap * nr
        step = np.where(denom > 0.3, tr / np.where(denom > 0.3, denom, 1.0), tr)
        u = np.clip(u + step / length, 0.0, 1.0)
    return u


def default_knots(n_points: int) -> int:
    """Uniform knot intervals for n points: dense enough for a near-corner, never more than half the points."""
    return int(min(120, max(8, n_points // 2)))


def fit_curve(points, s=None, length: float | None = None, theta0: float | None = None,
              sigma: float | None = None, knots: int | None = None, max_iter: int = 40,
              panels: int = 1024, tol: float = 1e-10) -> CurveFit:
    """Fit a smooth curve clamped at the origin to ordered points; see the module docstring.

    Args:
        points: (n, 2) ordered from the clamped end, the first at the origin (the clamp).
        s: (n,) starting stations, e.g. the chord length (default); they are refined to the feet.
        length: the rod length when known; None estimates it (the last point is the free end).
        theta0: the clamp angle when known; None estimates it.
        sigma: the per-axis noise level when known (the smoothing then follows the discrepancy principle);
            None: generalised cross-validation, and sigma is estimated.
        knots: uniform knot intervals (default `default_knots`).
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if pts.ndim != 2 or pts.shape[1] != 2 or n < 5:
        raise ValueError(f"points must have shape (n, 2) with n >= 5, got {pts.shape}")
    chord = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))))
    s0 = chord if s is None else np.asarray(s, dtype=np.float64)
    smooth = pts
    if n > 400:  # dense points: their chord length is mostly noise; start from a running mean's instead
        w = n // 200
        kernel = np.ones(2 * w + 1) / (2 * w + 1)
        smooth = np.stack([np.convolve(np.pad(pts[:, k], w, mode="edge"), kernel, mode="valid") for k in (0, 1)], 1)
        smooth[0] = pts[0]
        smooth_chord = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(smooth, axis=0), axis=1))))
        if s is None or np.allclose(s0, chord):
            s0 = smooth_chord
    if length is not None and not (math.isfinite(length) and length > 0):
        raise ValueError(f"length must be None or a finite number > 0, got {length!r}")
    free_length = length is None
    big_l = float(s0[-1] if free_length else length)
    u = np.clip(s0 / max(float(s0[-1]), 1e-300), 0.0, 1.0)
    # with a known length the stations still start as the chord length rescaled to it: clipping the chord
    # at L would pile the last points (the inflation, ~(n-1)^2 sigma^2) onto the tip
    k_int = default_knots(n) if knots is None else int(knots)
    t = np.concatenate(([0.0] * 3, np.linspace(0.0, 1.0, k_int + 1), [1.0] * 3))
    nb = len(t) - 4
    grid = _Grid(t, panels)
    pen = _penalty(nb)
    fixed0 = theta0 is not None
    free = np.arange(1 if fixed0 else 0, nb)

    # start: the penalised spline through the polyline's segment angles (GCV on that linear problem)
    seg = np.diff(smooth, axis=0)
    ang = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    if fixed0:
        ang += 2.0 * math.pi * round((theta0 - ang[0]) / (2.0 * math.pi))
    mid = np.clip(0.5 * (u[1:] + u[:-1]), 0.0, 1.0)
    b_mid = BSpline(t, np.eye(nb), 3, extrapolate=False)(mid)
    coef = np.zeros(nb)
    if fixed0:
        coef[0] = theta0
    coef[free] = _smooth_solve(b_mid[:, free], ang - b_mid[:, :1].ravel() * (theta0 if fixed0 else 0.0),
                               pen[np.ix_(free, free)], None)[0]

    def linearise(coef, big_l, u):
        """Feet, residuals (m,) and their Jacobian (m, q) in the free parameters at (coef, L)."""
        spline = BSpline(t, coef, 3, extrapolate=False)
        g, dg = grid.integrate(coef)
        u = _project(spline, spline.derivative(), grid, g, coef, big_l, pts, u)
        if free_length:
            u[-1] = 1.0
        u[0] = 0.0
        pos, jac = grid.hermite(u, g, coef, dg)
        pos, jac = big_l * pos, big_l * jac
        th = spline(u)
        nrm = np.stack((-np.sin(th), np.cos(th)), axis=1)
        r = pos - pts
        rho = (nrm * r).sum(1)[1:]  # the clamp point is exact
        jr = np.einsum("ik,ikj->ij", nrm, jac)[1:][:, free]
        if free_length:  # dGamma/dL = Gamma / L at fixed u; the tip keeps its tangential residual too
            jl = (nrm * pos).sum(1)[1:] / big_l
            tan = np.array([math.cos(th[-1]), math.sin(th[-1])])
            jr = np.vstack((np.hstack((jr, jl[:, None])),
                            np.concatenate((tan @ jac[-1][:, free], [tan @ pos[-1] / big_l]))[None]))
            rho = np.append(rho, tan @ r[-1])
        return u, rho, jr

    def vector(coef, big_l):
        return np.append(coef[free], big_l) if free_length else coef[free].copy()

    def unpack(x):
        c = coef.copy()
        c[free] = x[: len(free)]
        return c, (float(x[-1]) if free_length else big_l)

    q = len(free) + free_length
    p_full = np.zeros((q, q))
    p_full[: len(free), : len(free)] = pen[np.ix_(free, free)]
    lam, edf, it = 0.0, 0.0, 0
    u, rho, jr = linearise(coef, big_l, u)
    for it in range(1, max_iter + 1):
        x = vector(coef, big_l)
        x_new, lam, _, edf = _smooth_solve(jr, jr @ x - rho, p_full, sigma)

        def objective(r, xv):
            return float(r @ r) + lam * float(xv @ p_full @ xv)

        obj = objective(rho, x)
        step, accepted = x_new - x, False
        for _ in range(12):  # step halving on the penalised objective, feet re-projected
            xt = x + step
            ct, lt = unpack(xt)
            if lt > 0.2 * big_l:
                ut, rt, jt = linearise(ct, lt, u.copy())
                if np.isfinite(rt).all() and objective(rt, xt) <= obj:
                    accepted = True
                    break
            step = 0.5 * step
        if not accepted:
            break
        coef, big_l, u, rho, jr = ct, lt, ut, rt, jt
        if float(np.abs(step).max()) < 1e-10 * max(1.0, float(np.abs(x).max())) or \
                obj - objective(rho, xt) <= tol * obj:
            break
    rss = float(rho @ rho)
    dof = max(len(rho) - edf, 1.0)
    return CurveFit(coef=coef.copy(), knots=t, length=float(big_l), stations=u * big_l,
                    sigma=math.sqrt(rss / dof), rss=rss, n_obs=len(rho), edf=float(edf), lam=float(lam),
                    length_estimated=free_length, theta0_estimated=not fixed0, iterations=it)


def _smooth_solve(j: np.ndarray, z: np.ndarray, pen: np.ndarray, sigma: float | None):
    """argmin |j x - z|^2 + lam x^T pen x over a grid of lam: GCV (sigma None) or discrepancy (sigma given).

    Returns x, lam, rss, edf (trace of the hat matrix)."""
    jtj, jtz = j.T @ j, j.T @ z
    m = len(z)
    scale = np.trace(jtj) / max(np.trace(pen), 1e-300)
    best = None
    for rel in LAMBDAS:
        lam = rel * scale
        a = jtj + lam * pen
        try:
            cf = np.linalg.cholesky(a + 1e-14 * np.trace(a) / len(a) * np.eye(len(a)))
        except np.linalg.LinAlgError:
            continue
        x = _chol_solve(cf, jtz)
        res = j @ x - z
        rss = float(res @ res)
        edf = float(np.trace(_chol_solve(cf, jtj)))
        if sigma is not None and sigma > 0:
            # discrepancy: the smoothest fit whose rss reaches the noise level
            score = rss - sigma**2 * (m - edf)
            key = (score > 0, -lam if score <= 0 else score)
        else:
            key = (False, m * rss / max(m - GCV_GAMMA * edf, 1e-9) ** 2)
        if best is None or key < best[0]:
            best = (key, x, lam, rss, edf)
    if best is None:
        raise ValueError("the curve fit is singular for every smoothing weight")
    return best[1], best[2], best[3], best[4]


def _chol_solve(cf: np.ndarray, b: np.ndarray) -> np.ndarray:
    from scipy.linalg import solve_triangular

    y = solve_triangular(cf, b, lower=True)
    return solve_triangular(cf.T, y, lower=False)


def fit_target(target) -> CurveFit:
    """`fit_curve` on a `Target`, with what it knows (length, theta0, sigma) held fixed; the fit is cached in
    target.meta["curve_fit"] under a fingerprint of its data, so a design fits each target once."""
    key = (hash(target.points.tobytes()), hash(target.s.tobytes()), target.length_known,
           target.length if target.length_known else None, target.theta0_known,
           target.theta0 if target.theta0_known else None, target.sigma)
    cached = target.meta.get("curve_fit")
    if cached is not None and cached[0] == key:
        return cached[1]
    fit = fit_curve(target.points, s=target.s, length=target.length if target.length_known else None,
                    theta0=target.theta0 if target.theta0_known else None,
                    sigma=target.sigma if target.sigma else None)
    target.meta["curve_fit"] = (key, fit)
    return fit
