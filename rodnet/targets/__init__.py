"""Target curves for the inverse design: generators, loaders, measurement effects and the `Target` record.

`make_target(kind, **params)` builds any of them by name:
random, circle, spiral, cross, letter_u, letter_c, letter_l, letter_a, file (path=...), image (path=...) in the
plane; helix and random3d in space (points (n, 3)).
Measurement effects (noise, quantisation, rotation, units) are applied separately with `measure`.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from .base import Target, check_order, check_points
from .curvefit import CurveFit, cache_fit, fit_curve, fit_target
from .curvefit_space import SpaceFit, cache_fit_space, fit_curve_space, fit_target_space, frame_from_tangent
from .fit import ThetaFit, fit_theta_auto, fit_theta_positions, fit_theta_tangent
from .frame import Frame, frame_of, user_points
from .geometry import chord_length, positions_from_tangent, positions_from_theta
from .helix import helix
from .image import trace_image
from .io import load_points, save_points
from .measure import measure
from .patterns import PATTERNS, circle, cross, letter_a, letter_c, letter_l, letter_u, spiral
from .random import random3d, random_target

UNITS = ("unit", "physical")
log = logging.getLogger(__name__)
UPSIDE_DOWN = 0.02  # of the points' height: a first point this near the bottom, a last this near the top


def warn_if_tip_first(points: np.ndarray, name: str = "points") -> str | None:
    """The warning (also logged) when the first point, where the rod is clamped, is the lowest of the points
    and the last the highest: a hanging rod listed from its free end. Such a file is designed as given, clamped
    at its bottom end; the warning says so and how to turn it round. None when the points hang from the first.
    points: (n, 2) or (n, 3); low and high are along y, the gravity axis, in the plane and in space alike."""
    y = np.asarray(points, dtype=np.float64)[:, 1]
    height = float(np.ptp(y))
    if height <= 0 or y[0] > y.min() + UPSIDE_DOWN * height or y[-1] < y.max() - UPSIDE_DOWN * height:
        return None
    text = (f"{name}: the first point, where the rod is clamped, is the lowest and the last the highest: the rod "
            f"is designed clamped at its bottom end. If the points run from the free end (tip first), reverse "
            f"their order so that the clamped end comes first")
    log.warning(text)
    return text


def from_points(points, s=None, length: float | None = None, theta0: float | None = None,
                eta: float | None = None, sigma: float | None = None, units: str = "unit", scale: float = 1.0,
                clamp=None, name: str = "points", tangent=None) -> Target:
    """A `Target` from a measured polyline (n, 2), or (n, 3) in space, ordered from the clamped end
    (docs/physics.md §5.5).

    The user's frame is the file's coordinates times `scale`; every point is a measurement, the first too.
    One fit (`fit_curve`) estimates what is not given: the clamp's position (`clamp`, in the file's units, when
    the fixture's position is known), the clamp angle `theta0`, the rod length `length` (in the user's units)
    and where the points sit. The returned target is in the design's frame, the clamp at the origin:
    units="unit" divides by the rod length (given or estimated, never the noisy polyline's), so that the given
    eta is eta L^3 of the real rod; units="physical" keeps the user's units. target.meta["frame"] is the
    `Frame` that maps it back: every output of a run is written in the user's frame.
    s: given arc lengths from the clamp (in the file's units; None: unknown, the points are placed by the fit).
    sigma: the sensor's noise level in the file's units, when known.
    Points in space (n, 3) go through the spatial fit (`fit_curve_space`): `clamp` is then [x, y, z], the
    clamp tangent d3 is estimated unless `tangent` (3,) is given (theta0 is refused), and the target carries
    the fit's tangent as `clamp_tangent` (clamp_tangent_known only when given, as theta0_known in the plane)
    and a `Frame` whose origin has three components.
    """
    if units not in UNITS:
        raise ValueError(f"units must be one of {UNITS}, got {units!r}")
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a finite number > 0, got {scale!r}")
    if length is not None and not (isinstance(length, (int, float)) and math.isfinite(length) and length > 0):
        raise ValueError(f"length must be None or a finite number > 0 (the rod length), got {length!r}")
    pts, s = check_points(points, s=s, name=name)
    check_order(pts, name=name)
    upside_down = warn_if_tip_first(pts, name)
    if pts.shape[1] == 3:
        return _from_points_space(pts, s, length, theta0, tangent, eta, sigma, units, scale, clamp, name,
                                  upside_down)
    if tangent is not None:
        raise ValueError("tangent is the clamp tangent of points in space (n, 3); planar points take theta0")
    user = pts * scale
    s = None if s is None else s * scale
    sigma = None if sigma is None else float(sigma) * scale
    if clamp is not None:
        c = np.asarray(clamp, dtype=np.float64)
        if c.shape != (2,) or not np.isfinite(c).all():
            raise ValueError(f"clamp must be None or a finite [x, y] in the file's units, got {clamp!r}")
        clamp = c * scale
    probe = Target(points=user, s=s, length=length, theta0=0.0 if theta0 is None else float(theta0), sigma=sigma,
                   length_known=length is not None, theta0_known=theta0 is not None)
    fit = fit_curve(user, s=probe.s, length=length, theta0=theta0, sigma=sigma if sigma else None,
                    placement="project" if probe.needs_placement else "fixed", origin=clamp)
    origin = fit.origin
    factor = 1.0 / fit.length if units == "unit" else 1.0
    # a file's coordinates are in metres when the user says so: units="physical" or a scale (m per file unit)
    unit = "m" if units == "physical" or scale != 1.0 else "file units"
    frame = Frame(origin=origin, factor=factor, units=units, scale=float(scale),
                  clamp_source="estimated" if clamp is None else "given", points=user, unit=unit)
    target = Target(points=frame.to_internal(user), s=None if s is None else s * factor,
                    length=fit.length * factor, theta0=fit.theta0, sigma=None if sigma is None else sigma * factor,
                    eta=eta, name=name, meta={"units": {"units": units, "factor": factor}, "frame": frame,
                                              **({"warning": upside_down} if upside_down else {})},
                    length_known=length is not None, theta0_known=theta0 is not None)
    cache_fit(target, fit.scaled(factor))
    return target


def _from_points_space(pts, s, length, theta0, tangent, eta, sigma, units, scale, clamp, name,
                       upside_down) -> Target:
    """`from_points` for points in space (n, 3), checked already: the plane's contract with the spatial fit."""
    if theta0 is not None:
        raise ValueError("theta0 is the clamp angle of planar points; points in space (n, 3) take "
                         "tangent=[tx, ty, tz] (the clamp's d3)")
    user = pts * scale
    s = None if s is None else s * scale
    sigma = None if sigma is None else float(sigma) * scale
    if clamp is not None:
        c = np.asarray(clamp, dtype=np.float64)
        if c.shape != (3,) or not np.isfinite(c).all():
            raise ValueError(f"clamp must be None or a finite [x, y, z] in the file's units, got {clamp!r}")
        clamp = c * scale
    if tangent is not None:
        tangent = frame_from_tangent(tangent)[2]
    probe = Target(points=user, s=s, length=length, sigma=sigma, length_known=length is not None,
                   clamp_tangent=tangent, clamp_tangent_known=tangent is not None)
    fit = fit_curve_space(user, s=probe.s, length=length, clamp=clamp, tangent=tangent,
                          sigma=sigma if sigma else None, placement="project" if probe.needs_placement else "fixed")
    factor = 1.0 / fit.length if units == "unit" else 1.0
    unit = "m" if units == "physical" or scale != 1.0 else "file units"
    frame = Frame(origin=tuple(float(v) for v in fit.origin), factor=factor, units=units, scale=float(scale),
                  clamp_source="estimated" if clamp is None else "given", points=user, unit=unit)
    target = Target(points=frame.to_internal(user), s=None if s is None else s * factor,
                    length=fit.length * factor, clamp_tangent=fit.tangent, clamp_tangent_known=tangent is not None,
                    sigma=None if sigma is None else sigma * factor, eta=eta, name=name,
                    meta={"units": {"units": units, "factor": factor}, "frame": frame,
                          **({"warning": upside_down} if upside_down else {})},
                    length_known=length is not None)
    cache_fit_space(target, fit.scaled(factor))
    return target


def from_file(path, **params) -> Target:
    """A `Target` from a points file (`load_points`); params as for `from_points`."""
    points, s = load_points(path)
    params.setdefault("name", f"file:{path}")
    return from_points(points, s=s, **params)


def from_image(path, px_to_m: float | None = None, clamp=None, n_points: int = 101,
               threshold: float | None = None, method: str = "flatten", smooth_px: float = 2.5,
               denoise_px: float = 1.0, background_px: float | None = None, min_area_fraction: float = 0.05,
               ends: str = "auto", marker=None, units: str = "unit", **params) -> Target:
    """A `Target` from a photo or scan of one dark stroke (`trace_image`, which takes the tracing params).

    Scale: with px_to_m (metres per pixel) the target is in metres, points = pixels * px_to_m, whatever
    `units` says; without it (None), units="unit" scales the curve to unit length and units="physical" is
    refused (an image alone has no physical size). px_to_m="auto" reads metres per pixel from the printed
    `marker` in view ({kind, size_mm, pattern}), whose homography also undoes the camera's tilt
    (`rodnet.targets.marker`; the `photo` extra). Other params (theta0, sigma, eta, length, name) are as
    for `from_points`; `scale` is refused (px_to_m is the image's scale).

    The clamp: where the rod leaves the clamp's fixture when one is in view (trace info clamp_source "fixture";
    `trace_image`), else estimated by the fit like any file's.
    meta["trace"] reports the tracing: traced_length_px (the traced centreline's length in pixels),
    traced_length (the same in the user's units: metres with px_to_m, else pixels), n_points,
    stroke_width_px, threshold (the method used), units and per_px (the user's units per pixel), with the rest
    of `trace_image`'s info. As for every target, the clamp and the rod length are then estimated by the fit
    (`from_points`) and the design's frame divides by that length with units="unit".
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
                               min_area_fraction=min_area_fraction, ends=ends, marker=marker, return_info=True)
    params.setdefault("name", f"image:{path}")
    physical = px_to_m is not None
    if info.get("clamp_source") == "fixture" and "clamp" not in params:
        params["clamp"] = info["clamp"]  # where the rod leaves the fixture in view: the clamp is seen, not guessed
    target = from_points(points, units="physical" if physical else "unit", scale=1.0, **params)
    per_px = float(info["px_to_m"]) if physical else 1.0  # the user's units per pixel: metres, or pixels
    info.update(units="physical" if physical else "unit", per_px=per_px,
                traced_length=info["traced_length_px"] * per_px)
    frame = dataclasses.replace(target.meta["frame"], unit="m" if physical else "px")  # pixels without px_to_m
    return dataclasses.replace(target, meta={**target.meta, "trace": info, "frame": frame})


KINDS = {"random": random_target, **PATTERNS, "file": from_file, "image": from_image, "helix": helix,
         "random3d": random3d}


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
    "SpaceFit",
    "fit_curve_space",
    "fit_target_space",
    "Frame",
    "frame_of",
    "user_points",
    "chord_length",
    "circle",
    "cross",
    "fit_theta_auto",
    "fit_theta_positions",
    "fit_theta_tangent",
    "helix",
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
    "positions_from_tangent",
    "positions_from_theta",
    "random3d",
    "random_target",
    "save_points",
    "spiral",
    "trace_image",
]
