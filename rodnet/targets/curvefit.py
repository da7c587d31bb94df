"""One smooth fit of the tangent angle theta(s) to measured points, for every kind of target.

`fit_target(target)` is the entry point a design uses: it fits each target once and caches the fit in
target.meta. Two placements of the points along the rod, chosen from what the target knows:
- *fixed* (the paper protocol: s are exact arc lengths and the length is known): the points stay at their s,
  and both components of Gamma(s_i) - p_i are residuals;
- *project* (chord-length s or an unknown length, as real data come, docs/physics.md §5): every point is moved
  to its *foot* on the curve, and only the normal residual n_i . (Gamma(s_i) - p_i) is left.
`fit_curve(points, ...)` does either and returns a `CurveFit`: theta(s), every point's *station* (the arc
length of its foot, or its given s), the rod length (given, or estimated with the last point as the free end),
the clamp angle theta(0) (given or estimated), and the noise level estimated from the residuals.

The model. theta(u), u = s / L, is a linear combination of a basis, with a roughness penalty lam * c^T P c:
- a Legendre series with the penalty int_0^1 (d^4 theta / du^4)^2 du (the "fixed" default): spectrally
  accurate on smooth curves, so clean points give theta' to ~1e-8 (the direct inverse, docs/physics.md §3,
  needs theta'), and theta cubic in s costs nothing;
- a cubic B-spline on uniform knots with a third-difference penalty (a P-spline, the "project" default): it
  bends as sharply as the data ask (near-corners of handwriting) without the ringing of a global polynomial.
The positions are Gamma(s) = L * int_0^{s/L} (cos, sin) theta du, by 4-point Gauss-Legendre panels on a
u-grid. With fixed stations the panels also break at every station, so Gamma is exact there; with moving
stations the grid is uniform and Gamma is read off by cubic Hermite interpolation (exact tangent), so the cost
grows with the number of points only by one interpolation each.

The fit is Gauss-Newton on the residuals, from the tangent angles of a smooth curve through the points. The
smoothing weight lam is chosen afresh on every linearised problem from one decomposition
(`rodnet.targets.smoothing`): with sigma known, by robust UBRE (fixed) or the discrepancy principle (project);
without it, by robust GCV. A Legendre fit also competes with its own truncations (fewer terms, no penalty) by
the Bayesian information criterion, and the better is kept: a theta that is a low-degree polynomial (the paper's random
targets) is then fitted without the penalty's bias. With the "project" placement the reduced Jacobian is the
normal projection of dGamma(s_i)/dc (at a foot the tangential residual and its derivative in the station
vanish: variable projection); after each step the stations move to the new feet by Newton steps along the
curve. The last point, when the length is estimated, stays at s = L and keeps both residual components, which
fixes L. Finally sigma_hat^2 = rss / (m - edf), edf the trace of the hat matrix.

Many targets at once. The fixed placement is written for a stack of point sets measured at the same stations
(`_fit_fixed`, `fit_targets`): every step of the fit above, batched over them (`Smoothers`, whose
decomposition keeps the small eigenvalues the lam search needs, `rodnet.targets.smoothing_batch`), each
point set's fit the same alone or in a batch, to the bit (docs/results/cost.md, "Many targets in one call").
The projected placement fits one target at a time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from numpy.polynomial import legendre as L
from scipy.interpolate import BSpline
from scipy.sparse import csr_matrix

from .legendre import legder, legendre_matrix
from .smoothing import Smoother
from .smoothing_batch import RULE_CODES, Smoothers, fold_sum, rule_codes

GAUSS_X, GAUSS_W = np.polynomial.legendre.leggauss(4)
PLACEMENTS = ("fixed", "project")
_FREE = object()  # fit_curve's origin while it is being estimated (the points already relative to the first)
FIT_PANELS = 256  # grid panels (at least) while fitting, and for a fit's positions
MAX_DEGREE = 40  # Legendre degree of a fixed-placement fit: min(MAX_DEGREE, n / 3)


class BSplineBasis:
    """Cubic B-splines on `intervals` uniform knot intervals of [0, 1]."""

    kind = "bspline"
    penalty_order = 3  # third differences: theta quadratic in s costs nothing

    def __init__(self, intervals: int):
        self.intervals = int(intervals)
        self.key = (self.kind, self.intervals)
        self.knots = np.concatenate(([0.0] * 3, np.linspace(0.0, 1.0, self.intervals + 1), [1.0] * 3))
        self.size = len(self.knots) - 4
        self.constant = np.ones(self.size)  # the coefficients of theta = 1 (partition of unity)

    def matrix(self, u: np.ndarray, nu: int = 0) -> np.ndarray:
        """d^nu B_j / du^nu at u (m,) in [0, 1]: (m, size)."""
        u = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
        if nu == 0:
            return BSpline.design_matrix(u, self.knots, 3).toarray()
        return BSpline(self.knots, np.eye(self.size), 3, extrapolate=False)(u, nu)

    def value(self, coef: np.ndarray, u: np.ndarray, nu: int = 0) -> np.ndarray:
        return BSpline(self.knots, coef, 3, extrapolate=False)(np.clip(u, 0.0, 1.0), nu)

    def penalty(self, order: int | None = None) -> np.ndarray:
        d = self.penalty_factor(order)
        return d.T @ d

    def penalty_factor(self, order: int | None = None) -> np.ndarray:
        """F with penalty() = F^T F: the difference matrix."""
        return np.diff(np.eye(self.size), n=order or self.penalty_order, axis=0)

    def panels(self, at_least: int) -> int:
        """A panel count >= at_least whose edges include every knot (the integrand is smooth per panel)."""
        return self.intervals * max(1, -(-at_least // self.intervals))


class LegendreBasis:
    """Legendre polynomials P_j(2 u - 1), j = 0..degree, on [0, 1]."""

    kind = "legendre"
    penalty_order = 4  # theta cubic in s costs nothing (third derivatives fit the random targets less well)

    def __init__(self, degree: int):
        self.degree = int(degree)
        self.key = (self.kind, self.degree)
        self.size = self.degree + 1
        self.constant = np.eye(self.size)[0]

    def matrix(self, u: np.ndarray, nu: int = 0) -> np.ndarray:
        """d^nu P_j(2 u - 1) / du^nu at u (m,): (m, size), read-only (memoised, `legendre_matrix`)."""
        x = 2.0 * np.asarray(u, dtype=np.float64) - 1.0
        return legendre_matrix(x, self.degree, nu) * 2.0**nu if nu else legendre_matrix(x, self.degree)

    def value(self, coef: np.ndarray, u: np.ndarray, nu: int = 0) -> np.ndarray:
        x = 2.0 * np.asarray(u, dtype=np.float64) - 1.0
        return L.legval(x, legder(coef, nu) * 2.0**nu) if nu else L.legval(x, coef)

    def penalty(self, order: int | None = None) -> np.ndarray:
        """int_0^1 (d^order theta / du^order)^2 du as c^T P c, exact (Gauss with degree + 1 nodes); read-only."""
        return _legendre_penalty(self.degree, order or self.penalty_order)

    def penalty_factor(self, order: int | None = None) -> np.ndarray:
        """F with penalty() = F^T F: the derivative at the Gauss nodes times the root of their weights."""
        return _legendre_penalty_factor(self.degree, order or self.penalty_order)

    def panels(self, at_least: int) -> int:
        return int(at_least)


@lru_cache(maxsize=64)
def _legendre_penalty_factor(degree: int, order: int) -> np.ndarray:
    x, w = np.polynomial.legendre.leggauss(degree + 1)
    f = np.sqrt(0.5 * w)[:, None] * LegendreBasis(degree).matrix(0.5 * (x + 1.0), order)
    f.setflags(write=False)
    return f


@lru_cache(maxsize=64)
def _legendre_penalty(degree: int, order: int) -> np.ndarray:
    x, w = np.polynomial.legendre.leggauss(degree + 1)
    b = LegendreBasis(degree).matrix(0.5 * (x + 1.0), order)
    pen = (b * (0.5 * w)[:, None]).T @ b
    pen.setflags(write=False)
    return pen


def _clamp_map(basis, theta0: float | None):
    """coef = offset + T x: theta(0) = theta0 for every x when theta0 is given (the offset is the constant
    function theta0, which the penalty ignores), else T = I. Returns offset (nb,), T (nb, q)."""
    nb = basis.size
    if theta0 is None:
        return np.zeros(nb), np.eye(nb)
    at0 = basis.matrix(np.zeros(1))[0]  # basis values at the clamp
    pivot = int(np.argmax(np.abs(at0)))
    keep = np.delete(np.arange(nb), pivot)
    t = np.eye(nb)[:, keep] - np.outer(basis.constant, at0[keep]) / float(basis.constant @ at0)
    return float(theta0) * basis.constant / float(basis.constant @ at0), t


@lru_cache(maxsize=32)
def _setup(key: tuple, panels: int, clamped: bool):
    """The basis of `key` (("bspline", intervals) or ("legendre", degree)), its grid, the clamp map and the
    penalty: basis, grid, unit offset (nb,) (times theta0 gives the offset), t_map (nb, q), penalty (q, q).
    Cached, since a design fits many targets alike; read-only, since fits share them."""
    basis = BSplineBasis(key[1]) if key[0] == "bspline" else LegendreBasis(key[1])
    unit, t_map = _clamp_map(basis, 1.0 if clamped else None)
    grid = _Grid(basis, panels, t_map)
    pen = t_map.T @ basis.penalty() @ t_map
    for arr in (unit, t_map, pen, *vars(grid).values()):
        if isinstance(arr, np.ndarray):
            arr.setflags(write=False)
    return basis, grid, unit, t_map, pen


@lru_cache(maxsize=32)
def _penalty_factor(key: tuple, panels: int, clamped: bool) -> np.ndarray:
    """F t_map: the factor of `_setup`'s penalty (t_map^T P t_map = (F t_map)^T (F t_map)); read-only."""
    basis, _, _, t_map, _ = _setup(key, panels, clamped)
    factor = basis.penalty_factor() @ t_map
    factor.setflags(write=False)
    return factor


