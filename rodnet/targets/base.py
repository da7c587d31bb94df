"""The `Target` a design aims at, and the checks every loader and generator runs on measured points."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from .geometry import chord_length

MIN_POINTS = 5
MIN_POINTS_SPACE = 8  # a rod in space: its fit has three coordinates of the clamp and two of its tangent more


def _dims(arr: np.ndarray, name: str) -> np.ndarray:
    """Points of a plane (n, 2) or of space (n, 3)."""
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise ValueError(f"{name} must have shape (n, 2) or (n, 3), got {tuple(arr.shape)}")
    return arr


def _as_array(value, name: str, shape_tail: tuple | None) -> np.ndarray:
    try:
        import torch

        if isinstance(value, torch.Tensor):
            value = value.detach().cpu().numpy()
    except ImportError:  # pragma: no cover - torch is a dependency, but the check need not be
        pass
    arr = np.asarray(value, dtype=np.float64)
    if shape_tail is None:
        return _dims(arr, name)
    if arr.ndim != 1 + len(shape_tail) or arr.shape[1:] != shape_tail:
        want = "(n, " + ", ".join(map(str, shape_tail)) + ")" if shape_tail else "(n,)"
        raise ValueError(f"{name} must have shape {want}, got {tuple(arr.shape)}")
    return arr


def check_points(points, s=None, name: str = "points") -> tuple[np.ndarray, np.ndarray | None]:
    """Validate a measured polyline ordered from the clamped end.

    points: (n, 2) in the plane or (n, 3) in space; s: optional (n,) arc-length positions that travel with the
    points. Returns float64 (points (m, d), s (m,) or None). Raises ValueError on a wrong shape, on rows holding
    NaN or inf (naming the rows) and on fewer than 5 points (8 in space). Consecutive duplicate points carry no
    direction and would give zero-length chords: in the plane they are dropped (with their s) with a
    `warnings.warn` saying how many; in space they are refused, naming the rows (docs/physics.md §9).
    """
    pts = _as_array(points, name, None)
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
        if not keep.all() and pts.shape[1] == 3:
            rows = np.flatnonzero(~keep)
            raise ValueError(f"{name} repeats points: rows {rows[:10].tolist()}{' ...' if rows.size > 10 else ''} "
                             f"equal the row before them; a strand's points must be distinct")
        if not keep.all():
            warnings.warn(f"{name}: dropped {int((~keep).sum())} duplicate consecutive point(s)",
                          stacklevel=2)
            pts = pts[keep]
            s = None if s is None else s[keep]
    least = MIN_POINTS if pts.shape[1] == 2 else MIN_POINTS_SPACE
    if len(pts) < least:
        raise ValueError(f"{name} needs at least {least} distinct points{' in space' if least > MIN_POINTS else ''}"
                         f", got {len(pts)}")
    return pts, s


def check_order(points: np.ndarray, name: str = "points") -> None:
    """Refuse points that are not in order along a curve (a shuffled file, a scan sorted by x).

    Along an ordered curve, points k apart are much farther apart than neighbours; in a shuffled set every
    pair is as far apart as any other. The test: the median distance between neighbours must stay below half
    the median distance between points n/8 apart. (Dense noisy points pass: their neighbours are about
    sigma apart.) points: (n, 2) or (n, 3); the distances are Euclidean norms in either.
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
        points: (n, 2) float64 measured points Gamma_m,i in the plane, or (n, 3) in space, ordered from the
            clamped end (numpy; torch is accepted and converted). `dim` says which.
        s: (n,) arc-length position assigned to each point. Default: the chord length of `points`; a
            generator that knows the exact s of its samples passes it.
        length: rod length S. Default: the last station of s (the paper's convention).
        theta0: clamp angle (rad from +x), in the plane.
        clamp_tangent: (3,) the clamp's unit tangent d3 in space (None in the plane; default for a rod in space:
            the first chord's direction, a first guess, `clamp_tangent_known` False).
        length_known, theta0_known: whether length and theta0 are known facts about the rod (a generator's, or
            the user's) or only first guesses from the points (a polyline's length, a fitted angle), which a
            design then estimates from the data (`rodnet.targets.curvefit`).
        clean: (n, dim) ground-truth points when known (synthetic data), else None.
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
    clamp_tangent: np.ndarray | None = None
    clamp_tangent_known: bool | None = None

    def __post_init__(self):
        self.points = _as_array(self.points, "points", None)
        n = len(self.points)
        least = MIN_POINTS if self.dim == 2 else MIN_POINTS_SPACE
        if n < least:
            raise ValueError(f"points needs at least {least} points{' in space' if self.dim == 3 else ''}, got {n}")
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
        self._check_tangent()
        if self.clean is not None:
            self.clean = _as_array(self.clean, "clean", None)
            if self.clean.shape != self.points.shape:
                raise ValueError(f"clean must have the shape of points {self.points.shape}, "
                                 f"got {self.clean.shape}")
        for name in ("sigma", "eta"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(float(value)) and float(value) >= 0):
                raise ValueError(f"{name} must be None or a finite number >= 0, got {value!r}")
            if value is not None:
                setattr(self, name, float(value))

    def _check_tangent(self) -> None:
        if self.dim == 2:
            if self.clamp_tangent is not None:
                raise ValueError("clamp_tangent is for a rod in space (points (n, 3)); a planar target has theta0")
            return
        if self.clamp_tangent is None:
            chord = self.points[1] - self.points[0]
            if self.clamp_tangent_known:
                raise ValueError("clamp_tangent_known is True but no clamp_tangent was given")
            self.clamp_tangent, self.clamp_tangent_known = chord, False
        t = _as_array(self.clamp_tangent, "clamp_tangent", ())
        if t.shape != (3,) or not np.isfinite(t).all() or not np.linalg.norm(t) > 0:
            raise ValueError(f"clamp_tangent must be three finite numbers of length > 0, got {self.clamp_tangent!r}")
        self.clamp_tangent = t / np.linalg.norm(t)
        if self.clamp_tangent_known is None:
            self.clamp_tangent_known = True

    @property
    def dim(self) -> int:
        """2 for a planar target, 3 for a rod in space."""
        return int(self.points.shape[1])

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
