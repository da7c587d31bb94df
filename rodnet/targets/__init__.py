"""Target curves for the inverse design: generators, loaders, measurement effects and the `Target` record.

`make_target(kind, **params)` builds any of them by name:
random, circle, spiral, cross, letter_u, letter_c, letter_l, letter_a, file (path=...), image (path=...).
Measurement effects (noise, quantisation, rotation, units) are applied separately with `measure`.
"""

from __future__ import annotations

import math

import numpy as np

from .base import Target, check_points
from .fit import ThetaFit, fit_theta_auto, fit_theta_positions, fit_theta_projected, fit_theta_tangent
from .geometry import chord_length, positions_from_theta
from .image import trace_image
from .io import load_points, save_points
from .measure import measure
from .patterns import PATTERNS, circle, cross, letter_a, letter_c, letter_l, letter_u, spiral
from .random import random_target

UNITS = ("unit", "physical")


def from_points(points, s=None, length: float | None = None, theta0: float | None = None,
                eta: float | None = None, sigma: float | None = None, units: str = "unit", scale: float = 1.0,
                name: str = "points") -> Target:
    """A `Target` from a measured polyline (n, 2) ordered from the clamped end.

    The points are validated (`check_points`) and moved so the first point, the clamp, is at the origin.
    units="unit" scales them to unit length (the paper's convention), "physical" multiplies them by `scale`
    (e.g. metres per file unit). s: given arc lengths (scaled alike) or None for chord length; length: the
    rod length in the output units (default: the last s). theta0: the clamp angle, or None to estimate it
    from a low-degree tangent fit at s = 0.
    """
    if units not in UNITS:
        raise ValueError(f"units must be one of {UNITS}, got {units!r}")
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a finite number > 0, got {scale!r}")
    pts, s = check_points(points, s=s, name=name)
    pts = pts - pts[0]
    s = chord_length(pts) if s is None else s - s[0]
    factor = 1.0 / (s[-1] if length is None else length) if units == "unit" else scale
    pts, s = pts * factor, s * factor
    length = float(s[-1]) if (length is None or units == "unit") else float(length) * scale
    if theta0 is None:
        theta0 = float(fit_theta_tangent(pts, s, length, min(6, len(pts) // 4 + 1)).theta(np.zeros(1))[0])
    return Target(points=pts, s=s, length=length, theta0=theta0, sigma=sigma, eta=eta, name=name)


def from_file(path, **params) -> Target:
    """A `Target` from a points file (`load_points`); params as for `from_points`."""
    points, s = load_points(path)
    params.setdefault("name", f"file:{path}")
    return from_points(points, s=s, **params)


def from_image(path, px_to_m: float = 1.0, clamp=None, n_points: int = 101, threshold: float | None = None,
               **params) -> Target:
    """A `Target` from a photo or scan of one dark stroke (`trace_image`); params as for `from_points`."""
    points = trace_image(path, px_to_m=px_to_m, clamp=clamp, n_points=n_points, threshold=threshold)
    params.setdefault("name", f"image:{path}")
    return from_points(points, **params)


KINDS = {"random": random_target, **PATTERNS, "file": from_file, "image": from_image}


def make_target(kind: str, **params) -> Target:
    """Build a target by kind name with its parameters, e.g. ``make_target("random", seed=3)`` or
    ``make_target("file", path="points.csv")``."""
    if kind not in KINDS:
        raise ValueError(f"unknown target kind {kind!r}; expected one of {sorted(KINDS)}")
    if kind in ("file", "image") and params.get("path") in (None, "???"):
        raise ValueError(f"target kind {kind!r} needs path=..., got {params.get('path')!r}")
    return KINDS[kind](**params)


__all__ = [
    "KINDS",
    "Target",
    "ThetaFit",
    "check_points",
    "chord_length",
    "circle",
    "cross",
    "fit_theta_auto",
    "fit_theta_positions",
    "fit_theta_projected",
    "fit_theta_tangent",
    "from_file",
    "from_image",
    "from_points",
    "letter_a",
    "letter_c",
    "letter_l",
    "letter_u",
    "load_points",
    "make_target",
    "measure",
    "positions_from_theta",
    "random_target",
    "save_points",
    "spiral",
    "trace_image",
]
