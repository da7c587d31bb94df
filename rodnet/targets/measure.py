"""Measurement effects, applied to a target only when asked: rotation, units, noise, pixel quantisation; in the
plane (points (n, 2)) and in space ((n, 3)) alike, each coordinate of each point seen by the same sensor.

The order is that of a real measurement: the shape is placed (rotated about the clamp, scaled), then seen by
a sensor (Gaussian noise `eq:noise_gamma`, then rounding to the pixel grid), then arc lengths are assigned.

What taking the rod length from the noisy polyline does (`arc_length="chord"`, the paper's protocol; notes,
fact 4). A segment of true length h between two points with independent per-axis noise sigma has expected
chord length ~ h + sigma^2 / h: the normal parts of the two errors add variance 2 sigma^2 and lengthen the
chord by 2 sigma^2 / (2 h). Over n - 1 segments of h = S / (n - 1) the chord length of the whole polyline is
    E[S_chord] ~ S (1 + (n - 1)^2 sigma^2 / S^2),
i.e. 1.01, 1.04 and 1.09 for S = 1, n = 101 and sigma = 0.001, 0.002, 0.003, as in the authors' released
files (1.007, 1.037, 1.09). A rod designed with that length is too long, the s_i of the points stretch with
it, and the index-matched e picks up a tangential drift that grows along the rod, of order
(S_chord - S) / 2 on average: it dominates e at sigma >= 0.002. Chord-length s_i also carry each point's own
tangential noise (the cumulative chord telescopes), which lowers the floor of e to ~0.80 sigma instead of
~1.25 sigma with exact s (fact 5). Keep the known length (`arc_length="chord-known-length"`), or better the
known s (`"known"`), when you have it.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .base import Target
from .frame import Frame
from .geometry import chord_length

ARC_LENGTHS = ("known", "chord", "chord-known-length")
UNITS = ("keep", "unit")


def rotate_points(points: np.ndarray, angle: float) -> np.ndarray:
    """Rotate (n, 2) points by `angle` (rad, counter-clockwise) about the origin (the clamp); (n, 3) points about
    the z axis through it (x and y turn as in the plane, z stays)."""
    c, s = math.cos(angle), math.sin(angle)
    if points.shape[-1] == 3:
        return points @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return points @ np.array([[c, s], [-s, c]])


def add_noise(points: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Independent Gaussian noise of standard deviation sigma on each coordinate (`eq:noise_gamma`)."""
    return points + sigma * rng.standard_normal(points.shape)


def quantize_points(points: np.ndarray, step: float) -> np.ndarray:
    """Round each coordinate to the nearest multiple of `step` (a pixel grid), adding ~step/sqrt(12) noise."""
    return np.round(points / step) * step


def measure(target: Target, sigma: float = 0.0, known_sigma: bool = True, quantize: float | None = None,
            rotate: float = 0.0, *, seed: int | None = None, units: str = "keep",
            arc_length: str = "known") -> Target:
    """A measured copy of `target`.

    Args:
        sigma: per-axis standard deviation of the added Gaussian noise (0: none), on every coordinate of every
            point (two in the plane, three in space).
        known_sigma: whether the returned target reports its noise level (sqrt(sigma0^2 + sigma^2 + q^2/12),
            sigma0 the input's own, 0 if unknown) in `sigma`, or None (unknown to the design).
        quantize: pixel size q in the target's units, or None for no rounding.
        rotate: angle (rad) by which the true shape is turned about the clamp; theta0 turns with it. In space
            the turn is about the z axis through the clamp (the normal of the plane of gravity), and a known
            clamp_tangent turns with it.
        seed: seed of the `numpy.random.default_rng` that draws the noise.
        units: "keep" (physical units) or "unit": scale the shape to unit rod length (the paper's convention;
            the clamp stays at the origin, which is the first point).
        arc_length: "known" keeps the target's s and S; "chord" assigns the chord length of the measured
            points as s and its total as S (the paper's protocol, see the module note); "chord-known-length"
            takes chord-length s but keeps the known S.

    Returns:
        A new `Target`: points measured, clean the true points (the input's clean if it has them, else its
        points when noise or rounding was added, else None: a file's points are not a truth), and
        meta["measure"] recording the arguments. sigma stays None (unknown) when the input's is unknown and
        nothing was added. With arc_length="chord" the length is no longer known (length_known=False). In space, a
        clamp_tangent that was only the first chord's guess (clamp_tangent_known False) is guessed again from the
        measured points; a known one stays known.
    """
    if not (math.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"sigma must be a finite number >= 0, got {sigma!r}")
    if quantize is not None and not (math.isfinite(quantize) and quantize > 0):
        raise ValueError(f"quantize must be None or a number > 0, got {quantize!r}")
    if not math.isfinite(rotate):
        raise ValueError(f"rotate must be finite, got {rotate!r}")
    if units not in UNITS:
        raise ValueError(f"units must be one of {UNITS}, got {units!r}")
    if arc_length not in ARC_LENGTHS:
        raise ValueError(f"arc_length must be one of {ARC_LENGTHS}, got {arc_length!r}")
    points = rotate_points(target.points, rotate)
    changed = sigma > 0 or quantize is not None
    truth = target.clean if target.clean is not None else (target.points if changed else None)
    truth = None if truth is None else rotate_points(truth, rotate)
    s, length = target.s.copy(), target.length
    if units == "unit":
        points, s, length = points / length, s / length, 1.0
        truth = None if truth is None else truth / target.length
    if sigma > 0:
        points = add_noise(points, sigma, np.random.default_rng(seed))
    if quantize is not None:
        points = quantize_points(points, quantize)
    length_known = target.length_known
    if arc_length != "known":
        s = chord_length(points)
        if arc_length == "chord":
            length, length_known = float(s[-1]), False
    noise_var = sigma**2 + (quantize**2 / 12.0 if quantize else 0.0)
    if known_sigma and (target.sigma is not None or noise_var > 0):
        reported = math.sqrt((target.sigma or 0.0) ** 2 + noise_var)
    else:  # told to report it, but nothing is known: an unknown sensor stays unknown
        reported = None
    meta = dict(target.meta, measure=dict(sigma=sigma, known_sigma=known_sigma, quantize=quantize,
                                          rotate=rotate, seed=seed, units=units, arc_length=arc_length))
    if changed or rotate or units == "unit" or arc_length != "known":
        meta.pop("curve_fit", None)
        if isinstance(meta.get("frame"), Frame):  # the points are no longer the user's as read
            meta["frame"] = replace(meta["frame"], points=None)
    tangent = {}
    if target.dim == 3:
        known = bool(target.clamp_tangent_known)
        tangent = dict(clamp_tangent=rotate_points(target.clamp_tangent, rotate) if known else None,
                       clamp_tangent_known=known)
    return replace(target, points=points, s=s, length=length, theta0=target.theta0 + rotate, clean=truth,
                   sigma=reported, meta=meta, length_known=length_known, **tangent)
