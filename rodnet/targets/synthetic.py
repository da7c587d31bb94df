"""Targets that look like real measurements, made from a known curve: for tests, benchmarks and demos.

`camera_points` turns a pattern into what a camera trace or a digitiser hands rodnet: the curve drawn at a
given resolution, sampled at points whose positions along it are unknown (chord length), rounded to the pixel
grid, optionally with Gaussian sensor noise, with no sigma, no rod length, no clamp and no clamp angle given.
The truth travels along in `clean` (the exact curve at the same points, in the design's frame) and in
meta["truth"] (clean_user: where it was), so a test can score a design against the curve the points came from.
"""

from __future__ import annotations

import math

import numpy as np

from .frame import frame_of
from .geometry import chord_length, distance_to_polyline
from .patterns import PATTERNS
from .random import random_target


def _pattern(kind: str, n_points: int, **params):
    if kind == "random":
        return random_target(n_points=n_points, **params)
    if kind not in PATTERNS:
        raise ValueError(f"unknown pattern {kind!r}; expected 'random' or one of {sorted(PATTERNS)}")
    return PATTERNS[kind](n_points=n_points, **params)


def camera_points(kind: str = "letter_l", n_points: int = 200, pixels: int = 1000, sigma_px: float = 0.0,
                  seed: int = 0, **params):
    """A measured-looking `Target` of the pattern `kind` ("letter_l", "random", ...; params go to it).

    The unit-length curve is drawn so that its bounding box is `pixels` across; n_points samples, uniform in
    true arc length, get Gaussian noise of sigma_px pixels per axis and are rounded to whole pixels (as a
    tracer's output is), then go through `from_points` like a file would: clamp, length and theta0
    estimated, chord-length s, sigma unknown.
    meta["truth"]: px (the pixel size in the target's units), sigma (the noise per axis in those units, pixel
    rounding included), length (the true rod length in those units), theta0, clean_dense (4001 points of the
    true curve in those units) and floor_distance: the mean distance from the measured points to the true
    curve, each at its nearest point (what a perfect design scores on these points, e times the length).
    """
    from . import from_points

    if not (isinstance(n_points, (int, np.integer)) and n_points >= 5):
        raise ValueError(f"n_points must be an integer >= 5, got {n_points!r}")
    if not (pixels >= 10 and sigma_px >= 0):
        raise ValueError(f"pixels must be >= 10 and sigma_px >= 0, got {pixels!r}, {sigma_px!r}")
    exact = _pattern(kind, n_points, **params)
    dense = _pattern(kind, 4001, **params).points
    px = float(np.ptp(dense, axis=0).max()) / pixels  # curve units per pixel
    rng = np.random.default_rng(seed)
    measured = np.round((exact.points + sigma_px * px * rng.standard_normal(exact.points.shape)) / px) * px
    return _with_truth(from_points(measured, name=f"camera:{kind}"), exact, dense,
                       math.sqrt((sigma_px * px) ** 2 + px**2 / 12.0), px=px, kind=kind, sigma_px=sigma_px,
                       pixels=pixels)


def _with_truth(target, exact, dense, sigma: float, **info):
    """Attach the truth: the clean curve where it was, in the user's frame, mapped into the design's frame by
    the target's own `Frame` (the estimated clamp and length; never by the noisy points themselves)."""
    frame = frame_of(target)
    factor = frame.factor
    target.clean = frame.to_internal(exact.points)
    dense = frame.to_internal(dense)
    info = {k: (v * factor if k == "px" else v) for k, v in info.items()}
    target.meta["truth"] = dict(info, sigma=sigma * factor, length=exact.length * factor, theta0=exact.theta0,
                                clean_dense=dense, clean_user=exact.points,
                                floor_distance=float(distance_to_polyline(target.points, dense).mean()))
    return target


def chord_protocol(seed: int, sigma: float, n_points: int = 101):
    """The paper's protocol on its own random targets (Sec. 5.1): noise on every point (the first too),
    chord-length s, no sigma, clamp or length given. meta["truth"] as for `camera_points` (sigma in the design's
    units)."""
    from . import from_points

    exact = random_target(seed=seed, n_points=n_points)
    rng = np.random.default_rng(1000 + seed)
    noisy = exact.points + sigma * rng.standard_normal(exact.points.shape)
    target = from_points(noisy, name=f"chord:random-{seed}")
    return _with_truth(target, exact, random_target(seed=seed, n_points=4001).points, sigma,
                       kind="random", seed=seed, sigma_unscaled=sigma, polyline=float(chord_length(noisy)[-1]))
