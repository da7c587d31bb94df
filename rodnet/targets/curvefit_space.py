"""One smooth fit of a curve in space to measured points (n, 3): the spatial twin of `rodnet.targets.curvefit`.

`fit_target_space(target)` is what a design of a 3D `Target` calls (the clamp at the target's origin, cached on
the target like `fit_target`); `fit_curve_space(points, ...)` fits any points and returns a `SpaceFit`: the
curve, every point's station (the arc length of its foot, or its given s), the rod length, the clamp's position
and tangent (each given or estimated) and the noise level estimated from the residuals (docs/physics.md §5).

The model. The curve has unit speed, r(s) = r0 + L int_0^{s/L} d3 du, and carries a rotation-minimising
(parallel-transport, twist-free) frame R(u) = [d1 d2 d3] (columns) with
    dR/du = R [w]x,   w = (k1(u), k2(u), 0),   i.e.  d1' = -k2 d3,  d2' = k1 d3,  d3' = k2 d1 - k1 d2,
k1, k2 the two curvatures times L (d/du = L d/ds). This is the convention of the spatial rod
(docs/physics.md §9): with R' = [omega]x R, omega = R u, u = (kappa1, kappa2, tau) = (k1, k2, 0) / L, so
kappa1 = -d3'.d2 and kappa2 = d3'.d1 (`rodnet.direct_space`), and a planar curve (d3 in the x-y plane, d1 = ez)
has kappa1 = theta', kappa2 = 0. The frame starts at the clamp frame whose d1 is the unit vector normal to d3
nearest ez (ex when d3 is along ez), d2 = d3 x d1: `frame_from_tangent`, the numpy twin of
`rodnet.scene.frame_from_tangent`. k1(u) and k2(u) are each a linear combination of the same basis as the
plane's theta, with one roughness penalty lam (c1^T P c1 + c2^T P c2) of one order less than the plane puts on
theta (the curvatures are theta's derivative): a cubic P-spline with second differences (the "project"
default; k linear in s costs nothing) or a Legendre series with int (d^3 k / du^3)^2 (the "fixed" default).

Numerics. The frame is stepped over a uniform u-grid (panels a multiple of the knot intervals) by the
fourth-order Magnus method with the two Gauss points of each panel, exp(h/2 (w_a + w_b) + sqrt(3)/12 h^2
w_a x w_b), the products taken by a parallel prefix scan; positions by the corrected trapezoid rule
h/2 (d3_k + d3_k+1) + h^2/12 (d3'_k - d3'_k+1), and anywhere between nodes by cubic Hermite interpolation
(exact tangent), as in the plane. The Jacobian in the curvature coefficients is the continuum one: a change
dw at u' turns the rest of the curve about r(u'), so
    dG(u)/dc1_j = P_j(u) x G(u) - Q_j(u),   P_j = int_0^u B_j d1,   Q_j = int_0^u B_j d1 x G
(d2 for c2), the integrals by the same corrected trapezoid rule, and d(d3)/dc1_j = P_j x d3. A turn of the
clamp frame turns the whole curve about r0; the clamp tangent's two unknowns are a rotation vector normal to the
start's d3 (a turn about d3 only re-writes (k1, k2) by a constant angle, so it is left out), and the final
frame is put back on `frame_from_tangent`'s d1 by turning (k1, k2) by that angle.

The fit is the plane's: penalised Gauss-Newton (`rodnet.targets.curvefit._gauss_newton`), lam chosen afresh on
every linearised problem (robust GCV without sigma; with sigma the discrepancy principle for "project", UBRE
for "fixed"). Placements:
- *project* (chord-length s or an unknown length): every point at its foot, where the residual Gamma(s_i) - p_i
  is normal to d3; its two components on d1 and d2 of the frame there are the residuals, with the normal
  projection of dGamma/dx as the reduced Jacobian (variable projection). The last point stays at s = L with its
  tangential residual too when the length is estimated; the first at s = 0 with all three components when the
  clamp's position is estimated. After each step the feet move by Newton steps along the curve, and a foot that
  jumped to another stretch is put back in order (`in_order`).
- *fixed* (exact s and a known length): all three components at the given stations.
Starts and protections: two starts, the curvatures of a smooth curve through the points (a penalised Legendre
series in x, y, z) and of a penalised spline through the polyline's segment directions, and, with chord-length
feet, the P-spline competes with two short Legendre series (`_best_fit_space`, as `_best_fit` in the plane).
A fit that has looped (longer than the points' polyline by LONGER_THAN_POLYLINE, or whose nearest feet are out
of the points' order) loses to any that has not.

The noise level: sigma_hat^2 = rss / (n_obs - edf), the residuals' mean square per coordinate left: with
"project" two normal coordinates a point (isotropic noise of sigma per axis leaves sigma^2 in each), plus the
tip's tangential one and the first point's three when those ends are fitted; with "fixed" three a point. edf is
the trace of the hat matrix, the clamp's, tangent's and length's unknowns included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .curvefit import (
    FIT_PANELS,
    LONGER_THAN_POLYLINE,
    PROJECTED_DEGREES,
    SAME_SIGMA,
    BSplineBasis,
    LegendreBasis,
    _gauss_newton,
    default_degree,
    default_knots,
    in_order,
)
from .smoothing import Smoother

SQRT3_12 = math.sqrt(3.0) / 12.0
GAUSS2 = (0.5 - math.sqrt(3.0) / 6.0, 0.5 + math.sqrt(3.0) / 6.0)  # two-point Gauss-Legendre on [0, 1]
SPACE_STARTS = ("smooth", "segments")
OUTPUT_PANELS = 4 * FIT_PANELS  # grid panels (at least) for a fit's positions and frames


def frame_from_tangent(d3) -> np.ndarray:
    """The clamp frame (3, 3), rows d1, d2, d3, of a clamp whose tangent is d3 (3,) (any length > 0): d1 the
    unit vector normal to d3 nearest ez (ex when d3 is along ez), d2 = d3 x d1. The numpy twin of
    `rodnet.scene.frame_from_tangent` (the targets room imports nothing outside itself); it continues the
    plane: for d3 = (cos theta0, sin theta0, 0), d1 = ez and d2 = (sin theta0, -cos theta0, 0)."""
    t = np.asarray(d3, dtype=np.float64)
    if t.shape != (3,) or not np.isfinite(t).all() or not np.linalg.norm(t) > 0:
        raise ValueError(f"a clamp tangent must be three finite numbers of length > 0, got {d3!r}")
    t = t / np.linalg.norm(t)
    d1 = np.array([0.0, 0.0, 1.0]) - t[2] * t
    if np.linalg.norm(d1) < 1e-8:
        d1 = np.array([1.0, 0.0, 0.0]) - t[0] * t
    d1 = d1 / np.linalg.norm(d1)
    return np.stack((d1, np.cross(t, d1), t))


def _expm(w: np.ndarray) -> np.ndarray:
    """exp([w]x) (..., 3, 3) of rotation vectors w (..., 3) (Rodrigues, with series for small angles)."""
    th2 = (w * w).sum(-1)
    th = np.sqrt(th2)
    small = th < 1e-4
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0 + th2 * th2 / 120.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - np.cos(ths)) / (ths * ths))
    k = np.zeros(w.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return np.eye(3) + a[..., None, None] * k + b[..., None, None] * (k @ k)


def _left_jacobian(a: np.ndarray) -> np.ndarray:
    """J (3, 3) with exp([a + da]x) = exp([J da]x) exp([a]x) to first order in da."""
    th2 = float(a @ a)
    th = math.sqrt(th2)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    if th < 1e-4:
        return np.eye(3) + 0.5 * k + k @ k / 6.0
    return np.eye(3) + (1.0 - math.cos(th)) / th2 * k + (th - math.sin(th)) / (th2 * th) * (k @ k)


def _prefix_products(e: np.ndarray) -> np.ndarray:
    """(M + 1, 3, 3): I, E_0, E_0 E_1, ..., E_0 ... E_{M-1} of e (M, 3, 3), by a Hillis-Steele scan."""
    a = e.copy()
    d = 1
    while d < len(a):
        a[d:] = a[:-d] @ a[d:]
        d *= 2
    return np.concatenate((np.eye(3)[None], a))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (3), broadcast (np.cross without its axis bookkeeping, which dominates here)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


def _basis(key: tuple):
    return BSplineBasis(key[1]) if key[0] == "bspline" else LegendreBasis(key[1])


class _SpaceGrid:
    """A uniform u-grid over [0, 1] for one basis: the basis (and its derivative) at the nodes and at the two
    Gauss points of every panel, and the curve's frame, positions and their Jacobian there (`evaluate`)."""

    def __init__(self, basis, panels: int):
        self.basis = basis
        self.m = basis.panels(panels)
        self.h = 1.0 / self.m
        self.nodes = np.linspace(0.0, 1.0, self.m + 1)
        self.b_n, self.b1_n = basis.matrix(self.nodes), basis.matrix(self.nodes, 1)
        self.b_g = [basis.matrix(self.nodes[:-1] + c * self.h) for c in GAUSS2]

    def evaluate(self, coef: np.ndarray, r0: np.ndarray, jacobian: bool = False) -> dict:
        """The curve of curvature coefficients coef (nb, 2) from the clamp frame r0 (3, 3) (columns d1, d2, d3):
        frames R (K, 3, 3) (columns), G (K, 3) = int_0^u d3 (the position over L, from the clamp), d3 and
        d3' = dd3/du (K, 3), and with `jacobian` dG and dd3 (3, K, 2 nb) in the coefficients (c1 then c2)."""
        h = self.h
        wa, wb = self.b_g[0] @ coef, self.b_g[1] @ coef
        omega = np.stack((0.5 * h * (wa[:, 0] + wb[:, 0]), 0.5 * h * (wa[:, 1] + wb[:, 1]),
                          SQRT3_12 * h * h * (wa[:, 0] * wb[:, 1] - wa[:, 1] * wb[:, 0])), axis=1)
        rot = r0 @ _prefix_products(_expm(omega))
        d1, d2, d3 = rot[:, :, 0], rot[:, :, 1], rot[:, :, 2]
        kn = self.b_n @ coef
        d3p = kn[:, 1:2] * d1 - kn[:, 0:1] * d2
        g = _cumulative(d3, d3p, h)
        out = dict(rot=rot, g=g, d3=d3, d3p=d3p, kn=kn)
        if not jacobian:
            return out
        # node first, (K, 6, nb): the cumulative sums run down contiguous rows
        nb = coef.shape[0]
        dg, dd3 = np.empty((3, self.m + 1, 2 * nb)), np.empty((3, self.m + 1, 2 * nb))
        bn, b1 = self.b_n[:, None, :], self.b1_n[:, None, :]
        for blk, (db, dbp) in enumerate(((d1, -kn[:, 1:2] * d3), (d2, kn[:, 0:1] * d3))):  # d1' = -k2 d3, d2' = k1 d3
            cg, cgp = _cross(db, g), _cross(dbp, g) + _cross(db, d3)
            vals = np.concatenate((db, cg), axis=1)[:, :, None]  # (K, 6, 1): P's integrand over B_j, then Q's
            ders = np.concatenate((dbp, cgp), axis=1)[:, :, None]
            both = _cumulative(vals * bn, vals * b1 + ders * bn, h)
            cols = slice(blk * nb, (blk + 1) * nb)
            for c in range(3):
                c1, c2 = (c + 1) % 3, (c + 2) % 3
                dg[c, :, cols] = both[:, c1] * g[:, c2, None] - both[:, c2] * g[:, c1, None] - both[:, 3 + c]
                dd3[c, :, cols] = both[:, c1] * d3[:, c2, None] - both[:, c2] * d3[:, c1, None]
        out.update(dg=dg, dd3=dd3)
        return out

    def at(self, ev: dict, coef: np.ndarray, u: np.ndarray, jacobian: bool = False):
        """At stations u (n,) in [0, 1]: positions G (n, 3) (cubic Hermite between nodes), the frame (n, 3, 3)
        (columns; a Magnus step from the node below), the curvatures (n, 2) and, with `jacobian`, dG (n, 2 nb, 3)."""
        u = np.clip(u, 0.0, 1.0)
        k = np.minimum((u / self.h).astype(np.int64), self.m - 1)
        t = u / self.h - k
        t2, t3 = t * t, t * t * t
        h00, h01 = 2 * t3 - 3 * t2 + 1, -2 * t3 + 3 * t2
        h10, h11 = self.h * (t3 - 2 * t2 + t), self.h * (t3 - t2)
        g, d3 = ev["g"], ev["d3"]
        pos = h00[:, None] * g[k] + h10[:, None] * d3[k] + h01[:, None] * g[k + 1] + h11[:, None] * d3[k + 1]
        du = u - self.nodes[k]
        n = len(u)
        # the curvatures at the two Gauss points of [u_k, u] and at u, from one basis matrix
        wa, wb, kap = np.split(self.basis.matrix(np.concatenate((self.nodes[k] + GAUSS2[0] * du,
                                                                  self.nodes[k] + GAUSS2[1] * du, u))) @ coef,
                               (n, 2 * n))
        omega = np.stack((0.5 * du * (wa[:, 0] + wb[:, 0]), 0.5 * du * (wa[:, 1] + wb[:, 1]),
                          SQRT3_12 * du * du * (wa[:, 0] * wb[:, 1] - wa[:, 1] * wb[:, 0])), axis=1)
        rot = ev["rot"][k] @ _expm(omega)
        if not jacobian:
            return pos, rot, kap, None
        dg, dd3 = ev["dg"], ev["dd3"]
        jac = (h00[:, None] * dg[:, k] + h10[:, None] * dd3[:, k] + h01[:, None] * dg[:, k + 1]
               + h11[:, None] * dd3[:, k + 1])
        return pos, rot, kap, np.moveaxis(jac, 0, 2)


