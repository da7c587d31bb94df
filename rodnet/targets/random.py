"""The paper's random targets (Sec. 5.1): theta(s) a random polynomial, sampled uniformly in arc length.

theta(s) = sum_k c_k s^k with c_k ~ U[-coef_range, coef_range] (k = 0..degree, drawn in that order from
`numpy.random.default_rng(seed)`), S = `length`, `n_points` samples at uniform s. The rod is clamped at the
origin at angle theta0 = theta(0) = c_0. Positions are integrated by composite Gauss-Legendre quadrature
(`positions_from_theta`, ~1e-14), not the trapezoid rule of the authors' script, so the clean points lie on
the curve theta describes.
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import polynomial as P

from .base import Target
from .geometry import positions_from_theta


def random_target(seed: int = 0, degree: int = 5, coef_range: float = 10.0, n_points: int = 101,
                  length: float = 1.0, eta: float | None = None) -> Target:
    """A clean random target: points (n_points, 2) at exact arc lengths s, clean = points, sigma = 0.

    The coefficients (lowest power first) are kept in ``meta["coefficients"]``.
    """
    if not (isinstance(degree, (int, np.integer)) and degree >= 0):
        raise ValueError(f"degree must be an integer >= 0, got {degree!r}")
    if not coef_range > 0:
        raise ValueError(f"coef_range must be > 0, got {coef_range!r}")
    if not (isinstance(n_points, (int, np.integer)) and n_points >= 5):
        raise ValueError(f"n_points must be an integer >= 5, got {n_points!r}")
    if not length > 0:
        raise ValueError(f"length must be > 0, got {length!r}")
    rng = np.random.default_rng(seed)
    coef = rng.uniform(-coef_range, coef_range, size=degree + 1)
    s = np.linspace(0.0, length, n_points)
    points = positions_from_theta(lambda t: P.polyval(t, coef), s, length)
    return Target(points=points, s=s, length=length, theta0=float(coef[0]), clean=points.copy(), sigma=0.0,
                  eta=eta, name=f"random-{seed}", meta={"coefficients": coef, "seed": seed})