@lru_cache(maxsize=32)
def _fixed_grid(key: tuple, panels: int, clamped: bool, u_bytes: bytes) -> _Grid:
    """`_setup`'s grid split at the fixed stations u (bytes of (n,) float64), read-only: targets measured at
    the same arc lengths (every random target of a design) share it."""
    basis, _, _, t_map, _ = _setup(key, panels, clamped)
    grid = _Grid(basis, panels, t_map, breaks=np.frombuffer(u_bytes))
    for arr in vars(grid).values():
        if isinstance(arr, np.ndarray):
            arr.setflags(write=False)
    return grid


class _Grid:
    """The u-grid on [0, 1]: basis values at Gauss nodes and grid nodes, cumulative integrals, interpolation.

    Panels: `panels` uniform ones (for a B-spline, a multiple of its knot intervals), split at `breaks` (u,
    e.g. fixed stations) when given, so that G is exact at them (`edge_index`); without breaks the grid is
    uniform and G is read off anywhere by cubic Hermite interpolation (`hermite`).
    t_map (nb, q): Jacobians are taken with respect to x, coef = offset + t_map x (identity by default).
    """

    def __init__(self, basis, panels: int, t_map: np.ndarray | None = None, breaks: np.ndarray | None = None):
        uniform = np.linspace(0.0, 1.0, basis.panels(panels) + 1)
        edges = uniform if breaks is None else np.unique(np.concatenate((uniform, np.clip(breaks, 0.0, 1.0))))
        self.edges, self.m = edges, len(edges) - 1
        self.h = 1.0 / (len(uniform) - 1) if breaks is None else None  # uniform panel width, or none
        width = np.diff(edges)
        self.nodes = (0.5 * width[:, None] * GAUSS_X[None, :] + 0.5 * (edges[:-1, None] + edges[1:, None])).ravel()
        self.w = (0.5 * width[:, None] * GAUSS_W[None, :]).ravel()
        self.basis_q = basis.matrix(self.nodes)  # (Q, nb)
        self.basis_g = basis.matrix(edges)  # (M + 1, nb)
        t_map = np.eye(basis.size) if t_map is None else t_map
        self.bx_q, self.bx_g = self.basis_q @ t_map, self.basis_g @ t_map
        # (M, q, 4): per panel, the basis at its 4 Gauss nodes, so a panel's integrals are one batched matmul
        self._panel_b = np.ascontiguousarray(self.bx_q.reshape(self.m, 4, -1).transpose(0, 2, 1))

    def edge_index(self, u: np.ndarray) -> np.ndarray:
        """Index of the grid edge at each of u (n,), which must be among the breaks."""
        return np.searchsorted(self.edges, np.clip(u, 0.0, 1.0))

    def integrate(self, coef: np.ndarray, jacobian: bool = True):
        """G (M + 1, 2) = int_0^u (cos, sin) theta, and dG/dx (M + 1, q, 2) when asked."""
        th = self.basis_q @ coef
        c, s = np.cos(th) * self.w, np.sin(th) * self.w
        g = np.zeros((self.m + 1, 2))
        np.cumsum(np.stack((c, s), axis=1).reshape(self.m, 4, 2).sum(1), axis=0, out=g[1:])
        if not jacobian:
            return g, None
        dg = np.zeros((self.m + 1, self._panel_b.shape[1], 2))
        np.cumsum(self._panel_b @ np.stack((-s, c), axis=1).reshape(self.m, 4, 2), axis=0, out=dg[1:])
        return g, dg

    def hermite(self, u: np.ndarray, g: np.ndarray, coef: np.ndarray, dg: np.ndarray | None = None):
        """Cubic Hermite interpolation of G (and dG/dx) at u (n,) in [0, 1], with G' = (cos, sin) theta, on a
        uniform grid. Returns positions (n, 2) and, with dg, their Jacobian (n, 2, q).

        Why sparse matrices for the Jacobian: each u reads two grid nodes, so the interpolation is two
        (n, M + 1) matrices with two entries a row (values, tangents), and the Jacobian two sparse products
        without (n, q, 2) temporaries for every node read (about half the time at n = 10 000)."""
        u = np.clip(u, 0.0, 1.0)
        k = np.minimum((u / self.h).astype(np.int64), self.m - 1)
        t = u / self.h - k
        t2, t3 = t * t, t * t * t
        h00, h01, h10, h11 = 2 * t3 - 3 * t2 + 1, -2 * t3 + 3 * t2, self.h * (t3 - 2 * t2 + t), self.h * (t3 - t2)
        thg = self.basis_g @ coef
        cg, sg = np.cos(thg), np.sin(thg)
        dgk = np.stack((cg, sg), axis=1)  # G' at the grid nodes
        pos = h00[:, None] * g[k] + h10[:, None] * dgk[k] + h01[:, None] * g[k + 1] + h11[:, None] * dgk[k + 1]
        if dg is None:
            return pos, None
        n = len(u)
        rows, cols = np.concatenate((np.arange(n), np.arange(n))), np.concatenate((k, k + 1))
        values = csr_matrix((np.concatenate((h00, h01)), (rows, cols)), shape=(n, self.m + 1))
        tangents = csr_matrix((np.concatenate((h10, h11)), (rows, cols)), shape=(n, self.m + 1))
        jx = values @ dg[:, :, 0] - tangents @ (sg[:, None] * self.bx_g)  # G' = (cos, sin) theta: d/dx
        jy = values @ dg[:, :, 1] + tangents @ (cg[:, None] * self.bx_g)
        return pos, np.stack((jx, jy), axis=1)