def _cumulative(f: np.ndarray, fp: np.ndarray, h: float) -> np.ndarray:
    """int_0^{u_k} f at every node by the corrected trapezoid rule, from f and f' at the nodes (K, ...)."""
    inc = f[:-1] + f[1:]
    inc *= 0.5 * h
    inc += (h * h / 12.0) * (fp[:-1] - fp[1:])
    out = np.zeros_like(f)
    np.cumsum(inc, axis=0, out=out[1:])
    return out


@dataclass(frozen=True)
class SpaceFit:
    """A smooth unit-speed curve in space: r(s) = origin + int_0^s d3, with the rotation-minimising frame from
    `clamp_frame` and curvatures k(u) = basis(u) @ coef (nb, 2), u = s / length (the module docstring).

    length: the rod length (given or estimated, `length_estimated`); origin (3,): the clamp r(0) (given or
    estimated, `origin_estimated`); clamp_frame (3, 3): rows d1, d2, d3 at the clamp, d1 `frame_from_tangent`'s
    (`tangent` = d3, given or estimated, `tangent_estimated`); stations (n,): each point's foot or given s;
    sigma: the noise level per coordinate, sqrt(rss / (n_obs - edf)); rss over n_obs residuals; edf: the hat
    matrix's trace; lam: the smoothing weight; iterations: Gauss-Newton steps; placement: "project" or
    "fixed"; start: the start that won; looped: whether the curve was longer than the points' polyline or had
    nearest feet out of the points' order (a fit kept only when every start looped).
    """

    coef: np.ndarray
    basis: BSplineBasis | LegendreBasis
    length: float
    origin: np.ndarray
    clamp_frame: np.ndarray
    stations: np.ndarray
    sigma: float
    rss: float
    n_obs: int
    edf: float
    lam: float
    length_estimated: bool
    tangent_estimated: bool
    origin_estimated: bool
    iterations: int
    placement: str = "project"
    start: str = "smooth"
    looped: bool = False

    dim = 3

    @property
    def tangent(self) -> np.ndarray:
        """(3,) the unit tangent d3 at the clamp."""
        return self.clamp_frame[2]

    @property
    def kind(self) -> str:
        return "curve" if self.placement == "project" else "positions"

    def _at(self, s):
        s = np.asarray(s, dtype=np.float64).reshape(-1)
        if not np.isfinite(s).all():
            raise ValueError("s must be finite")
        grid = _space_grid(self.basis.key, OUTPUT_PANELS)
        ev = grid.evaluate(self.coef, self.clamp_frame.T)
        return grid.at(ev, self.coef, np.clip(s / self.length, 0.0, 1.0))

    def positions(self, s) -> np.ndarray:
        """r(s) (M, 3) at s (M,) in [0, length] (clipped there)."""
        pos = self._at(s)[0]
        return self.origin + self.length * pos

    def frames(self, s) -> np.ndarray:
        """(M, 3, 3) the frame at s, rows d1, d2, d3."""
        return np.swapaxes(self._at(s)[1], 1, 2)

    def darboux(self, s) -> np.ndarray:
        """(M, 3) the Darboux vector on the frame, (kappa1, kappa2, tau) = (k1, k2, 0) / length: u = R^T omega
        with R' = [omega]x R, R's columns d1, d2, d3 (tau = 0: the frame is rotation-minimising)."""
        kap = self._at(s)[2] / self.length
        return np.concatenate((kap, np.zeros((len(kap), 1))), axis=1)

    def derivatives(self, s):
        """(r, r', r'') each (M, 3) at s (M,): r' = d3, r'' = kappa2 d1 - kappa1 d2 (d/ds). A numpy array or a
        CPU tensor s is read as float64; for `rodnet.direct_space.direct_u0_space` give it
        ``lambda s: tuple(v[None] for v in fit.derivatives(s))`` (shapes (1, M, 3)) with clamp_frame."""
        pos, rot, kap, _ = self._at(np.asarray(s, dtype=np.float64))
        kap = kap / self.length
        d1, d2, d3 = rot[:, :, 0], rot[:, :, 1], rot[:, :, 2]
        return self.origin + self.length * pos, d3, kap[:, 1:2] * d1 - kap[:, 0:1] * d2

    def scaled(self, factor: float, origin=(0.0, 0.0, 0.0)) -> SpaceFit:
        """The same fit in a frame moved and scaled like the points: p -> (p - self.origin) * factor + origin.
        k(u) and the frame are unchanged; lengths scale by factor, the residual sum of squares (and lam) by
        factor^2."""
        o = np.asarray(origin, dtype=np.float64)
        if o.shape != (3,) or not np.isfinite(o).all():
            raise ValueError(f"origin must be a finite (x, y, z), got {origin!r}")
        return replace(self, length=self.length * factor, stations=self.stations * factor, sigma=self.sigma * factor,
                       rss=self.rss * factor**2, lam=self.lam * factor**2, origin=o)


