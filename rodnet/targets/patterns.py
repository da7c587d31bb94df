"""Target patterns: the paper's circle, spiral and cross (Fig. pattern) and handwritten-like letters U C L A.

Every pattern is a single stroke of unit length written as a tangent angle theta(s) on s in [0, 1], starting
at its clamped end; points are integrated from theta by quadrature, so every sample's arc length is exact.
The letters are our own smooth strokes (sums of smooth turns, no outside data), drawn the way a hand would
write them in one stroke. Each pattern carries the paper's eta for it: circle 15, spiral 15, cross 5, letters
10 (the paper also uses 5 and 15; any eta > 0 is accepted).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import quad
from scipy.optimize import brentq

from .base import Target
from .geometry import positions_from_theta

LETTER_ETAS = (5.0, 10.0, 15.0)  # the paper's letter figures; any eta > 0 designs


def _stroke(theta, name: str, eta: float, n_points: int, **meta) -> Target:
    if not (isinstance(n_points, (int, np.integer)) and n_points >= 5):
        raise ValueError(f"n_points must be an integer >= 5, got {n_points!r}")
    s = np.linspace(0.0, 1.0, n_points)
    points = positions_from_theta(theta, s, 1.0)
    return Target(points=points, s=s, length=1.0, theta0=float(theta(np.zeros(1))[0]), clean=points.copy(),
                  sigma=0.0, eta=eta, name=name, meta=meta)


def _turns(s: np.ndarray, turns) -> np.ndarray:
    """Sum of smooth turns: each (centre, width, angle) adds angle * (1 + tanh((s - centre) / width)) / 2."""
    out = np.zeros_like(s, dtype=np.float64)
    for centre, width, angle in turns:
        out += 0.5 * angle * (1.0 + np.tanh((s - centre) / width))
    return out


def _letter(name: str, theta0: float, turns, eta: float, n_points: int) -> Target:
    if not (isinstance(eta, (int, float)) and math.isfinite(eta) and eta > 0):
        raise ValueError(f"eta must be a finite number > 0 (the paper uses {LETTER_ETAS}), got {eta!r}")
    # Subtract the turns' value at s = 0 so that theta(0) is exactly theta0.
    base = _turns(np.zeros(1), turns)[0]
    return _stroke(lambda s: theta0 + _turns(s, turns) - base, name, eta, n_points, turns=list(turns))


def circle(n_points: int = 101, theta0: float = 0.0, turns: float = 1.0, eta: float = 15.0) -> Target:
    """A circle of circumference 1 (radius 1/(2 pi turns)), written clockwise so it hangs below the clamp."""
    if not turns > 0:
        raise ValueError(f"turns must be > 0, got {turns!r}")
    rate = 2.0 * math.pi * turns
    return _stroke(lambda s: theta0 - rate * s, "circle", eta, n_points, turns=turns)


def spiral(n_points: int = 101, theta0: float = 0.0, turns: float = 1.75, growth: float = 4.0,
           eta: float = 15.0) -> Target:
    """An inward spiral: clockwise curvature growing linearly along s by the factor `growth`, `turns` turns.

    Monotone curvature means the spiral never crosses itself (Tait-Kneser). The default 1.75 turns keeps
    theta(S) - theta(0) away from a multiple of pi, where the paper's theory boundary value problem is
    singular.
    """
    if turns < 1.5:
        raise ValueError(f"turns must be >= 1.5, got {turns!r}")
    if not growth > 1:
        raise ValueError(f"growth must be > 1 (curvature grows along s), got {growth!r}")
    k0 = 2.0 * (2.0 * math.pi * turns) / (1.0 + growth)
    k1 = growth * k0
    return _stroke(lambda s: theta0 - (k0 * s + 0.5 * (k1 - k0) * s**2), "spiral", eta, n_points,
                   turns=turns, growth=growth)


def cross(n_points: int = 101, rotation: float = 0.0, half_waves: int = 3, eta: float = 5.0) -> Target:
    """Two intertwined sine-like curves crossing each other, as one stroke.

    The stroke runs out along a sine-generated curve (heading alpha cos(omega s)), turns back through a
    half circle and returns along the curve's mirror image, crossing the outgoing curve `half_waves` times.
    alpha is chosen so that the curvature is continuous at the half circle. `rotation` turns the whole
    pattern about the clamp (the paper shows four rotations).
    """
    if not (isinstance(half_waves, (int, np.integer)) and half_waves >= 1):
        raise ValueError(f"half_waves must be an integer >= 1, got {half_waves!r}")

    def lobe(a):  # int_0^{pi/2} sin(a cos v) dv: the sine curve's amplitude times omega
        return quad(lambda v: math.sin(a * math.cos(v)), 0.0, math.pi / 2)[0]

    alpha = brentq(lambda a: a * lobe(a) - 1.0, 0.5, 2.0)  # meander curvature alpha*omega = 1/radius
    amp_w = lobe(alpha)
    out_w = (half_waves + 0.5) * math.pi  # omega * length of the outgoing curve: ends on a crest
    back_w = half_waves * math.pi  # the return stops one quarter-wave short of the clamp
    omega = out_w + math.pi * amp_w + back_w
    l1, radius = out_w / omega, amp_w / omega
    l2 = l1 + math.pi * radius
    sign = 1.0 if half_waves % 2 == 1 else -1.0  # the outgoing curve ends in a trough (odd) or on a crest

    def theta(s):
        s = np.asarray(s, dtype=np.float64)
        out = alpha * np.cos(omega * s)
        turn = sign * (s - l1) / radius
        back = sign * math.pi - alpha * np.cos(omega * (l1 - (s - l2)))
        return rotation + np.where(s < l1, out, np.where(s < l2, turn, back))

    return _stroke(theta, "cross", eta, n_points, rotation=rotation, half_waves=half_waves, alpha=alpha)


def letter_u(n_points: int = 101, eta: float = 10.0) -> Target:
    """U: down the left arm from the top, round the bottom, up the right arm, a small outward flick."""
    turns = [(0.5, 0.11, math.pi + 0.12), (0.94, 0.025, -0.3)]
    return _letter("letter_u", -math.pi / 2 - 0.08, turns, eta, n_points)


def letter_c(n_points: int = 101, eta: float = 10.0) -> Target:
    """C: from the upper tip, leftwards over the top, down the back and out to the lower tip."""
    turns = [(0.12, 0.08, 0.9), (0.5, 0.18, 2.6), (0.88, 0.08, 1.0)]
    return _letter("letter_c", 0.8 * math.pi, turns, eta, n_points)


def letter_l(n_points: int = 101, eta: float = 10.0) -> Target:
    """L: down the stem from the top, a tight rounded corner, then along the base with a slight rise."""
    turns = [(0.58, 0.035, math.pi / 2 + 0.12), (0.9, 0.05, 0.15)]
    return _letter("letter_l", -math.pi / 2 + 0.06, turns, eta, n_points)


def letter_a(n_points: int = 101, eta: float = 10.0) -> Target:
    """A in one stroke: up the left leg, over the apex, down the right leg, a loop at the foot, then the bar.

    The bar leaves the loop up and to the left and crosses both legs, as in joined-up handwriting.
    """
    turns = [(0.33, 0.03, -(math.pi - 0.75)), (0.67, 0.04, 3.75)]
    return _letter("letter_a", math.pi / 2 - 0.38, turns, eta, n_points)


PATTERNS = {
    "circle": circle,
    "spiral": spiral,
    "cross": cross,
    "letter_u": letter_u,
    "letter_c": letter_c,
    "letter_l": letter_l,
    "letter_a": letter_a,
}
