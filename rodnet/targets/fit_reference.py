"""The fixed-placement fit one target at a time: the reference the batched fit is checked against.

`rodnet.targets.curvefit._fit_fixed` fits many point sets at once (stacked decompositions, docs/design.md §2).
This is the same algorithm written for one target with scipy's QR, triangular solves and SVD and numpy's
lstsq, as the fit was before it was batched: the start from the tangent angles of a smooth curve through the
points (`smooth_tangent_angles`), penalised Gauss-Newton (`curvefit._gauss_newton`, `Smoother`), the BIC
truncation and its unpenalised refit. With accurate=False its smoothers take the eigen-decomposition of
R^-T P R^-1, as the fit did before it was batched; with accurate=True (the default) the SVD of F R^-1, as the
batched fit does (`rodnet.targets.smoothing_batch` says why). The two round differently, and the
Gauss-Newton stop (a predicted decrease below 1e-6 of the objective) can turn a last-bit difference into one
more or one fewer step, so they agree at the fit's own precision, not to the bit (tests/test_fit_batch.py,
`python benchmarks/bench_fit_batch.py`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import qr

from .curvefit import (
    FIT_PANELS,
    CurveFit,
    LegendreBasis,
    _clamp_map,
    _fixed_grid,
    _gauss_newton,
    _penalty_factor,
    _setup,
    default_degree,
    smooth_tangent_angles,
)
from .smoothing import Smoother


def fit_fixed_reference(target, accurate: bool = True, max_iter: int = 40, tol: float = 1e-6) -> CurveFit:
    """`fit_target`'s fit of a target with exact s and a known length (placement "fixed"), one at a time."""
    pts, s, big_l = np.asarray(target.points, dtype=np.float64), np.asarray(target.s, dtype=np.float64), target.length
    theta0 = target.theta0 if target.theta0_known else None
    sigma = target.sigma if target.sigma else None
    rule = "gcv" if sigma is None else "ubre"
    n, key = len(pts), ("legendre", default_degree(len(pts)))
    u = np.clip(s / big_l, 0.0, 1.0)
    basis, _, unit, t_map, pen = _setup(key, FIT_PANELS, theta0 is not None)
    offset = unit * (0.0 if theta0 is None else float(theta0))
    grid = _fixed_grid(key, FIT_PANELS, theta0 is not None, np.ascontiguousarray(u).tobytes())
    at = grid.edge_index(u)
    ang = _start_angles(pts, u, theta0, sigma, grid.nodes) if accurate else \
        smooth_tangent_angles(pts, s, big_l, theta0, sigma, at=grid.nodes * big_l)
    sw = np.sqrt(grid.w)[:, None]
    x, *_ = np.linalg.lstsq(sw * grid.bx_q, sw[:, 0] * (ang - grid.basis_q @ offset), rcond=None)

    def linearise(x, aux):
        g, dg = grid.integrate(offset + t_map @ x)
        return (big_l * g[at] - pts).ravel(), (big_l * dg[at]).transpose(0, 2, 1).reshape(2 * n, -1), aux

    factor = _penalty_factor(key, FIT_PANELS, theta0 is not None) if accurate else None
    x, _, rho, lam, edf, it = _gauss_newton(linearise, x, None, pen, sigma, rule, max_iter, tol, factor=factor)
    k = _truncation(linearise, x, rho, edf, sigma)
    if k is not None:
        q = len(x)

        def linearise_k(xk, aux):
            r, j, aux = linearise(np.concatenate((xk, np.zeros(q - k))), aux)
            return r, j[:, :k], aux

        xk, _, rho, lam, edf, it2 = _gauss_newton(linearise_k, x[:k], None, np.zeros((k, k)), sigma, rule,
                                                  max_iter, tol)
        x, it = np.concatenate((xk, np.zeros(q - k))), it + it2
    rss = float(rho @ rho)
    return CurveFit(coef=offset + t_map @ x, basis=basis, length=big_l, stations=u * big_l,
                    sigma=math.sqrt(rss / max(len(rho) - edf, 1.0)), rss=rss, n_obs=len(rho), edf=edf,
                    lam=float(lam), length_estimated=False, theta0_estimated=theta0 is None, iterations=it,
                    placement="fixed")


def _start_angles(pts, u, theta0, sigma, at) -> np.ndarray:
    """`curvefit.smooth_tangent_angles` at `at` (u), its smoother decomposed through the penalty's factor."""
    basis = LegendreBasis(default_degree(len(pts)) + 1)
    _, t_map = _clamp_map(basis, 0.0)
    factor = basis.penalty_factor(basis.penalty_order + 1) @ t_map
    sm = Smoother(basis.matrix(u) @ t_map, pts, factor.T @ factor, factor=factor)
    d = basis.matrix(at, 1) @ (t_map @ sm.solve(sm.choose(sigma)))
    angles = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    if theta0 is not None:
        angles += 2.0 * math.pi * round((theta0 - angles[0]) / (2.0 * math.pi))
    return angles


def _truncation(linearise, x, rho, edf, sigma) -> int | None:
    """`curvefit._truncations` for one fit: the BIC-best truncation k, or None."""
    _, jr, _ = linearise(x, None)
    m, q = jr.shape
    r_full = qr(np.hstack((jr, (jr @ x - rho)[:, None])), mode="r", check_finite=False)[0]
    qtz2 = r_full[:q, q] ** 2
    rss_k = float(r_full[q, q]) ** 2 + np.concatenate((np.cumsum(qtz2[::-1])[::-1][1:], [0.0]))
    rss_pen = float(rho @ rho)
    weight = math.log(m) * (sigma**2 if sigma else rss_pen / max(m - edf, 1.0))
    scores = rss_k + weight * np.arange(1, q + 1)
    best = int(np.argmin(scores))
    return best + 1 if scores[best] < rss_pen + weight * edf and best + 1 < q else None