_GRIDS: dict = {}


def _space_grid(key: tuple, panels: int) -> _SpaceGrid:
    """The grid of basis `key` with `panels` (at least), shared: a design fits many targets alike."""
    if (key, panels) not in _GRIDS:
        if len(_GRIDS) > 32:
            _GRIDS.clear()
        _GRIDS[(key, panels)] = _SpaceGrid(_basis(key), panels)
    return _GRIDS[(key, panels)]


def _unit_rows(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def _start(pts, u, key, tangent, sigma, start, free_origin, nodes):
    """The start's curvature coefficients (nb, 2) and clamp frame (3, 3) (columns): the curvatures of a smooth
    curve through the points (start "smooth": a penalised Legendre series in x, y, z at the stations u, the
    penalty int (d^5 / du^5)^2, clamped at the origin unless free_origin) or of a penalised P-spline through
    the polyline's segment directions (start "segments"), read off in the rotation-minimising frame from the
    clamp frame of `tangent` (given, or the smooth curve's at u = 0)."""
    n = len(pts)
    if start == "smooth":
        basis = LegendreBasis(default_degree(n) + 1)
        b = basis.matrix(u)
        pen = basis.penalty(basis.penalty_order + 1)
        if not free_origin:  # x(0) = 0: drop the basis' value at 0 through its pivot
            at0 = basis.matrix(np.zeros(1))[0]
            keep = np.delete(np.arange(basis.size), int(np.argmax(np.abs(at0))))
            t_map = np.eye(basis.size)[:, keep] - np.outer(basis.constant, at0[keep]) / float(basis.constant @ at0)
        else:
            t_map = np.eye(basis.size)
        sm = Smoother(b @ t_map, pts, t_map.T @ pen @ t_map)
        coef = t_map @ sm.solve(sm.choose(sigma))
        tan, tanp = basis.matrix(nodes, 1) @ coef, basis.matrix(nodes, 2) @ coef
    else:
        basis = BSplineBasis(default_knots(n))
        seg = _unit_rows(np.diff(pts, axis=0))
        sm = Smoother(basis.matrix(0.5 * (u[1:] + u[:-1])), seg, basis.penalty(3))
        coef = sm.solve(sm.choose(None))
        tan, tanp = basis.matrix(nodes) @ coef, basis.matrix(nodes, 1) @ coef
    size = np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-300)
    t = tan / size
    tp = (tanp - (t * tanp).sum(1, keepdims=True) * t) / size
    frame = frame_from_tangent(t[0] if tangent is None else tangent)
    d1 = frame[0] - (frame[0] @ t[0]) * t[0]
    # parallel transport: d1 turned by the least rotation taking t_k to t_k+1, I + [c]x + [c]x^2 / (1 + t_k.t_k+1)
    c = _cross(t[:-1], t[1:])
    kc = np.zeros((len(c), 3, 3))
    kc[:, 0, 1], kc[:, 0, 2], kc[:, 1, 2] = -c[:, 2], c[:, 1], -c[:, 0]
    kc[:, 1, 0], kc[:, 2, 0], kc[:, 2, 1] = c[:, 2], -c[:, 1], c[:, 0]
    dot = np.maximum(1.0 + (t[:-1] * t[1:]).sum(1), 1e-12)
    steps = np.eye(3) + kc + kc @ kc / dot[:, None, None]
    # the products steps_k-1 ... steps_0, as transposes of a right-multiplied scan
    turns = np.swapaxes(_prefix_products(np.swapaxes(steps, 1, 2)), 1, 2)
    d1s = _unit_rows(turns @ (d1 / np.linalg.norm(d1)))
    d1s = _unit_rows(d1s - (d1s * t).sum(1, keepdims=True) * t)
    d2s = _cross(t, d1s)
    kap = np.stack((-(tp * d2s).sum(1), (tp * d1s).sum(1)), axis=1)
    fit_basis = _basis(key)
    coef_k = np.linalg.lstsq(fit_basis.matrix(nodes), kap, rcond=None)[0]
    return coef_k, frame.T


