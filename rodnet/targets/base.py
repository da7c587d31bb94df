"""The `Target` a design aims at, and the checks every loader and generator runs on measured points."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from .geometry import chord_length

MIN_POINTS = 5


def _as_array(value, name: str, shape_tail: tuple) -> np.ndarray:
    try:
        import torch

        if isinstance(value, torch.Tensor):
            value = value.detach().cpu().numpy()
    except ImportError:  # pragma: no cover - torch is a dependency, but the check need not be
        pass
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        want = "(n, " + ", ".join(map(str, shape_tail)) + ")" if shape_tail else "(n,)"
        raise ValueError(f"{name} must have shape {want}, got {tuple(arr.shape)}")
    return arr


def check_points(points, s=None, name: str = "points") -> tuple[np.ndarray, np.ndarray | None]:
    """Validate a measured polyline ordered from the clamped end.

    points: (n, 2); s: optional (n,) arc-length positions that travel with the points.
    Returns float64 (points (m, 2), s (m,) or None). Raises ValueError on a wrong shape, on rows holding NaN
    or inf (naming the rows) and on fewer than 5 points. Consecutive duplicate points carry no direction and
    would give zero-length chords: they are dropped (with their s) with a `warnings.warn` saying how many.
    """
    pts = _as_array(points, name, (2,))
    if s is not None:
        s = _as_array(s, "s", ())
        if s.shape != (len(pts),):
            raise ValueError(f"s must have shape ({len(pts)},) like {name}, got {s.shape}")
    rows = pts if s is None else np.column_stack((pts, s))
    bad = np.flatnonzero(~np.isfinite(rows).all(axis=1))
    if bad.size:
        more = " ..." if bad.size > 10 else ""
        raise ValueError(f"{name} has NaN or inf in rows {bad[:10].tolist()}{more}")
    if len(pts) >= 2:
        keep = np.concatenate(([True], np.any(np.diff(pts, axis=0) != 0.0, axis=1)))
        if not keep.all():
            warnings.warn(f"{name}: dropped {int((~keep).sum())} duplicate consecutive point(s)",
                          stacklevel=2)
            pts = pts[keep]
            s = None if s is None else s[keep]
    if len(pts) < MIN_POINTS:
        raise ValueError(f"{name} needs at least {MIN_POINTS} distinct points, got {len(pts)}")
    return pts, s


def check_order(points: np.ndarray, name: str = "points") -> None:
    """Refuse points that are not in order along a curve (a shuffled file, a scan sorted by x).

    Along an ordered curve, points k apart are much farther apart than neighbours; in a shuffled set every
    pair is as far apart as any other. The test: the median distance between neighbours must stay below half
    the median distance between points n/8 apart. (Dense noisy points pass: their neighbours are about
    sigma apart.)
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if n < 16:
        return
    k = max(2, n // 8)
    near = float(np.median(np.linalg.norm(pts[1:] - pts[:-1], axis=1)))
    far = float(np.median(np.linalg.norm(pts[k:] - pts[:-k], axis=1)))
    if near > 0.5 * far:
        raise ValueError(f"{name} are not in order along a curve: neighbouring points are {near:.3g} apart "
                         f"(median), about as far as points {k} apart ({far:.3g}); list them in order from "
                         "the clamped end")


@dataclass
class Target:
    """A measured target curve for a rod clamped at the origin of the target's frame.

    Fields:
        points: (n, 2) float64 measured points Gamma_m,i, ordered from the clamped end (numpy; torch is
            accepted and converted).
        s: (n,) arc-length position assigned to each point. Default: the chord length of `points`; a
            generator that knows the exact s of its samples passes it.
        length: rod length S. Default: the last station of s (the paper's convention).
        theta0: clamp angle (rad from +x).
        length_known, theta0_known: whether length and theta0 are known facts about the rod (a generator's, or
            the user's) or only first guesses from the points (a polyline's length, a fitted angle), which a
            design then estimates from the data (`rodnet.targets.curvefit`).
        clean: (n, 2) ground-truth points when known (synthetic data), else None.
        sigma: the sensor's known per-axis noise standard deviation, or None when unknown.
        eta: suggested eta = rho*A*g/(E*I) for this target (the paper's value), or None.
        name: a label for reports.
        meta: generator parameters worth keeping (coefficients, seeds, file names).
    """

    points: np.ndarray
    s: np.ndarray | None = None
    length: float | None = None
    theta0: float = 0.0
    clean: np.ndarray | None = None
    sigma: float | None = None
    eta: float | None = None
    name: str = "target"
    meta: dict = field(default_factory=dict)
    length_known: bool | None = None
    theta0_known: bool = True

    def __post_init__(self):
        self.points = _as_array(self.points, "points", (2,))
        n = len(self.points)
        if n < MIN_POINTS:
            raise ValueError(f"points needs at least {MIN_POINTS} points, got {n}")
        if not np.isfinite(self.points).all():
            raise ValueError("points has NaN or inf; clean it with check_points first")
        self.s = chord_length(self.points) if self.s is None else _as_array(self.s, "s", ())
        if self.s.shape != (n,) or not np.isfinite(self.s).all() or np.any(np.diff(self.s) < 0):
            raise ValueError(f"s must be a finite non-decreasing array of shape ({n},), "
                             f"got shape {self.s.shape}")
        if self.length_known is None:
            self.length_known = self.length is not None
        self.length = float(self.s[-1]) if self.length is None else float(self.length)
        if not (math.isfinite(self.length) and self.length > 0):
            raise ValueError(f"length must be finite and > 0, got {self.length!r}")
        self.theta0 = float(self.theta0)
        if not math.isfinite(self.theta0):
            raise ValueError(f"theta0 must be finite, got {self.theta0!r}")
        if self.clean is not None:
            self.clean = _as_array(self.clean, "clean", (2,))
            if self.clean.shape != self.points.shape:
                raise ValueError(f"clean must have the shape of points {self.points.shape}, "
                                 f"got {self.clean.shape}")
        for name in ("sigma", "eta"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(float(value)) and float(value) >= 0):
                raise ValueError(f"{name} must be None or a finite number >= 0, got {value!r}")
            if value is not None:
                setattr(self, name, float(value))

    @property
    def n(self) -> int:
        return len(self.points)

    @property
    def s_is_chord(self) -> bool:
        """True when `s` is the chord length of the measured points (so it carries their tangential noise)."""
        return bool(np.all(np.abs(self.s - chord_length(self.points)) <= 1e-12 * self.length))

    @property
    def needs_placement(self) -> bool:
        """True when where the points sit on the rod must be fitted: chord-length s, or an unknown length."""
        return self.s_is_chord or not self.length_known
