"""A helical coil hanging from its clamp: a target in space with a closed form (docs/physics.md §9).

The coil of radius R and pitch p (the drop per turn) has its axis along gravity, -y, and is clamped at the origin.
With h = p / (2 pi) and w = 1 / sqrt(R^2 + h^2) (turns per unit arc length, times 2 pi):

    r(s) = (R (cos ws - 1), -h w s, R sin ws),   d3(s) = (-R w sin ws, -h w, R w cos ws),

a right-handed helix about -y whose axis passes through (-R, ., 0). Its speed is |d3| = w sqrt(R^2 + h^2) = 1,
so s is the exact arc length, its curvature R w^2 and its torsion h w^2 are constant (a rest shape of constant
Darboux vector, docs/physics.md §9.4).
"""

from __future__ import annotations

import math

import numpy as np

from .base import Target

DEFAULT_TURNS = 2.0


def _positive(value, name: str) -> float:
    if not (isinstance(value, (int, float, np.floating, np.integer)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def helix(radius: float = 0.05, pitch: float | None = None, turns: float | None = None, length: float = 1.0,
          n_points: int = 101, eta: float | None = None) -> Target:
    """A clean helical coil: points (n_points, 3) at exact arc lengths s, clean = points, sigma = 0.

    radius: R. pitch: the drop per turn along -y; or turns: how many turns the rod of `length` makes (give one of
    the two; neither: 2 turns). A coil of `turns` turns needs length > 2 pi R turns (the flat ring's), else a
    ValueError says so. The clamp tangent d3(0) = (0, -h w, R w) is known; theta0 is its azimuth in the x-y plane.
    meta: radius, pitch, turns, curvature (R w^2), torsion (h w^2).
    """
    radius = _positive(radius, "radius")
    length = _positive(length, "length")
    if not (isinstance(n_points, (int, np.integer)) and n_points >= 8):
        raise ValueError(f"n_points must be an integer >= 8 (a rod in space), got {n_points!r}")
    if pitch is not None and turns is not None:
        raise ValueError(f"give pitch or turns, not both; got pitch={pitch!r}, turns={turns!r}")
    if pitch is None:
        turns = DEFAULT_TURNS if turns is None else _positive(turns, "turns")
        per_turn = length / turns
        if per_turn <= 2 * math.pi * radius:
            raise ValueError(f"a helix of radius {radius:g} cannot make {turns:g} turns in length {length:g}: a turn "
                             f"needs more than 2 pi R = {2 * math.pi * radius:.4g} (a flat ring), the rod gives each "
                             f"{per_turn:.4g}")
        h = math.sqrt((per_turn / (2 * math.pi)) ** 2 - radius**2)
        pitch = 2 * math.pi * h
    else:
        h = _positive(pitch, "pitch") / (2 * math.pi)
    w = 1.0 / math.hypot(radius, h)
    turns = length * w / (2 * math.pi)
    s = np.linspace(0.0, length, n_points)
    angle = w * s
    points = np.column_stack((radius * (np.cos(angle) - 1.0), -h * w * s, radius * np.sin(angle)))
    clamp = np.array([0.0, -h * w, radius * w])
    return Target(points=points, s=s, length=length, theta0=math.atan2(clamp[1], clamp[0]), clean=points.copy(),
                  sigma=0.0, eta=eta, name=f"helix-r{radius:g}-p{pitch:.4g}", clamp_tangent=clamp,
                  clamp_tangent_known=True,
                  meta={"radius": radius, "pitch": float(pitch), "turns": float(turns),
                        "curvature": radius * w**2, "torsion": h * w**2})
