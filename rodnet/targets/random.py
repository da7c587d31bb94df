"""The paper's random targets (Sec. 5.1): theta(s) a random polynomial, sampled uniformly in arc length; and the
same protocol carried into space.

theta(s) = sum_k c_k s^k with c_k ~ U[-coef_range, coef_range] (k = 0..degree, drawn in that order from
`numpy.random.default_rng(seed)`), S = `length`, `n_points` samples at uniform s. The rod is clamped at the
origin at angle theta0 = theta(0) = c_0. Positions are integrated by composite Gauss-Legendre quadrature
(`positions_from_theta`, ~1e-14), not the trapezoid rule of the authors' script, so the clean points lie on
the curve theta describes.

In space (`random3d`) the tangent is d3(s) = (cos phi cos theta, cos phi sin theta, sin phi): theta is the planar
target's polynomial (its coefficients drawn first, so theta is `random_target`'s for the same seed and degree)
and phi(s), the elevation out of the x-y plane (the plane of gravity, -y), is a second random polynomial of the
same degree with coefficients from U[-coef_range_z, coef_range_z], drawn next from the same generator.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.polynomial import polynomial as P

from .base import Target
from .geometry import positions_from_tangent, positions_from_theta

COEF_RANGE_Z = 0.25  # rad: the elevation's coefficient range (why: `random3d`)


def _check(degree, coef_range, n_points, length) -> None:
    if not (isinstance(degree, (int, np.integer)) and degree >= 0):
        raise ValueError(f"degree must be an integer >= 0, got {degree!r}")
    if not coef_range > 0:
        raise ValueError(f"coef_range must be > 0, got {coef_range!r}")
    if not (isinstance(n_points, (int, np.integer)) and n_points >= 5):
        raise ValueError(f"n_points must be an integer >= 5, got {n_points!r}")
    if not length > 0:
        raise ValueError(f"length must be > 0, got {length!r}")


def random_target(seed: int = 0, degree: int = 5, coef_range: float = 10.0, n_points: int = 101,
                  length: float = 1.0, eta: float | None = None) -> Target:
    """A clean random target: points (n_points, 2) at exact arc lengths s, clean = points, sigma = 0.

    The coefficients (lowest power first) are kept in ``meta["coefficients"]``.
    """
    _check(degree, coef_range, n_points, length)
    rng = np.random.default_rng(seed)
    coef = rng.uniform(-coef_range, coef_range, size=degree + 1)
    s = np.linspace(0.0, length, n_points)
    points = positions_from_theta(lambda t: P.polyval(t, coef), s, length)
    return Target(points=points, s=s, length=length, theta0=float(coef[0]), clean=points.copy(), sigma=0.0,
                  eta=eta, name=f"random-{seed}", meta={"coefficients": coef, "seed": seed})


def tangent_3d(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """The unit tangent (3, Q) of azimuth theta (Q,) in the x-y plane and elevation phi (Q,) out of it."""
    return np.stack((np.cos(phi) * np.cos(theta), np.cos(phi) * np.sin(theta), np.sin(phi)))


def _max_abs(coef: np.ndarray, length: float) -> float:
    """max |p(s)| over [0, length] of the polynomial p (coefficients lowest power first): at an end or where
    p' = 0."""
    roots = P.polyroots(P.polyder(coef)) if coef.size > 2 else np.zeros(0)
    inside = roots.real[(np.abs(roots.imag) <= 1e-12 * (1 + np.abs(roots))) & (roots.real > 0) & (roots.real < length)]
    return float(np.abs(P.polyval(np.concatenate(([0.0, length], inside)), coef)).max())


def random3d(seed: int = 0, degree: int = 5, coef_range: float = 10.0, coef_range_z: float = COEF_RANGE_Z,
             n_points: int = 101, length: float = 1.0, eta: float | None = None) -> Target:
    """A clean random target in space: points (n_points, 3) at exact arc lengths s, clean = points, sigma = 0.

    theta(s) = sum_k a_k s^k, a_k ~ U[-coef_range, coef_range], drawn first (the planar target's), then
    phi(s) = sum_k b_k s^k, b_k ~ U[-coef_range_z, coef_range_z], from `numpy.random.default_rng(seed)`; the tangent
    d3 = (cos phi cos theta, cos phi sin theta, sin phi) is integrated from the clamp at the origin by composite
    Gauss-Legendre quadrature (`positions_from_tangent`, ~1e-14). The clamp tangent is d3(0) (known), theta0 its
    azimuth a_0.

    Why coef_range_z = 0.25: with degree 5 and S = 1, |phi| <= 6 x 0.25 = 1.5 rad < pi/2 for every seed, so the
    tangent never reaches a pole: (theta, phi) stay the tangent's azimuth and elevation, and the x-y angle of d3 is
    the planar target's theta. The shapes still leave the plane: over seeds 0-499 the median z extent is 0.14 S
    (10-90 %: 0.05-0.30 S), against a median in-plane extent of 0.44 S along the longer axis and 0.25 S along the
    shorter. A degree, range or length whose phi reaches pi/2 somewhere on [0, S] is refused (ValueError).

    meta: coefficients (theta's, lowest power first), coefficients_z (phi's), seed, coef_range, coef_range_z,
    degree.
    """
    _check(degree, coef_range, n_points, length)
    if not (math.isfinite(coef_range_z) and coef_range_z >= 0):
        raise ValueError(f"coef_range_z must be a finite number >= 0, got {coef_range_z!r}")
    rng = np.random.default_rng(seed)
    coef = rng.uniform(-coef_range, coef_range, size=degree + 1)
    coef_z = rng.uniform(-coef_range_z, coef_range_z, size=degree + 1)
    highest = _max_abs(coef_z, length)
    if highest >= 0.5 * math.pi:
        raise ValueError(f"random3d seed {seed}: the elevation phi reaches |phi| = {highest:.4g} rad on [0, {length}], "
                         f"at or past a pole (pi/2); take a smaller coef_range_z (now {coef_range_z}) or degree")
    s = np.linspace(0.0, length, n_points)
    points = positions_from_tangent(lambda t: tangent_3d(P.polyval(t, coef), P.polyval(t, coef_z)), s, length)
    clamp = tangent_3d(coef[:1], coef_z[:1])[:, 0]
    return Target(points=points, s=s, length=length, theta0=float(coef[0]), clean=points.copy(), sigma=0.0,
                  eta=eta, name=f"random3d-{seed}", clamp_tangent=clamp, clamp_tangent_known=True,
                  meta={"coefficients": coef, "coefficients_z": coef_z, "seed": seed, "degree": degree,
                        "coef_range": coef_range, "coef_range_z": coef_range_z})