def _chord(pts: np.ndarray) -> np.ndarray:
    """Chord length from the origin (the first point need not be on it)."""
    return np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))) + \
        float(np.linalg.norm(pts[0]))


def _fit_space(pts, s, length, tangent, sigma, rule, key, max_iter, panels, tol, free_origin, start,
               placement) -> SpaceFit:
    """One fit from one start (the module docstring); pts relative to the clamp (to the first point when
    free_origin: the clamp is then fitted as three more unknowns)."""
    n = len(pts)
    chord = _chord(pts)
    smooth = pts
    s0 = chord if s is None else np.asarray(s, dtype=np.float64)
    if placement == "project" and n > 400:  # dense points: their chord length is mostly noise (as the plane)
        w = n // 200
        kernel = np.ones(2 * w + 1) / (2 * w + 1)
        smooth = np.stack([np.convolve(np.pad(pts[:, k], w, mode="edge"), kernel, mode="valid")
                           for k in range(3)], 1)
        smooth[0] = pts[0]
        if s is None:
            s0 = _chord(smooth) - float(np.linalg.norm(smooth[0])) + float(np.linalg.norm(pts[0]))
    free_length = length is None
    big_l = float(s0[-1] if free_length else length)
    u = np.clip(s0 / max(float(s0[-1]), 1e-300), 0.0, 1.0) if placement == "project" else \
        np.clip(s0 / big_l, 0.0, 1.0)
    grid = _space_grid(key, panels)
    basis, nb = grid.basis, grid.basis.size
    coef0, r_ref = _start(smooth, u, key, tangent, sigma, start, free_origin, grid.nodes)
    free_tangent = tangent is None
    q_c = 2 * nb
    i_a, i_l = q_c, q_c + (2 if free_tangent else 0)
    i_c = i_l + (1 if free_length else 0)
    q = i_c + (3 if free_origin else 0)
    e_ref = r_ref[:, :2]  # the start frame's d1, d2: the tangent's two unknowns turn about them

    def unpack(x):
        coef = x[:q_c].reshape(2, nb).T
        a = e_ref @ x[i_a:i_a + 2] if free_tangent else np.zeros(3)
        r0 = _expm(a) @ r_ref
        lx = float(x[i_l]) if free_length else big_l
        c = x[i_c:i_c + 3] if free_origin else np.zeros(3)
        return coef, a, r0, lx, c

    def project(ev, coef, lx, p, u, steps=3):
        """Stations u moved to the feet of p by Newton steps along the curve."""
        for _ in range(steps):
            pos, rot, kap, _ = grid.at(ev, coef, u)
            r = p - lx * pos
            d3 = rot[:, :, 2]
            d3p = (kap[:, 1:2] * rot[:, :, 0] - kap[:, 0:1] * rot[:, :, 1]) / lx
            tr = (d3 * r).sum(1)
            denom = 1.0 - (d3p * r).sum(1)
            step = np.where(denom > 0.3, tr / np.where(denom > 0.3, denom, 1.0), tr)
            u = np.clip(u + step / lx, 0.0, 1.0)
        return u

    def model(x, u, ordered=True):
        coef, a, r0, lx, c = unpack(x)
        ev = grid.evaluate(coef, r0, jacobian=True)
        if placement == "project":
            u = project(ev, coef, lx, pts - c, u)
            if ordered:  # a foot that jumped to another stretch: back in order, and onto its foot there
                kept = in_order(u)
                if np.any(kept != u):
                    u = project(ev, coef, lx, pts - c, kept)
            if free_length:
                u[-1] = 1.0
            if free_origin:
                u[0] = 0.0
        g, rot, _, dg = grid.at(ev, coef, u, jacobian=True)
        pos = lx * g  # relative to the clamp
        jac = np.zeros((n, q, 3))
        jac[:, :q_c] = lx * dg
        if free_tangent:  # a turn dphi = J_l(a) e_m da_m of the clamp frame turns the curve about the clamp
            jl = _left_jacobian(a)
            for m in range(2):
                jac[:, i_a + m] = _cross(jl @ e_ref[:, m], pos)
        if free_length:  # dGamma/dL = (Gamma - c) / L at fixed u
            jac[:, i_l] = g
        if free_origin:
            jac[:, i_c:i_c + 3] = np.eye(3)
        return u, pos + c - pts, rot, jac

    def linearise(x, u):
        u, r, rot, jac = model(x, u)
        if placement == "fixed":
            return r.ravel(), jac.transpose(0, 2, 1).reshape(3 * n, q), u
        k = 1 if free_origin else 0
        rho = [np.einsum("ik,ik->i", rot[k:, :, b], r[k:]) for b in (0, 1)]
        rows = [np.einsum("ik,iqk->iq", rot[k:, :, b], jac[k:]) for b in (0, 1)]
        rho, jr = list(np.stack(rho, 1).ravel()), [np.stack(rows, 1).reshape(-1, q)]
        if free_length:  # the tip keeps its tangential residual too
            rho.append(float(rot[-1, :, 2] @ r[-1]))
            jr.append((jac[-1] @ rot[-1, :, 2])[None])
        if free_origin:  # the first point at s = 0: all three components
            rho.extend(r[0])
            jr.append(jac[0].T)
        return np.asarray(rho), np.vstack(jr), u

    pen_c = basis.penalty(basis.penalty_order - 1)
    pen = np.zeros((q, q))
    pen[:nb, :nb] = pen[nb:q_c, nb:q_c] = pen_c
    x = np.zeros(q)
    x[:q_c] = coef0.T.ravel()
    if free_length:
        x[i_l] = big_l
    x, u, rho, lam, edf, it = _gauss_newton(linearise, x, u, pen, sigma, rule, max_iter, tol,
                                            valid=lambda xt: not free_length or xt[i_l] > 0.2 * big_l)
    coef, _, r0, big_l, c = unpack(x)
    rss = float(rho @ rho)
    looped = False
    if placement == "project":
        raw = model(x, u, ordered=False)[0]
        polyline = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum() + (0.0 if free_origin else
                                                                                  np.linalg.norm(pts[0])))
        looped = bool(big_l > (1.0 + LONGER_THAN_POLYLINE) * polyline or np.any(in_order(raw) != raw))
    # back on frame_from_tangent's d1: a turn by alpha about d3 turns (k1, k2) by alpha
    canon = frame_from_tangent(r0[:, 2])
    turn = (canon @ r0)[:2, :2]  # R0c^T R0, the twist's 2 x 2 block
    coef = coef @ turn.T
    return SpaceFit(coef=coef, basis=basis, length=float(big_l), origin=np.asarray(c, dtype=np.float64).copy(),
                    clamp_frame=canon, stations=u * big_l, sigma=math.sqrt(rss / max(len(rho) - edf, 1.0)),
                    rss=rss, n_obs=len(rho), edf=float(edf), lam=float(lam), length_estimated=free_length,
                    tangent_estimated=free_tangent, origin_estimated=free_origin, iterations=it,
                    placement=placement, start=start, looped=looped)


