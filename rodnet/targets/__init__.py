"""Target curves for the inverse design: generators, loaders, measurement effects and the `Target` record.

`make_target(kind, **params)` builds any of them by name:
random, circle, spiral, cross, letter_u, letter_c, letter_l, letter_a, file (path=...), image (path=...).
Measurement effects (noise, quantisation, rotation, units) are applied separately with `measure`.
"""

from __future__ import annotations

import math

from .base import Target, check_order, check_points
from .curvefit import CurveFit, fit_curve, fit_target
from .fit import ThetaFit, fit_theta_auto, fit_theta_positions, fit_theta_tangent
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

    The points are validated (`check_points`, which also refuses points that are not in order along a
    curve) and moved so the first point, the clamp, is at the origin. units="unit" divides them by their
    polyline length (the paper's code does this; noise makes that length longer than the rod, so the rod is
    then a little shorter than 1 and its length is estimated by the design), "physical" multiplies them by
    `scale` (e.g. metres per file unit). s: given arc lengths (scaled alike) or None for chord length.
    length: the rod length in the output units when it is known; None: unknown, estimated from the points
    (`rodnet.targets.curvefit`). theta0: the clamp angle, or None to estimate it from the same fit.
    sigma: the sensor's noise level in the file's units, when known (scaled with the points).
    meta["units"] records the factor the points were multiplied by.
    """
    if units not in UNITS:
        raise ValueError(f"units must be one of {UNITS}, got {units!r}")
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a finite number > 0, got {scale!r}")
    pts, s = check_points(points, s=s, name=name)
    check_order(pts, name=name)
    pts = pts - pts[0]
    s = chord_length(pts) if s is None else s - s[0]
    factor = 1.0 / float(s[-1]) if units == "unit" else scale
    if units == "unit" and length is not None:
        raise ValueError("length is given in the file's units but units='unit' rescales the points to unit "
                         "polyline length; use units='physical' (with scale) to give a rod length")
    pts, s = pts * factor, s * factor
    length_known = length is not None
    length = float(length) * factor if length_known else float(s[-1])
    sigma = None if sigma is None else float(sigma) * factor
    meta = {"units": {"units": units, "factor": factor}}
    target = Target(points=pts, s=s, length=length, theta0=0.0 if theta0 is None else float(theta0),
                    sigma=sigma, eta=eta, name=name, meta=meta, length_known=length_known,
                    theta0_known=theta0 is not None)
    if theta0 is None:
        target.theta0 = fit_target(target).theta0
    return target


def from_file(path, **params) -> Target:
    """A `Target` from a points file (`load_points`); params as for `from_points`."""
    points, s = load_points(path)
    params.setdefault("name", f"file:{path}")
    return from_points(points, s=s, **params)


def from_image(path, px_to_m: float | None = None, clamp=None, n_points: int = 101,
               threshold: float | None = None, method: str = "flatten", smooth_px: float = 2.5,
               denoise_px: float = 1.0, background_px: float | None = None, min_area_fraction: float = 0.05,
               units: str = "unit", **params) -> Target:
    """A `Target` from a photo or scan of one dark stroke (`trace_image`, which takes the tracing params).

    Scale: with px_to_m (metres per pixel) the target is in metres, points = pixels * px_to_m, whatever
    `units` says; without it (None), units="unit" scales the curve to unit length and units="physical" is
    refused (an image alone has no physical size). Other params (theta0, sigma, eta, length, name) are as
    for `from_points`; `scale` is refused (px_to_m is the image's scale).

    meta["trace"] reports the tracing: traced_length_px (the traced centreline's length in pixels),
    traced_length (the same in the target's units), n_points, stroke_width_px, threshold (the method used),
    units and per_px (target units per pixel), with the rest of `trace_image`'s info. The target's own length
    is its n_points polyline's, a little shorter than traced_length on a curved stroke (chords cut the
    bends: about 0.1 % for a U at 101 points).
    """
    import dataclasses

    if units not in UNITS:
        raise ValueError(f"units must be one of {UNITS}, got {units!r}")
    if "scale" in params:
        raise ValueError("an image target is scaled by px_to_m (metres per pixel), not scale")
    if px_to_m is None and units == "physical":
        raise ValueError("units='physical' needs px_to_m (metres per pixel) for an image target: give "
                         "px_to_m=..., or units='unit' for a curve of unit length")
    points, info = trace_image(path, px_to_m=1.0 if px_to_m is None else px_to_m, clamp=clamp,
                               n_points=n_points, threshold=threshold, method=method, smooth_px=smooth_px,
                               denoise_px=denoise_px, background_px=background_px,
                               min_area_fraction=min_area_fraction, return_info=True)
    params.setdefault("name", f"image:{path}")
    physical = px_to_m is not None
    target = from_points(points, units="physical" if physical else "unit", scale=1.0, **params)
    per_px = float(px_to_m) if physical else float(target.s[-1] / chord_length(points)[-1])
    info.update(units="physical" if physical else "unit", per_px=per_px,
                traced_length=info["traced_length_px"] * per_px)
    return dataclasses.replace(target, meta={**target.meta, "trace": info})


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
    "check_order",
    "check_points",
    "CurveFit",
    "fit_curve",
    "fit_target",
    "chord_length",
    "circle",
    "cross",
    "fit_theta_auto",
    "fit_theta_positions",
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
