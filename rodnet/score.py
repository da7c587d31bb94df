"""Score what a run wrote, in the user's coordinates: the one scorer (docs/physics.md §5.5).

A run's own metrics are computed in the frame the design chose; a slip of that frame (a clamp put on a noisy
point, a scale taken from a noisy polyline) cancels out of any score computed there. This module scores a
written run directory against the user's own points, in the user's coordinates, and shares no code with the
design: it reads the designed curve from `deformed_curve.csv` (s, x, y, theta, dense; a rod in space: s, x, y, z,
dense) and measures plain point-to-polyline distances with numpy, in 2D or 3D alike.

- e: the mean distance from each measured point to the designed deformed curve (its nearest point);
- truth: the mean distance from each clean point to it, when a clean curve is known;
- e_max, truth_max: the largest such distances.

Dimensions. A curve with a z column is in space (M, 3), else planar (M, 2); a points file with a third column (or
a CSV header naming z) gives (n, 3). Points in space are scored against a planar run only when their z is 0 (a
planar point cloud), and planar points against a curve in space at z = 0.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

CURVE_FILE = "deformed_curve.csv"


def _read_columns(path: Path) -> dict[str, np.ndarray]:
    try:
        with Path(path).open(newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as err:
        raise ValueError(f"cannot read {path}: {err.strerror or err}") from None
    if len(rows) < 3:
        raise ValueError(f"{path} holds no table (a header and at least 2 rows)")
    header, body = rows[0], rows[1:]
    try:
        data = np.array([[float(v) for v in row] for row in body if row], dtype=np.float64)
    except ValueError as err:
        raise ValueError(f"{path}: a value is not a number ({err})") from None
    return {name: data[:, k] for k, name in enumerate(header)}


def read_curve(run_dir) -> np.ndarray:
    """The designed deformed curve a run wrote (`deformed_curve.csv`), in the user's coordinates: (M, 3) when
    the file has a z column (a rod in space), else (M, 2)."""
    cols = _read_columns(Path(run_dir) / CURVE_FILE)
    if "x" not in cols or "y" not in cols:
        raise ValueError(f"{Path(run_dir) / CURVE_FILE} has no x, y columns")
    curve = np.column_stack((cols["x"], cols["y"]) + ((cols["z"],) if "z" in cols else ()))
    if not np.isfinite(curve).all():
        raise ValueError(f"{Path(run_dir) / CURVE_FILE} has NaN or inf")
    return curve


def read_points(path) -> np.ndarray:
    """Points from a CSV with a header naming x, y and optionally z, or a plain table (whitespace or commas) of
    2 columns (x y) or 3 (x y z): (n, 2), or (n, 3) with a z (a zero z included)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ValueError(f"cannot read points file {str(path)!r}: {err.strerror or err}") from None
    first = text.lstrip().splitlines()[0] if text.strip() else ""
    try:
        [float(v) for v in first.replace(",", " ").split()]
        header = False
    except ValueError:
        header = True
    if header:
        cols = _read_columns(path)
        if "x" not in cols or "y" not in cols:
            raise ValueError(f"{path}: the header names no x and y columns")
        return np.column_stack((cols["x"], cols["y"]) + ((cols["z"],) if "z" in cols else ()))
    data = np.loadtxt(path, delimiter="," if "," in first else None, ndmin=2)
    if data.shape[1] < 2:
        raise ValueError(f"{path}: expected at least 2 columns (x y), got {data.shape[1]}")
    if data.shape[1] == 3:
        return data
    return data[:, :2]


def distances(points, curve, chunk: int = 2048) -> np.ndarray:
    """(n,) distance from each point (n, D) to the polyline `curve` (M, D), D = 2 or 3, each at its nearest
    segment (a point between two vertices is measured to the segment, not to the vertices)."""
    p = np.asarray(points, dtype=np.float64)
    c = np.asarray(curve, dtype=np.float64)
    if p.ndim != 2 or c.ndim != 2 or p.shape[1] not in (2, 3) or c.shape[1] != p.shape[1] or len(c) < 2:
        raise ValueError(f"points (n, D) and curve (M >= 2, D), D = 2 or 3, must agree; got {p.shape} and {c.shape}")
    a, d = c[:-1], np.diff(c, axis=0)  # segments a + t d, t in [0, 1]
    dd = np.maximum((d * d).sum(1), 1e-300)
    out = np.empty(len(p))
    for i in range(0, len(p), chunk):
        q = p[i:i + chunk, None, :] - a[None]  # (k, M - 1, D)
        t = np.clip((q * d[None]).sum(-1) / dd, 0.0, 1.0)
        out[i:i + chunk] = np.sqrt(((q - t[..., None] * d[None]) ** 2).sum(-1).min(1))
    return out


def score_run(run_dir, points, clean=None, scale: float = 1.0) -> dict:
    """e and truth of a written run in the user's coordinates.

    points, clean: (n, 2) or (n, 3) arrays or paths of points files, in the file's units (multiplied by `scale`,
    the run's target.scale, as the run read them). Returns e, e_max, n_points and, with clean, truth, truth_max.
    Points in space against a planar run must have z = 0; planar points against a run in space lie at z = 0.
    """
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a finite number > 0, got {scale!r}")
    curve = read_curve(run_dir)
    dim = curve.shape[1]

    def load(v, name):
        arr = read_points(v) if isinstance(v, (str, Path)) else np.asarray(v, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] not in (2, 3) or not np.isfinite(arr).all():
            raise ValueError(f"{name} must be finite (n, 2) or (n, 3) points, got shape {arr.shape}")
        if arr.shape[1] == 3 and dim == 2:
            if np.any(arr[:, 2] != 0):
                raise ValueError(f"{name} leave the x-y plane (max |z| = {np.abs(arr[:, 2]).max():.3g}) but the "
                                 f"run is planar (its {CURVE_FILE} has no z column)")
            arr = arr[:, :2]
        elif arr.shape[1] == 2 and dim == 3:
            arr = np.column_stack((arr, np.zeros(len(arr))))
        return arr * scale

    d = distances(load(points, "points"), curve)
    out = dict(e=float(d.mean()), e_max=float(d.max()), n_points=int(len(d)))
    if clean is not None:
        dc = distances(load(clean, "clean"), curve)
        out.update(truth=float(dc.mean()), truth_max=float(dc.max()))
    return out


__all__ = ["distances", "read_curve", "read_points", "score_run"]