def _best_fit_space(fits: list[SpaceFit]) -> SpaceFit:
    """Of fits from different starts and bases, the one that explains the points (the lowest sigma) unless
    several do about equally well (within SAME_SIGMA of the lowest): then the shortest curve. A fit that has
    looped (`SpaceFit.looped`) loses to any that has not (`rodnet.targets.curvefit._best_fit` says why)."""
    plausible = [f for f in fits if not f.looped] or fits
    lo = min(f.sigma for f in plausible)
    return min((f for f in plausible if f.sigma <= SAME_SIGMA * lo), key=lambda f: f.length)


def fit_curve_space(points, s=None, length: float | None = None, clamp=None, tangent=None,
                    sigma: float | None = None, knots: int | None = None, degree: int | None = None,
                    placement: str | None = None, rule: str | None = None, max_iter: int = 40,
                    panels: int = FIT_PANELS, tol: float = 1e-6, starts=SPACE_STARTS) -> SpaceFit:
    """Fit a smooth curve in space to ordered points; see the module docstring.

    Args:
        points: (n, 3), n >= 8, ordered from the clamped end; every point is a measurement, the first too.
        s: (n,) stations: with placement "project" the starting ones (default: the chord length), refined to
            the feet; with "fixed" the points' exact arc lengths, kept.
        length: the rod length when known; None estimates it (the last point is the free end).
        clamp: (3,) the clamp's position when known; None estimates it (three more unknowns; the first point
            keeps its three residual components at s = 0).
        tangent: (3,) the clamp's tangent d3 when known (any length > 0); None estimates it.
        sigma: the per-coordinate noise level when known and > 0; None or 0: robust GCV, and sigma is estimated.
        knots, degree: the basis of k1 and k2, a P-spline on `knots` uniform intervals (default `default_knots`)
            or a Legendre series of `degree` (default `default_degree`); "project" uses the P-spline (and, with
            neither given and n <= 400, lets Legendre series of degree 8 and 12 compete), "fixed" the Legendre
            series unless knots is given.
        placement: "project", "fixed", or None: "fixed" when s and length are given, else "project".
        rule: how lam is chosen ("gcv", "ubre", "discrepancy"); default as `rodnet.targets.curvefit.fit_curve`.
        starts: which starts compete ("smooth", "segments"; both by default).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 8:
        raise ValueError(f"points must have shape (n, 3) with n >= 8, got {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("points has NaN or inf")
    if np.any(np.linalg.norm(np.diff(pts, axis=0), axis=1) == 0):
        raise ValueError("points repeats a point (a row equals the row before it); a strand's points must be "
                         "distinct")
    if length is not None and not (math.isfinite(length) and length > 0):
        raise ValueError(f"length must be None or a finite number > 0, got {length!r}")
    if sigma is not None and not (math.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"sigma must be None or a finite number >= 0, got {sigma!r}")
    if tangent is not None:
        tangent = frame_from_tangent(tangent)[2]
    if placement is None:
        placement = "fixed" if s is not None and length is not None else "project"
    if placement not in ("project", "fixed"):
        raise ValueError(f"placement must be 'project', 'fixed' or None, got {placement!r}")
    n = len(pts)
    if s is not None:
        s = np.asarray(s, dtype=np.float64)
        if s.shape != (n,) or not np.isfinite(s).all() or np.any(np.diff(s) < 0):
            raise ValueError(f"s must be a finite non-decreasing array of shape ({n},), got shape {s.shape}")
    if placement == "fixed" and (s is None or length is None):
        raise ValueError("placement='fixed' needs the points' arc lengths s and the rod length")
    bad = [st for st in starts if st not in SPACE_STARTS]
    if bad or not starts:
        raise ValueError(f"starts must be some of {SPACE_STARTS}, got {starts!r}")
    if clamp is None:
        shift, free_origin = pts[0].copy(), True
    else:
        shift = np.asarray(clamp, dtype=np.float64)
        if shift.shape != (3,) or not np.isfinite(shift).all():
            raise ValueError(f"clamp must be None or a finite (x, y, z), got {clamp!r}")
        free_origin = False
    sigma = sigma if sigma else None
    if rule is None:
        rule = "gcv" if sigma is None else ("ubre" if placement == "fixed" else "discrepancy")
    if placement == "fixed":
        keys = [("bspline", int(knots)) if knots is not None else (
            "legendre", default_degree(n) if degree is None else int(degree))]
    else:
        key = ("legendre", int(degree)) if degree is not None else (
            "bspline", default_knots(n) if knots is None else int(knots))
        keys = [key] if knots is not None or degree is not None or n > 400 else [key, *(
            ("legendre", d) for d in PROJECTED_DEGREES if d < n // 3)]
        if n > 400:
            starts = ("segments",)
    fits = [_fit_space(pts - shift, s, length, tangent, sigma, rule, k, max_iter, panels, tol, free_origin, st,
                       placement) for k in keys for st in starts]
    best = _best_fit_space(fits)
    return replace(best, origin=best.origin + shift)


def _fit_key_space(target) -> tuple:
    """What `fit_target_space`'s fit depends on."""
    return ("space", hash(target.points.tobytes()), hash(target.s.tobytes()), target.length_known,
            target.length if target.length_known else None, target.clamp_tangent_known,
            target.clamp_tangent.tobytes() if target.clamp_tangent_known else None, target.sigma,
            not target.needs_placement)