@dataclass(frozen=True)
class CurveFit:
    """theta(s) = sum_j coef[j] b_j(s / length) for the `basis` (a `BSplineBasis` or `LegendreBasis`).

    stations: (n,) arc length of each point on the curve (its foot, or its given s with placement "fixed");
    length: the rod length L (given or estimated, `length_estimated`); sigma: the per-axis noise level
    estimated from the residuals, sqrt(rss / (n_obs - edf)), whether or not the target gave one; rss: the
    residual sum of squares over n_obs residuals (2 per point with "fixed", the normal one per point with
    "project", plus the tip's tangential one when the length is estimated); edf: the effective number of
    parameters (the hat matrix's trace; a whole number for a truncated series); lam: the smoothing weight
    (0 for a truncated series); iterations: Gauss-Newton steps; placement: "fixed" or "project".
    """

    coef: np.ndarray
    basis: BSplineBasis | LegendreBasis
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
    placement: str = "project"
    origin: tuple = (0.0, 0.0)  # the clamp's position Gamma(0), given or estimated (`origin_estimated`)
    origin_estimated: bool = False

    @property
    def kind(self) -> str:
        return "curve" if self.placement == "project" else "positions"

    @property
    def knots(self) -> np.ndarray | None:
        return getattr(self.basis, "knots", None)

    @property
    def scale(self) -> float:  # ThetaFit compatibility: the stations are fitted or given, never scaled
        return 1.0

    def theta(self, s, derivative: int = 0) -> np.ndarray:
        """theta or its derivative of order `derivative` (d/ds) at s (m,) in [0, L]; returns (m,)."""
        u = np.clip(np.asarray(s, dtype=np.float64) / self.length, 0.0, 1.0)
        return self.basis.value(self.coef, u, derivative) / self.length**derivative

    @property
    def theta0(self) -> float:
        return float(self.basis.value(self.coef, np.zeros(1))[0])

    def positions(self, s) -> np.ndarray:
        """Gamma(s) (m, 2) of the fitted curve clamped at `origin`, at s (m,) in [0, L] in any order (exact
        to round-off: the grid's panels break at every s)."""
        u = np.clip(np.asarray(s, dtype=np.float64) / self.length, 0.0, 1.0)
        grid = _Grid(self.basis, 4 * FIT_PANELS, breaks=u)
        return np.asarray(self.origin) + self.length * grid.integrate(self.coef, jacobian=False)[0][grid.edge_index(u)]

    def scaled(self, factor: float, origin=(0.0, 0.0)) -> CurveFit:
        """The same fit in a frame moved and scaled like the points: p -> (p - self.origin) * factor + origin.
        theta(u) is unchanged; lengths scale by factor, the residual sum of squares (and lam) by factor^2."""
        return replace(self, length=self.length * factor, stations=self.stations * factor,
                       sigma=self.sigma * factor, rss=self.rss * factor**2, lam=self.lam * factor**2,
                       origin=(float(origin[0]), float(origin[1])))


def _project(basis, grid: _Grid, g, coef, length, points, u, steps: int = 3):
    """Move stations u to the feet of the points on the curve by Newton steps along it (stay in [0, 1])."""
    for _ in range(steps):
        pos = length * grid.hermite(u, g, coef)[0]
        th, kap = basis.value(coef, u), basis.value(coef, u, 1) / length
        r = points - pos
        tr = np.cos(th) * r[:, 0] + np.sin(th) * r[:, 1]
        nr = -np.sin(th) * r[:, 0] + np.cos(th) * r[:, 1]
        denom = 1.0 - kap * nr
        step = np.where(denom > 0.3, tr / np.where(denom > 0.3, denom, 1.0), tr)
        u = np.clip(u + step / length, 0.0, 1.0)
    return u


OUT_OF_ORDER = 3.0  # a foot this many point spacings from its neighbours' running median is on another stretch


def in_order(u: np.ndarray, half_window: int = 3) -> np.ndarray:
    """Stations u (n,) of ordered points with every foot that jumped to another stretch of the curve put back
    between its neighbours (linear interpolation of the feet kept).

    Why: where a curve passes close to itself (a curled tip at sigma = 0.003 and 100 points), a noisy point's
    nearest foot can lie on the other stretch, a few tenths of the length away; its distance is small, but a
    rod measured in order has its points in order along it. A design that starts from such feet cannot move
    them back (its Newton steps are local) and stalls far above the noise level with every point after the
    jump held at it (docs/results/noisiest.md). A foot is out of order when it is more than OUT_OF_ORDER mean
    spacings from the running median of its 2 half_window + 1 neighbours."""
    u = np.asarray(u, dtype=np.float64)
    n = len(u)
    if n < 2 * half_window + 2:
        return u
    pad = np.pad(u, half_window, mode="edge")
    med = np.median(np.lib.stride_tricks.sliding_window_view(pad, 2 * half_window + 1), axis=1)
    spacing = (float(u.max()) - float(u.min())) / (n - 1)
    bad = np.abs(u - med) > OUT_OF_ORDER * max(spacing, 1e-300)
    if not bad.any() or bad.all():
        return u
    idx = np.arange(n)
    out = u.copy()
    out[bad] = np.interp(idx[bad], idx[~bad], u[~bad])
    return out