def cache_fit_space(target, fit: SpaceFit) -> None:
    """Make `fit` the 3D target's fit (e.g. the one `from_points` made in the user's frame, moved and scaled)."""
    target.meta["curve_fit"] = (_fit_key_space(target), fit)


def fit_target_space(target) -> SpaceFit:
    """The one fit of a 3D `Target`, with what it knows held fixed: the clamp at the target's origin (0, 0, 0),
    the clamp tangent when `clamp_tangent_known`, the length when `length_known`, sigma when given, and the
    stations when its s are exact arc lengths with a known length (placement "fixed"; else "project").
    Cached in target.meta["curve_fit"] under a fingerprint of its data, like `fit_target`; `measure` drops the
    cache when it changes the points."""
    if target.dim != 3:
        raise ValueError(f"fit_target_space fits a target in space (points (n, 3)), got dim {target.dim}")
    key = _fit_key_space(target)
    cached = target.meta.get("curve_fit")
    if cached is not None and cached[0] == key:
        return cached[1]
    fit = fit_curve_space(target.points, s=target.s, length=target.length if target.length_known else None,
                          clamp=np.zeros(3), tangent=target.clamp_tangent if target.clamp_tangent_known else None,
                          sigma=target.sigma if target.sigma else None,
                          placement="fixed" if key[-1] else "project")
    target.meta["curve_fit"] = (key, fit)
    return fit


__all__ = ["SpaceFit", "cache_fit_space", "fit_curve_space", "fit_target_space", "frame_from_tangent"]