def default_knots(n_points: int) -> int:
    """Uniform knot intervals for n points: dense enough for a near-corner, never more than half the points."""
    return int(min(120, max(8, n_points // 2)))


def default_degree(n_points: int) -> int:
    """Legendre degree of a fixed-placement fit: up to MAX_DEGREE, a third of the points at most."""
    return int(min(MAX_DEGREE, max(2, n_points // 3)))


def _gauss_newton(linearise, x, aux, pen, sigma, rule, max_iter, tol, valid=lambda x: True, factor=None):
    """Penalised Gauss-Newton: lam chosen on each linearised problem, step halving on the penalised objective.

    linearise(x, aux) -> (rho (m,), jr (m, q), aux); returns x, aux, rho, lam, edf, iterations. factor: pen's,
    when known (`Smoother`).
    Converged when the linearised problem predicts a decrease of at most tol times the objective (why not
    the realised decrease: lam moves a little with every linearisation, which makes the realised one noisy).
    """
    rho, jr, aux = linearise(x, aux)
    lam, edf, it = 0.0, float(len(x)), 0
    for it in range(1, max_iter + 1):
        sm = Smoother(jr, jr @ x - rho, pen, center=x, factor=factor)
        lam = sm.choose(sigma, rule)
        edf = float(sm.edf(lam))
        x_new = sm.solve(lam)

        def objective(r, xv):
            return float(r @ r) + lam * float(xv @ pen @ xv)

        obj, accepted = objective(rho, x), False
        predicted = obj - float(sm.rss(lam)) - lam * float(x_new @ pen @ x_new)
        if predicted <= tol * obj:
            break
        step = x_new - x
        for _ in range(12):
            xt = x + step
            if valid(xt):
                rt, jt, at = linearise(xt, aux)
                if np.isfinite(rt).all() and objective(rt, xt) <= obj:
                    accepted = True
                    break
            step = 0.5 * step
        if not accepted:
            break
        x, rho, jr, aux = xt, rt, jt, at
        if float(np.abs(step).max()) < 1e-12 * max(1.0, float(np.abs(x).max())):
            break
    return x, aux, rho, lam, edf, it


def _check_common(pts, length, sigma, placement):
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 5:
        raise ValueError(f"points must have shape (n, 2) with n >= 5, got {pts.shape}")
    if length is not None and not (math.isfinite(length) and length > 0):
        raise ValueError(f"length must be None or a finite number > 0, got {length!r}")
    if sigma is not None and not (math.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"sigma must be None or a finite number >= 0, got {sigma!r}")
    if placement not in PLACEMENTS:
        raise ValueError(f"placement must be one of {PLACEMENTS}, got {placement!r}")


def fit_curve(points, s=None, length: float | None = None, theta0: float | None = None,
              sigma: float | None = None, knots: int | None = None, max_iter: int = 40,
              panels: int = FIT_PANELS, tol: float = 1e-6, placement: str = "project",
              degree: int | None = None, rule: str | None = None, origin=(0.0, 0.0)) -> CurveFit:
    """Fit a smooth curve clamped at `origin` to ordered points; see the module docstring.

    Args:
        points: (n, 2) ordered from the clamped end; every point is a measurement, the first too.
        s: (n,) stations: with placement "project" the starting ones, e.g. the chord length (default), refined
            to the feet; with "fixed" the points' exact arc lengths (required), kept as they are.
        length: the rod length when known (required with "fixed"); None estimates it (the last point is the
            free end).
        theta0: the clamp angle when known; None estimates it.
        sigma: the per-axis noise level when known and > 0 (the smoothing then follows the discrepancy
            principle); None or 0: robust generalised cross-validation, and sigma is estimated.
        knots, degree: the basis, a P-spline on `knots` uniform intervals (default `default_knots`) or a
            Legendre series of `degree` (default `default_degree`); placement "project" uses the P-spline
            unless degree is given, "fixed" the Legendre series unless knots is given.
        placement: "project" (every point moved to its foot, normal residuals) or "fixed" (given s, both
            residual components).
        rule: how lam is chosen (`rodnet.targets.smoothing`): "gcv" without sigma; with sigma the default is
            "ubre" for placement "fixed" and "discrepancy" for "project". Why two: with fixed stations the
            discrepancy level oversmooths (its fits of the paper's random targets lie ~1.3x as far from the
            clean curve); with fitted stations a wiggly curve reaches points by moving their feet, which the
            linearised edf does not count, and UBRE then now and then undersmooths (benchmarks/bench_fit.py).
        tol: Gauss-Newton stops once a step predicts a decrease below tol times the penalised objective.
        origin: the clamp's position (x, y) when it is known (default: the points' frame has the clamp at
            (0, 0)); None estimates it as two more unknowns (docs/physics.md §5.5): with "fixed" stations by
            variable projection (the residuals' mean is the shift), with "project" the first point keeps both
            residual components at s = 0 (as the tip does for the length), which fixes the clamp along the rod.
    """
    pts = np.asarray(points, dtype=np.float64)
    _check_common(pts, length, sigma, placement)
    if origin is None:
        fit = fit_curve(pts - pts[0], s, length, theta0, sigma, knots, max_iter, panels, tol, placement, degree,
                        rule, origin=_FREE)
        return replace(fit, origin=(float(pts[0, 0] + fit.origin[0]), float(pts[0, 1] + fit.origin[1])))
    free_origin = origin is _FREE
    if not free_origin:
        o = np.asarray(origin, dtype=np.float64)
        if o.shape != (2,) or not np.isfinite(o).all():
            raise ValueError(f"origin must be None or a finite (x, y) pair, got {origin!r}")
        if o.any():
            fit = fit_curve(pts - o, s, length, theta0, sigma, knots, max_iter, panels, tol, placement, degree, rule)
            return replace(fit, origin=(float(o[0]), float(o[1])))
    sigma = sigma if sigma else None
    if rule is None:
        rule = "gcv" if sigma is None else ("ubre" if placement == "fixed" else "discrepancy")
    n = len(pts)
    if placement == "project":
        key = ("legendre", int(degree)) if degree is not None else (
            "bspline", default_knots(n) if knots is None else int(knots))
        if n > 400:  # dense points: one start, from a running mean (below)
            return _fit_projected(pts, s, length, theta0, sigma, rule, key, max_iter, panels, tol, free_origin)
        # the basis is the user's when given; else the P-spline competes with short Legendre series (`_best_fit`)
        keys = [key] if knots is not None or degree is not None else [key, *(
            ("legendre", d) for d in PROJECTED_DEGREES if d < n // 3)]
        polyline = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum() + np.linalg.norm(pts[0]))
        return _best_fit([_fit_projected(pts, s, length, theta0, sigma, rule, k, max_iter, panels, tol,
                                         free_origin, start) for k in keys for start in PROJECTED_STARTS], polyline)
    if s is None or length is None:
        raise ValueError("placement='fixed' needs the points' arc lengths s and the rod length")
    s = np.asarray(s, dtype=np.float64)
    if s.shape != (n,) or not np.isfinite(s).all() or np.any(np.diff(s) < 0):
        raise ValueError(f"s must be a finite non-decreasing array of shape ({n},), got shape {s.shape}")
    key = ("bspline", int(knots)) if knots is not None else (
        "legendre", default_degree(n) if degree is None else int(degree))
    return _fit_fixed(pts[None], s, float(length), None if theta0 is None else np.array([float(theta0)]),
                      np.array([math.nan if sigma is None else float(sigma)]), rule, key, max_iter, panels, tol,
                      free_origin)[0]


def smooth_tangent_angles(points, s, length: float, theta0: float | None = None, sigma: float | None = None,
                          degree: int | None = None, at=None, free_origin: bool = False) -> np.ndarray:
    """Tangent angles of a penalised smooth curve through the points, clamped at the origin (unwrapped).

    x(s) and y(s) are one Legendre series (default degree `default_degree(n) + 1`) with the penalty
    int (d^4 / du^4)^2, x(0) = y(0) = 0, fitted to the points at s by one penalised least-squares problem with
    two right-hand sides, lam by the discrepancy principle (sigma > 0) or robust GCV. Returns the angles at
    `at` (default: s), the branch chosen so that the first is nearest theta0 when that is given.
    Why: the raw spline angles of noisy points carry noise ~ sigma sqrt(2) / h; this is the start of a
    positions fit, and costs one small eigen-decomposition.
    """
    pts = np.asarray(points, dtype=np.float64)
    u = np.asarray(s, dtype=np.float64) / length
    basis = LegendreBasis((default_degree(len(pts)) if degree is None else degree) + 1)
    _, t_map = _clamp_map(basis, None if free_origin else 0.0)  # free_origin: x(0), y(0) fitted too
    b = basis.matrix(u) @ t_map
    sm = Smoother(b, pts, t_map.T @ basis.penalty(basis.penalty_order + 1) @ t_map)
    coef = t_map @ sm.solve(sm.choose(sigma if sigma else None))  # (nb, 2)
    ua = u if at is None else np.asarray(at, dtype=np.float64) / length
    d = basis.matrix(ua, 1) @ coef
    angles = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    if theta0 is not None:
        angles += 2.0 * math.pi * round((theta0 - angles[0]) / (2.0 * math.pi))
    return angles


FIT_CHUNK = 64  # fixed-placement fits per batched pass (bounds the (chunk, panels, q, 2) Jacobian temporaries)


def _bmv(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """a (..., m, q) @ x (B, q) -> (B, m), one product per problem (the same shapes whatever B is)."""
    return np.matmul(a, x[:, :, None])[:, :, 0]


def _mean_over_points(a: np.ndarray) -> np.ndarray:
    """The mean of a (B, n, ...) over its points, keeping the axis (`fold_sum`, the same whatever B is)."""
    return (fold_sum(np.moveaxis(a, 1, -1)) / a.shape[1])[:, None]


def _quad(x: np.ndarray, factor: np.ndarray) -> np.ndarray:
    """x_b^T P x_b = |F x_b|^2 for x (B, q): (B,)."""
    fx = _bmv(factor, x)
    return fold_sum(fx * fx)


def _gauss_newton_batch(linearise, x, factor, sigma, codes, max_iter, tol):
    """`_gauss_newton` for B problems at once, each with its own lam, step halving and stop.

    linearise(x (b, q), rows (b,)) -> rho (b, m), jr (b, m, q) for the problems `rows`; x (B, q); factor
    (r, q) the penalty's (`Smoothers`); sigma (B,) (nan: unknown); codes (B,) the lam rules
    (`smoothing_batch.rule_codes`). A problem that has stopped is never computed on again, so each one's
    iterates are those it would have alone.
    Returns x, rho, jr (at the final x), lam, edf, iterations (per problem).
    """
    nb, q = x.shape
    x = x.copy()
    rho, jr = linearise(x, np.arange(nb))
    lam, edf, its = np.zeros(nb), np.full(nb, float(q)), np.zeros(nb, dtype=np.int64)
    active = np.arange(nb)
    for it in range(1, max_iter + 1):
        if not active.size:
            break
        its[active] = it
        xa, ra, ja = x[active], rho[active], jr[active]
        sm = Smoothers(ja, _bmv(ja, xa) - ra, factor, center=xa)
        la = sm.choose(sigma[active], codes[active])
        lam[active], edf[active] = la, sm.edf(la)
        x_new = sm.solve(la)
        obj = fold_sum(ra * ra) + la * _quad(xa, factor)
        predicted = obj - sm.rss(la) - la * _quad(x_new, factor)
        go = predicted > tol * obj
        rows, x0, obj0, la = active[go], xa[go], obj[go], la[go]
        step = x_new[go] - x0
        trying, accepted = np.arange(len(rows)), np.zeros(len(rows), dtype=bool)
        for _ in range(12 if rows.size else 0):
            xt = x0[trying] + step[trying]
            rt, jt = linearise(xt, rows[trying])
            ok = np.isfinite(rt).all(1)
            ok &= np.where(ok, fold_sum(rt * rt) + la[trying] * _quad(xt, factor), np.inf) <= obj0[trying]
            done = trying[ok]
            x[rows[done]], rho[rows[done]], jr[rows[done]] = xt[ok], rt[ok], jt[ok]
            accepted[done] = True
            trying = trying[~ok]
            if not trying.size:
                break
            step[trying] *= 0.5
        tiny = np.abs(step).max(1) < 1e-12 * np.maximum(1.0, np.abs(x[rows]).max(1))
        active = rows[accepted & ~tiny]
    return x, rho, jr, lam, edf, its


def _truncations(jr, x, rho, edf, sigma) -> np.ndarray:
    """Per problem, the number of leading parameters k of a truncated, unpenalised Legendre series whose fit
    beats the penalised one on the final linearisation by the Bayesian information criterion
    rss + log(m) sigma^2 k (edf for the penalised fit; sigma^2 its estimate rss / (m - edf) when not given),
    or 0 for none; jr (B, m, q), x (B, q), rho (B, m), edf (B,), sigma (B,) (nan: unknown).

    Why: a theta that is a low-degree polynomial (the paper's random targets) is fitted without bias by its
    own degree, where the penalised series pays a little bias (in theta' most) for its smoothness. Why BIC and
    not the risk estimate that chose lam: choosing among ~q nested truncations, UBRE now and then takes a
    degree or so too many, and each costs theta' more than it gains in the positions (on the paper protocol
    the direct baseline's e_clean: UBRE 0.130 sigma, BIC 0.124 sigma, the old degree search 0.124 sigma).
    All truncations come from one QR of [J z]: the rss of the first k columns' fit is the full fit's plus the
    tail of (Q^T z)^2.
    """
    nb, m, q = jr.shape
    r_full = np.linalg.qr(np.concatenate((jr, (_bmv(jr, x) - rho)[:, :, None]), axis=2), mode="r")
    qtz2 = r_full[:, :q, q] ** 2
    tail = np.concatenate((np.cumsum(qtz2[:, ::-1], axis=1)[:, ::-1][:, 1:], np.zeros((nb, 1))), axis=1)
    rss_k = r_full[:, q, q][:, None] ** 2 + tail  # k = 1..q
    rss_pen = fold_sum(rho * rho)
    known = np.isfinite(sigma) & (sigma > 0)
    weight = math.log(m) * np.where(known, np.where(known, sigma, 0.0) ** 2, rss_pen / np.maximum(m - edf, 1.0))
    scores = rss_k + weight[:, None] * np.arange(1, q + 1)
    best = np.argmin(scores, axis=1)
    better = (scores[np.arange(nb), best] < rss_pen + weight * edf) & (best + 1 < q)
    return np.where(better, best + 1, 0)


def _smooth_angles_batch(pts, u, theta0, sigma, at, free_origin) -> np.ndarray:
    """`smooth_tangent_angles` for B point sets (B, n, 2) at the same stations u (n,) in [0, 1]: the angles
    (B, len(at)) at `at` (u), one decomposition for all (`Smoothers.shared`); theta0 (B,) or None, sigma (B,)
    (nan: unknown)."""
    basis = LegendreBasis(default_degree(pts.shape[1]) + 1)
    _, t_map = _clamp_map(basis, None if free_origin else 0.0)  # free_origin: x(0), y(0) fitted too
    sm = Smoothers.shared(basis.matrix(u) @ t_map, pts, basis.penalty_factor(basis.penalty_order + 1) @ t_map)
    coef = np.matmul(t_map, sm.solve(sm.choose(sigma, rule_codes(sigma, None))))  # (B, nb, 2)
    d = np.matmul(basis.matrix(at, 1), coef)
    angles = np.unwrap(np.arctan2(d[:, :, 1], d[:, :, 0]), axis=1)
    if theta0 is not None:
        angles += 2.0 * math.pi * np.round((theta0 - angles[:, 0]) / (2.0 * math.pi))[:, None]
    return angles


@lru_cache(maxsize=32)
def _start_projection(key: tuple, panels: int, clamped: bool, u_bytes: bytes) -> np.ndarray:
    """The least-squares projection (q, Q) of angles at the grid's Gauss nodes onto the basis (weighted by the
    quadrature weights, so it approximates the L2 projection); read-only, shared like the grid."""
    grid = _fixed_grid(key, panels, clamped, u_bytes)
    sw = np.sqrt(grid.w)[:, None]
    proj = np.linalg.pinv(sw * grid.bx_q) * sw[:, 0]
    proj.setflags(write=False)
    return proj


class _Segments:
    """The Gauss nodes of a fixed-station grid (`_fixed_grid`) between consecutive stations, padded to one
    length L with zero weights: idx (n, L) node indices, w (n, L) weights, b (n, L, q) the basis (in x) there.
    Segment i runs from station i - 1 (the clamp for i = 0) to station i, so G at the stations is a cumulative
    sum over n segments rather than over every panel."""

    def __init__(self, grid: _Grid, u: np.ndarray):
        bounds = 4 * np.concatenate(([0], grid.edge_index(u)))  # node index where each segment starts
        sizes = np.diff(bounds)
        lag = np.arange(max(int(sizes.max()), 1))[None, :]
        inside = lag < sizes[:, None]
        self.idx = np.where(inside, bounds[:-1, None] + lag, 0)
        self.w = np.where(inside, grid.w[self.idx], 0.0)
        self.b = grid.bx_q[self.idx] * inside[:, :, None]

    def integrate(self, theta: np.ndarray, jacobian: bool = False, cols: int | None = None):
        """G (B, n, 2) = int_0^{u_i} (cos, sin) theta at the stations, from theta (B, Q) at the grid's Gauss
        nodes, and dG/dx (B, n, 2, cols) for the first `cols` parameters (default all) when asked."""
        th = theta[:, self.idx]  # (B, n, L)
        c, sn = np.cos(th) * self.w, np.sin(th) * self.w
        g = np.cumsum(np.stack((fold_sum(c), fold_sum(sn)), axis=2), axis=1)
        if not jacobian:
            return g, None
        nb, n, size = th.shape
        # the batch in the rows of one product per segment, (n, 2 B, L) @ (n, L, q): a problem's entries then
        # round alike whatever B is (with the batch in the columns, OpenBLAS's kernels do not)
        v = np.stack((-sn, c), axis=3).transpose(1, 0, 3, 2).reshape(n, 2 * nb, size)
        basis = self.b if cols is None else self.b[:, :, :cols]
        dg = np.matmul(v, basis)
        for i in range(1, n):  # the cumulative sum over the segments, row by row (contiguous, unlike cumsum's)
            dg[i] += dg[i - 1]
        return g, dg.reshape(n, nb, 2, -1).transpose(1, 0, 2, 3)


@lru_cache(maxsize=32)
def _station_segments(key: tuple, panels: int, clamped: bool, u_bytes: bytes) -> _Segments:
    """`_Segments` of `_fixed_grid(key, panels, clamped, u_bytes)`, shared like the grid; read-only."""
    segments = _Segments(_fixed_grid(key, panels, clamped, u_bytes), np.frombuffer(u_bytes))
    for arr in vars(segments).values():
        arr.setflags(write=False)
    return segments


def _fit_fixed(pts, s, big_l, theta0, sigma, rule, key, max_iter, panels, tol, free_origin=False) -> list:
    """Placement "fixed" for B point sets (B, n, 2) measured at the same s (n,) on rods of the same length:
    residuals Gamma(s_i) - p_i, both components, at the given s_i. theta0 (B,) or None (estimated); sigma (B,)
    (nan: unknown); rule: one for all, or None for each one's default. Returns B `CurveFit`s; each is the fit
    it would be alone (`_gauss_newton_batch`), in chunks of FIT_CHUNK.

    free_origin: Gamma(0) = c is fitted too. c enters linearly with a constant Jacobian, so it is projected
    out exactly (variable projection): the residuals and their Jacobian are centred over the points, c is
    their mean, and c costs 2 in edf."""
    if len(pts) > FIT_CHUNK:
        return [f for k in range(0, len(pts), FIT_CHUNK)
                for f in _fit_fixed(pts[k:k + FIT_CHUNK], s, big_l, None if theta0 is None else theta0[k:k + FIT_CHUNK],
                                    sigma[k:k + FIT_CHUNK], rule, key, max_iter, panels, tol, free_origin)]
    nb, n, _ = pts.shape
    codes = rule_codes(sigma, rule)
    u = np.ascontiguousarray(np.clip(s / big_l, 0.0, 1.0))
    clamped = theta0 is not None
    basis, _, unit, t_map, _ = _setup(key, panels, clamped)
    offset = unit[None, :] * (theta0[:, None] if clamped else np.zeros((nb, 1)))  # (B, nb)
    # G exact at the stations: clean points fit to round-off
    grid = _fixed_grid(key, panels, clamped, u.tobytes())
    segments = _station_segments(key, panels, clamped, u.tobytes())

    # start: the tangent angles of a smooth curve through the points, projected onto the basis
    ang = _smooth_angles_batch(pts, u, theta0, sigma, grid.nodes, free_origin)
    x = _bmv(_start_projection(key, panels, clamped, u.tobytes()), ang - _bmv(grid.basis_q, offset))

    def linearise(x, rows, cols=None):
        """Residuals (b, 2 n) and their Jacobian (b, 2 n, cols) in the first cols parameters, at x (b, q)."""
        coef = offset[rows] + _bmv(t_map, x)
        g, dg = segments.integrate(_bmv(grid.basis_q, coef), jacobian=True, cols=cols)
        r, j = big_l * g - pts[rows], big_l * dg
        if free_origin:
            r, j = r - _mean_over_points(r), j - _mean_over_points(j)
        return r.reshape(len(x), 2 * n), j.reshape(len(x), 2 * n, -1)

    x, rho, jr, lam, edf, its = _gauss_newton_batch(linearise, x, _penalty_factor(key, panels, clamped), sigma,
                                                    codes, max_iter, tol)
    if basis.kind == "legendre":
        ks = _truncations(jr, x, rho, edf, sigma)
        ks[codes == RULE_CODES["discrepancy"]] = 0
        q = x.shape[1]
        for k in np.unique(ks[ks > 0]):  # a truncated series scores better: refit it, unpenalised
            rows = np.flatnonzero(ks == k)

            def linearise_k(xk, sub, rows=rows, k=k):
                return linearise(np.concatenate((xk, np.zeros((len(xk), q - k))), axis=1), rows[sub], k)

            xk, rho_k, _, lam_k, edf_k, its_k = _gauss_newton_batch(
                linearise_k, x[rows, :k], np.zeros((0, k)), sigma[rows], codes[rows], max_iter, tol)
            x[rows] = np.concatenate((xk, np.zeros((len(rows), q - k))), axis=1)
            rho[rows], lam[rows], edf[rows], its[rows] = rho_k, lam_k, edf_k, its[rows] + its_k
    rss = fold_sum(rho * rho)
    coef = offset + _bmv(t_map, x)
    origin = np.zeros((nb, 2))
    if free_origin:
        edf = edf + 2.0
        origin = _mean_over_points(pts - big_l * segments.integrate(_bmv(grid.basis_q, coef))[0])[:, 0]
    return [CurveFit(coef=coef[i], basis=basis, length=big_l, stations=u * big_l,
                     sigma=math.sqrt(rss[i] / max(2 * n - edf[i], 1.0)), rss=float(rss[i]), n_obs=2 * n,
                     edf=float(edf[i]), lam=float(lam[i]), length_estimated=False, theta0_estimated=not clamped,
                     iterations=int(its[i]), placement="fixed", origin=(float(origin[i, 0]), float(origin[i, 1])),
                     origin_estimated=free_origin) for i in range(nb)]


PROJECTED_STARTS = ("segments", "smooth")
SAME_SIGMA = 1.15  # two fits whose sigma estimates are within this factor explain the points equally well
LONGER_THAN_POLYLINE = 0.02  # a fitted length past the points' polyline by more than this fraction loops
PROJECTED_DEGREES = (8, 12)  # the Legendre series that compete with the P-spline in a projected fit (`_best_fit`)


def _best_fit(fits: list[CurveFit], polyline: float) -> CurveFit:
    """Of projected fits from different starts and bases, the one that explains the points (the lowest sigma)
    unless several do about equally well (within SAME_SIGMA of the lowest): then the shortest curve. A curve
    longer than the points' own polyline (which noise only lengthens; `polyline`, plus LONGER_THAN_POLYLINE)
    loops between points that are close together, and loses to any that does not.

    Why two starts: with noise a good fraction of the point spacing (sigma = 0.003 at 100 points) the
    polyline's segment angles are noisy by ~ sigma sqrt(2) / h, and Gauss-Newton from them can settle in a
    curve with a small spurious loop (its feet jump along the loop; the length comes out ~15 % long); the
    angles of a smooth curve through the points (`smooth_tangent_angles`) avoid that but now and then cut a
    tight bend and stall far from the points. Why more than one basis: the P-spline's one smoothing weight is
    set by the whole curve, and on a curve whose bending grows steeply towards the tip (the paper's random
    paths at sigma = 0.003, 100 points) the choice smooths the tip away: sigma comes out 1.6-2.6x the noise
    and the clean points lie 0.5-1σ from the fit, from any start, the true curve's included
    (docs/results/noisiest.md); a Legendre series of low degree, whose fourth-derivative penalty costs a
    smooth steep bend little, follows it, and the P-spline keeps the near-corners of handwriting. Why the
    shortest of equal fits: a loop that the points do not ask for adds length while it lowers sigma a little
    by fitting noise."""
    plausible = [f for f in fits if f.length <= (1.0 + LONGER_THAN_POLYLINE) * polyline] or fits
    lo = min(f.sigma for f in plausible)
    return min((f for f in plausible if f.sigma <= SAME_SIGMA * lo), key=lambda f: f.length)


def _fit_projected(pts, s, length, theta0, sigma, rule, key, max_iter, panels, tol, free_origin=False,
                   start: str = "segments", ordered: bool = True) -> CurveFit:
    """Placement "project": every point at its foot, normal residuals; the length is fitted when not given,
    the clamp's position Gamma(0) = c when free_origin (the first point then stays at s = 0 with both residual
    components: the clamp's counterpart of the tip, which pins c along the rod). ordered: every foot kept in
    the points' order along the curve (`in_order`)."""
    n = len(pts)
    # chord length from the clamp (the first point need not be on it)
    chord = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))) + \
        float(np.linalg.norm(pts[0]))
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
    free_length = length is None
    big_l = float(s0[-1] if free_length else length)
    # with a known length the stations still start as the chord length rescaled to it: clipping the chord
    # at L would pile the last points (the inflation, ~(n-1)^2 sigma^2) onto the tip
    u = np.clip(s0 / max(float(s0[-1]), 1e-300), 0.0, 1.0)
    basis, grid, unit, t_map, pen_c = _setup(key, panels, theta0 is not None)
    offset = unit * (0.0 if theta0 is None else float(theta0))
    q_c = pen_c.shape[0]

    # start: the penalised spline through the polyline's segment angles (robust GCV on that linear problem), or
    # through the tangent angles of a smooth curve through the points (`_best_fit` says why two)
    seg = np.diff(smooth, axis=0)
    ang = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
    if theta0 is not None:
        ang += 2.0 * math.pi * round((theta0 - ang[0]) / (2.0 * math.pi))
    if start == "smooth":
        ang = smooth_tangent_angles(pts, s0, float(s0[-1]), theta0, sigma, at=0.5 * (s0[1:] + s0[:-1]),
                                    free_origin=free_origin)
    b_mid = basis.matrix(np.clip(0.5 * (u[1:] + u[:-1]), 0.0, 1.0))
    sm = Smoother(b_mid @ t_map, ang - b_mid @ offset, pen_c)
    x0 = sm.solve(sm.choose(None))

    def unpack(x):
        c = np.asarray(x[-2:], dtype=np.float64) if free_origin else np.zeros(2)
        return offset + t_map @ x[:q_c], (float(x[q_c]) if free_length else big_l), c

    def linearise(x, u):
        """Feet, residuals (m,) and their Jacobian (m, q) in the free parameters at x."""
        coef, lx, c = unpack(x)
        g, dg = grid.integrate(coef)
        u = _project(basis, grid, g, coef, lx, pts - c, u)
        if ordered:
            u = _project(basis, grid, g, coef, lx, pts - c, in_order(u))
        if free_length:
            u[-1] = 1.0
        if free_origin:
            u[0] = 0.0
        pos, jac = grid.hermite(u, g, coef, dg)
        pos, jac = lx * pos, lx * jac  # relative to the clamp c
        th = basis.value(coef, u)
        nrm = np.stack((-np.sin(th), np.cos(th)), axis=1)
        r = pos + c - pts
        k = 1 if free_origin else 0  # the first point's residual is its whole vector then (below)
        rho, cols = (nrm * r).sum(1)[k:], [np.einsum("ik,ikj->ij", nrm, jac)[k:]]
        if free_length:  # dGamma/dL = (Gamma - c) / L at fixed u
            cols.append(((nrm * pos).sum(1) / lx)[k:, None])
        if free_origin:  # dGamma/dc = I
            cols.append(nrm[k:])
        jr, rows, extra = np.hstack(cols), [], []
        if free_length:  # the tip keeps its tangential residual too
            tan = np.array([math.cos(th[-1]), math.sin(th[-1])])
            rows.append(np.concatenate((tan @ jac[-1], [tan @ pos[-1] / lx], tan if free_origin else [])))
            extra.append(tan @ r[-1])
        if free_origin:  # the first point at s = 0: Gamma(0) - p_0 = c - p_0, both components
            rows.extend(np.hstack((np.zeros((2, jr.shape[1] - 2)), np.eye(2))))
            extra.extend(r[0])
        if rows:
            jr, rho = np.vstack((jr, np.array(rows))), np.concatenate((rho, extra))
        return rho, jr, u

    x = np.append(x0, big_l) if free_length else x0
    if free_origin:
        x = np.append(x, [0.0, 0.0])
    pen = np.zeros((len(x), len(x)))
    pen[:q_c, :q_c] = pen_c
    x, u, rho, lam, edf, it = _gauss_newton(linearise, x, u, pen, sigma, rule, max_iter, tol,
                                            valid=lambda xt: not free_length or xt[q_c] > 0.2 * big_l)
    coef, big_l, c = unpack(x)
    rss = float(rho @ rho)
    return CurveFit(coef=coef, basis=basis, length=float(big_l), stations=u * big_l,
                    sigma=math.sqrt(rss / max(len(rho) - edf, 1.0)), rss=rss, n_obs=len(rho), edf=edf,
                    lam=float(lam), length_estimated=free_length, theta0_estimated=theta0 is None,
                    iterations=it, placement="project", origin=(float(c[0]), float(c[1])),
                    origin_estimated=free_origin)


def _fit_key(target) -> tuple:
    """What `fit_target`'s fit depends on."""
    return (hash(target.points.tobytes()), hash(target.s.tobytes()), target.length_known,
            target.length if target.length_known else None, target.theta0_known,
            target.theta0 if target.theta0_known else None, target.sigma, not target.needs_placement)


def cache_fit(target, fit: CurveFit) -> None:
    """Make `fit` the target's fit (e.g. the one `from_points` made in the user's frame, moved and scaled)."""
    target.meta["curve_fit"] = (_fit_key(target), fit)


def fit_target(target) -> CurveFit:
    """The one theta fit of a `Target`, with what it knows (s, length, theta0, sigma) held fixed.

    Placement "fixed" when the target's s are exact arc lengths and its length is known (the paper protocol;
    the known sigma, when > 0, sets the smoothing by the discrepancy principle), else "project" (chord-length s
    or an unknown length: stations, length and sigma estimated). The clamp is at the target's origin; every
    point, the first too, is a measurement. The fit is cached in target.meta["curve_fit"] under a fingerprint
    of its data, so a design fits each target once; `measure` drops the cache when it changes the points.
    """
    key = _fit_key(target)
    cached = target.meta.get("curve_fit")
    if cached is not None and cached[0] == key:
        return cached[1]
    fit = fit_curve(target.points, s=target.s, length=target.length if target.length_known else None,
                    theta0=target.theta0 if target.theta0_known else None,
                    sigma=target.sigma if target.sigma else None, placement="fixed" if key[-1] else "project")
    target.meta["curve_fit"] = (key, fit)
    return fit


def fit_thetas(fits: list[CurveFit], s: np.ndarray, derivative: int = 0) -> np.ndarray:
    """`CurveFit.theta(s, derivative)` of fits that share one basis and length: (B, m), one stacked product
    through the basis matrix at s (memoised for a Legendre basis)."""
    length = fits[0].length
    if any(f.basis.key != fits[0].basis.key or f.length != length for f in fits):
        raise ValueError("fit_thetas needs fits of one basis and length")
    b = fits[0].basis.matrix(np.clip(np.asarray(s, dtype=np.float64) / length, 0.0, 1.0), derivative)
    return np.matmul(b, np.stack([f.coef for f in fits])[:, :, None])[:, :, 0] / length**derivative


def fit_targets(targets) -> list[CurveFit]:
    """`fit_target` for many targets at once, each fit the same as `fit_target` alone and cached alike.

    The fixed-placement targets measured at the same s on rods of the same length, with the clamp angle known
    (or unknown) for all, are fitted together (`_fit_fixed`); the rest one at a time. Targets with the same
    data share one fit."""
    fits, groups = [None] * len(targets), {}
    for i, t in enumerate(targets):
        key = _fit_key(t)
        cached = t.meta.get("curve_fit")
        if cached is not None and cached[0] == key:
            fits[i] = cached[1]
        elif not key[-1] or not np.isfinite(t.points).all():  # key[-1]: not t.needs_placement
            fits[i] = fit_target(t)
        else:
            group = groups.setdefault((t.s.tobytes(), float(t.length), t.theta0_known), {})
            group.setdefault(key, []).append(i)
    for group in groups.values():
        first = [targets[idx[0]] for idx in group.values()]
        t0 = first[0]
        batch = _fit_fixed_targets(first) if len(first) > 1 else [fit_target(t0)]
        for key, idx, fit in zip(group, group.values(), batch):
            for i in idx:
                targets[i].meta["curve_fit"] = (key, fit)  # cache_fit's, with the key already made
                fits[i] = fit
    return fits


def _fit_fixed_targets(targets) -> list[CurveFit]:
    """`fit_curve`'s fixed placement, as `fit_target` calls it, for targets that share s, length and whether
    theta0 is known."""
    t0 = targets[0]
    pts = np.stack([np.asarray(t.points, dtype=np.float64) for t in targets])
    for p, t in zip(pts, targets):
        _check_common(p, float(t.length), t.sigma if t.sigma else None, "fixed")
    s = np.asarray(t0.s, dtype=np.float64)
    if s.shape != (pts.shape[1],) or not np.isfinite(s).all() or np.any(np.diff(s) < 0):
        raise ValueError(f"s must be a finite non-decreasing array of shape ({len(s)},), got shape {s.shape}")
    theta0 = np.array([float(t.theta0) for t in targets]) if t0.theta0_known else None
    sigma = np.array([float(t.sigma) if t.sigma else math.nan for t in targets])
    return _fit_fixed(pts, s, float(t0.length), theta0, sigma, None, ("legendre", default_degree(len(s))), 40,
                      FIT_PANELS, 1e-6)
